"""The test bench around the simulator: campaign files (`campaign`), requirements and
verdicts (`requirements`), campaign runs, shards and resumes (`runner`), JUnit reports
(`junit`), `show` and `diff` (`summary`) and fault fuzzing (`fuzz`)."""
