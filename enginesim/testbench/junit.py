"""JUnit XML for CI: one testsuite per scenario (properties: seed, scenario hash, engine,
faults and a one-line command that replays the scenario alone), one testcase per
requirement judged on it. failure = requirement violated (margin and time in the
message) or passed where it is listed as a known failure (xpass), error = the scenario
failed numerically or crashed, skipped = the requirement's anchor did not occur, or it
failed where the failure is known (xfail, with the reason in the message)."""
from __future__ import annotations

import glob
import math
import shlex
import socket
import xml.etree.ElementTree as ET
from pathlib import Path

from .requirements import FAILING
from ..sim.resultfiles import write_atomic


def replay_command(campaign_file: str, scenario: str, controller_args=(), results=".") -> str:
    """The command that replays one scenario alone, with the run's controller options
    (`controller_args`, as the manifest records them), from any working directory: the
    campaign file's path is absolute and so is the new results directory, `<results>-replay-
    <scenario>` beside the run's `results` directory. The scenario's name is matched
    literally (an fnmatch pattern with its special characters escaped)."""
    out = Path(results).absolute()
    args = ["enginesim", "run", str(Path(campaign_file).resolve()), "--only", glob.escape(scenario), "--out",
            str(out.parent / f"{out.name}-replay-{scenario}"), *controller_args]
    return shlex.join(args)


def _fmt(x) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.6g}"


def write_junit(path, campaign, scenarios, verdicts, manifest) -> Path:
    path = Path(path)
    by = {n: g for n, g in verdicts.groupby("scenario", sort=False)} if len(verdicts) else {}
    # an unexpected pass fails the campaign, a known failure does not: JUnit has no such
    # verdicts, so they count as a failure and as skipped
    tally = lambda v: {"fail": int(v.verdict.isin(FAILING).sum()), "error": int((v.verdict == "error").sum()),
                       "skipped": int(v.verdict.isin(("skipped", "xfail")).sum())}
    total = tally(verdicts)
    root = ET.Element("testsuites", name=campaign.name, tests=str(len(verdicts)), failures=str(total["fail"]),
                      errors=str(total["error"]), skipped=str(total["skipped"]),
                      time=f"{float(manifest.get('wall_s', 0.0)):.3f}")
    host = socket.gethostname()
    stamp = str(manifest.get("started", ""))[:19]
    src = manifest.get("campaign_file", campaign.source)
    for row in scenarios.itertuples(index=False):
        v = by.get(row.scenario, verdicts.iloc[0:0])
        t = tally(v)
        suite = ET.SubElement(root, "testsuite", name=row.scenario, tests=str(len(v)), failures=str(t["fail"]),
                              errors=str(t["error"]), skipped=str(t["skipped"]),
                              time=f"{float(getattr(row, 'wall_s', 0.0)):.3f}", hostname=host,
                              **({"timestamp": stamp} if stamp else {}))
        props = ET.SubElement(suite, "properties")
        for name, value in (("seed", row.seed), ("scenario_hash", getattr(row, "scenario_hash", "")),
                            ("engine", getattr(row, "engine", "")), ("status", row.status),
                            ("faults", getattr(row, "faults", "")), ("replay", replay_command(src, row.scenario, manifest.get("controller_args", ()), path.parent))):
            ET.SubElement(props, "property", name=name, value=str(value))
        for r in v.itertuples(index=False):
            case = ET.SubElement(suite, "testcase", name=r.requirement, classname=f"{campaign.name}.{row.scenario}",
                                 time="0")
            if r.verdict == "fail":
                el = ET.SubElement(case, "failure", type=r.kind,
                                   message=f"margin {_fmt(r.margin)} {r.unit} at t = {_fmt(r.t_s)} s")
                el.text = r.message
            elif r.verdict == "error":
                el = ET.SubElement(case, "error", type="simulation", message=r.message)
                el.text = r.message
            elif r.verdict == "xpass":
                el = ET.SubElement(case, "failure", type="xpass",
                                   message=f"unexpected pass: margin {_fmt(r.margin)} {r.unit}")
                el.text = r.message
            elif r.verdict in ("skipped", "xfail"):
                ET.SubElement(case, "skipped", message=r.message)
    ET.indent(root)
    write_atomic(path, ET.tostring(root, encoding="utf-8", xml_declaration=True))
    return path
