"""The throughput benchmark's summary lines (the issue's targets as ratios of its rows) and its batch kinds."""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
from throughput import scenarios, summaries  # noqa: E402

import enginesim as es  # noqa: E402


def row(mode, devices, sps, batch=256, kind="warm"):
    return dict(engine="x62df", batch=batch, dtype="float32", batch_kind=kind, mode=mode, devices=devices,
                scenario_steps_per_s=sps)


def test_summary_gives_host_share_and_device_speedup_on_the_most_devices():
    rows = [row("fused", 1, 600_000), row("fused", 2, 1_250_000), row("host", 1, 350_000), row("host", 2, 500_000)]
    (line,) = summaries(rows)
    assert line["devices"] == 2
    assert line["host_share_of_fused"] == 0.4                      # 500k / 1.25M
    assert line["fused_speedup_all_over_one_device"] == 2.08       # 1.25M / 600k


def test_summary_per_batch_and_only_what_was_measured():
    rows = [row("fused", 1, 100), row("host", 1, 30), row("fused", 1, 1000, batch=16)]
    (line,) = summaries(rows)                                      # batch 16 has no host row
    assert line["batch"] == 256 and line["host_share_of_fused"] == 0.3
    assert "fused_speedup_all_over_one_device" not in line         # one device only


def test_summary_gives_the_mixed_batch_share_of_the_warm_one_per_kind():
    rows = [row("fused", 1, 1000), row("host", 1, 500), row("fused", 1, 800, kind="mixed"),
            row("host", 1, 200, kind="mixed")]
    warm, mixed = summaries(rows)
    assert warm["batch_kind"] == "warm" and "mixed_share_of_warm_fused" not in warm
    assert mixed["batch_kind"] == "mixed" and mixed["host_share_of_fused"] == 0.25
    assert mixed["mixed_share_of_warm_fused"] == 0.8                # 800 / 1000, fused


def test_mixed_batch_spreads_speed_crank_and_seed_and_is_valid():
    for engine in ("x62df", "x92"):
        spec = es.load_engine(engine)
        warm, mixed = scenarios(spec, 8, 1.0), scenarios(spec, 8, 1.0, "mixed")
        assert len({s.initial for s in warm}) == 1
        speeds = [s.initial.speed_rpm for s in mixed]
        assert min(speeds) == 60.0 and max(speeds) == 89.0 and len(set(speeds)) == 8
        assert len({s.initial.crank_deg for s in mixed}) == 8 and len({s.seed for s in mixed}) == 8
        assert mixed == scenarios(spec, 8, 1.0, "mixed")            # deterministic
        for s in mixed + warm:
            s.validate(spec)                                        # cranks 0-360, speeds within limits


HLO = """HloModule jit_{mod}, is_scheduled=true
FileNames
1 "{src}"
StackFrames
1 {{file_location_id=1}}

%fused (p: f32[4]) -> f32[4] {{
  %p = f32[4]{{0}} parameter(0), metadata={{op_name="{src}:3" stack_frame_id=1}}
  ROOT %m = f32[4]{{0}} {op}(%p, %p), metadata={{op_name="mul" source_file="{src}"}}
}}
"""


def test_program_fingerprint_ignores_where_the_source_is_and_sees_the_work():
    """program_hash: two dumps of the same program from modules of other names and files
    fingerprint alike; a different operation does not."""
    from program_hash import fingerprint
    a = fingerprint(HLO.format(mod="_fused_chunk", src="enginesim/driver.py", op="multiply"))
    b = fingerprint(HLO.format(mod="fused_chunk", src="enginesim/sim/fused.py", op="multiply"))
    c = fingerprint(HLO.format(mod="fused_chunk", src="enginesim/sim/fused.py", op="add"))
    assert a == b and a != c and "multiply" in a and "driver" not in a
