"""Campaign runs end to end: results directory, JUnit against the schema, a killed run
resumed equals an uninterrupted one, two shards merged equal one run, a replayed scenario
gives the same verdict and margin, `judge` re-judges without simulating, `diff` finds a
planted verdict flip and margin erosion. One tiny campaign, 2 s scenarios, batches of 2
(one compiled program for every run here)."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xmlschema
from browser import ink, requires_chromium, visit

from enginesim.campaign import CampaignError, parse_campaign
from enginesim.runner import RunError, counts, exit_code, judge_dir, merge, run_campaign
from enginesim.testbench.summary import diff, show

CAMPAIGN = """
[campaign]
name = "tiny"
engine = "x62df"
record_hz = 20

[[sweep]]
name = "warm_{initial.speed_rpm:.0f}"
duration_s = 2.0
commands = [{ t_s = 0.0, speed_setpoint_rpm = 60.0 }]
over = { "initial.speed_rpm" = [55.0, 60.0, 65.0] }
tags = ["warm"]

[[scenario]]
name = "ccm3"
duration_s = 2.0
initial = { speed_rpm = 60.0 }
commands = [{ t_s = 0.0, speed_setpoint_rpm = 60.0 }]
faults = [{ kind = "CCMDropout", ccm = 3, t_on_s = 0.5 }]
tags = ["ccm"]

[[requirement]]
name = "below_70"
kind = "always"
signal = "speed_rpm"
max = 70.0

[[requirement]]
name = "rail_floor"
kind = "always"
signal = "rail_p_bar"
min = 500.0
from_s = 0.5

[[requirement]]
name = "ccm_alarm"
kind = "event_within"
event = "ccm_*_lost"
after = "fault:CCMDropout"
within_s = 1.0
tags = ["ccm"]

[[requirement]]
name = "no_overspeed"
kind = "never"
event = "overspeed"
"""
# the night after: one requirement tightened until warm_65 fails, one eroded but passing
EDITED = CAMPAIGN.replace("max = 70.0", "max = 63.2").replace("min = 500.0", "min = 640.0")
DROP = ["wall_s", "batch", "batch_size"]


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("c") / "tiny.toml"
    p.write_text(CAMPAIGN)
    return p


@pytest.fixture(scope="module")
def full(campaign_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "r"
    return run_campaign(campaign_file, out, batch=2)


def tables(path):
    p = Path(path)
    from enginesim.sim.resultfiles import read_timeseries
    sc = pd.read_parquet(p / "scenarios.parquet")
    return {"scenarios": sc.drop(columns=DROP), "timeseries": read_timeseries(p / "timeseries", list(sc.scenario)),
            **{k: pd.read_parquet(p / f"{k}.parquet") for k in ("cycles", "events", "verdicts")}}


def assert_same(a, b):
    ta, tb = tables(a), tables(b)
    for k in ta:
        pd.testing.assert_frame_equal(ta[k], tb[k], check_exact=True, obj=k)


def test_results_directory_verdicts_and_exit_code(full):
    p = full.path
    for name in ("manifest.json", "scenarios.parquet", "cycles.parquet", "events.parquet", "verdicts.parquet",
                 "junit.xml", "crank.parquet"):
        assert (p / name).is_file(), name
    assert list((p / "timeseries").glob("part-*.parquet"))
    m = json.loads((p / "manifest.json").read_text())
    assert m["campaign_hash"] and m["engines"]["x62df"] and m["seeds"] == {n: 0 for n in full.scenarios.scenario}
    v = full.verdicts
    # 4 scenarios x 3 requirements for all, plus the CCM alarm on the one CCM scenario
    assert len(v) == 4 * 3 + 1
    assert set(v.verdict) == {"pass"} and full.code == 0
    alarm = v[v.requirement == "ccm_alarm"].iloc[0]
    assert alarm.scenario == "ccm3" and 0.0 <= alarm.margin <= 1.0 and 0.5 <= alarm.t_s <= 1.5
    sc = full.scenarios
    # campaign order: [[scenario]] tables, then the sweeps' expansions
    assert list(sc.scenario) == ["ccm3", "warm_55", "warm_60", "warm_65"]
    assert set(sc.status) == {"ok"} and (sc.wall_s > 0).all() and len(set(sc.scenario_hash)) == 4
    assert json.loads(sc.faults[sc.scenario == "ccm3"].iloc[0])[0] == {"kind": "CCMDropout", "ccm": 3,
                                                                       "t_on_s": 0.5, "t_off_s": None}


def test_junit_validates_and_counts_match(full):
    schema = xmlschema.XMLSchema(Path(__file__).parent / "data" / "junit.xsd")
    path = full.path / "junit.xml"
    schema.validate(path)
    import xml.etree.ElementTree as ET
    root = ET.parse(path).getroot()
    cases = root.findall("./testsuite/testcase")
    assert int(root.get("tests")) == len(cases) == len(full.verdicts)
    suite = root.find("./testsuite[@name='ccm3']")
    props = {p.get("name"): p.get("value") for p in suite.find("properties")}
    assert props["seed"] == "0" and "--only ccm3" in props["replay"] and len(props["scenario_hash"]) == 16


def test_killed_run_resumed_equals_uninterrupted(campaign_file, full, tmp_path):
    out = tmp_path / "r"

    def kill(key):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(campaign_file, out, batch=2, on_batch=kill)
    assert not (out / "manifest.json").exists() and len(list((out / "batches").glob("*/done.json"))) == 1
    # what a batch killed mid-way leaves: a part and a batch folder without done.json
    (out / "batches" / "deadbeefdeadbeef").mkdir()
    shutil.copy(next((out / "timeseries").glob("*.parquet")), out / "timeseries" / "part-deadbeefdeadbeef-00000.parquet")
    with pytest.raises(RunError, match="not empty"):
        run_campaign(campaign_file, out, batch=2)
    res = run_campaign(campaign_file, out, batch=2, resume=True)
    assert res.code == 0 and not (out / "batches" / "deadbeefdeadbeef").exists()
    assert_same(full.path, out)


def test_two_shards_merged_equal_one_run(campaign_file, full, tmp_path):
    a = run_campaign(campaign_file, tmp_path / "s1", shard=(1, 2), batch=2)
    b = run_campaign(campaign_file, tmp_path / "s2", shard=(2, 2), batch=2)
    assert list(a.scenarios.scenario) == ["ccm3", "warm_60"]
    assert list(b.scenarios.scenario) == ["warm_55", "warm_65"]
    merged = merge(tmp_path / "m", [tmp_path / "s2", tmp_path / "s1"])
    assert merged.code == 0
    assert_same(full.path, merged.path)
    with pytest.raises(RunError, match="distinct shards"):
        merge(tmp_path / "m2", [tmp_path / "s1", tmp_path / "s1"])


def test_replay_of_one_scenario_gives_the_same_verdicts(campaign_file, full, tmp_path):
    one = run_campaign(campaign_file, tmp_path / "one", only=("warm_65",), batch=2)
    mine = full.verdicts[full.verdicts.scenario == "warm_65"].reset_index(drop=True)
    pd.testing.assert_frame_equal(one.verdicts, mine, check_exact=True)


def test_the_progress_bar_says_compiling_counts_batches_and_ends_once(campaign_file, full, tmp_path, capsys):
    from enginesim import cli
    assert cli.main(["run", str(campaign_file), "--out", str(tmp_path / "bar"), "--only", "warm_6*",
                     "--batch", "1"]) == 0
    err = capsys.readouterr().err
    draws = [d.strip() for d in err.replace("\r", "\n").splitlines() if "sim-s" in d]
    assert "compiling" in draws[0] and "0%" in draws[0]
    final = [d for d in draws if "100%" in d]
    assert len(final) == 1 and "scenarios 2/2, batches 2/2" in final[0], draws
    assert draws[-1] == final[0] and "shards" not in err


def test_judge_rejudges_and_diff_finds_flip_and_erosion(full, tmp_path):
    night2 = tmp_path / "night2"
    shutil.copytree(full.path, night2)
    edited = parse_campaign(EDITED, source="tiny.toml")
    res = judge_dir(night2, edited)
    v = res.verdicts.set_index(["scenario", "requirement"])
    assert v.loc[("warm_65", "below_70"), "verdict"] == "fail" and res.code == 1
    d = diff(full.path, night2, tol=0.25)
    flips = set(zip(d.flips.scenario, d.flips.requirement))
    assert ("warm_65", "below_70") in flips and set(d.flips.new) == {"fail"}
    old = full.verdicts.set_index(["scenario", "requirement"]).margin
    new = v.margin
    expect = {k for k in old.index if k[1] in ("below_70", "rail_floor") and v.loc[k, "verdict"] == "pass"
              and new[k] < old[k] - 0.25 * abs(old[k])}
    assert expect and set(zip(d.eroded.scenario, d.eroded.requirement)) == expect
    assert d.regressed and not diff(full.path, full.path).regressed
    text = show(night2)
    assert "below_70" in text and "warm_65" in text


def test_known_failure_keeps_the_night_green_and_its_unexpected_pass_turns_it_red(full, tmp_path):
    """EDITED fails warm_65 on below_70. Listed as a known failure there (xfail) the night
    exits 0, JUnit counts it as skipped with the reason, and `diff` sees no regression in
    the fail -> xfail flip; listed for warm_6* too, warm_60's pass is an xpass: exit 1, a
    JUnit failure, and `show` lists it."""
    import xml.etree.ElementTree as ET
    schema = xmlschema.XMLSchema(Path(__file__).parent / "data" / "junit.xsd")
    failing = tmp_path / "failing"
    shutil.copytree(full.path, failing)
    assert judge_dir(failing, parse_campaign(EDITED, source="tiny.toml")).code == 1
    known = tmp_path / "known"
    shutil.copytree(full.path, known)
    mark = 'max = 63.2\nxfail = "{}"\nxfail_reason = "ECS-7: governor overshoot"'
    res = judge_dir(known, parse_campaign(EDITED.replace("max = 63.2", mark.format("warm_65")), source="tiny.toml"))
    v = res.verdicts.set_index(["scenario", "requirement"]).verdict
    assert res.code == 0 and v[("warm_65", "below_70")] == "xfail" and (v.drop(("warm_65", "below_70")) != "xfail").all()
    schema.validate(known / "junit.xml")
    root = ET.parse(known / "junit.xml").getroot()
    case = root.find("./testsuite[@name='warm_65']/testcase[@name='below_70']")
    assert "ECS-7: governor overshoot" in case.find("skipped").get("message")
    assert int(root.get("failures")) == 0 and int(root.get("skipped")) == int((res.verdicts.verdict.isin(["skipped", "xfail"])).sum())
    assert "xfail" in counts(res.verdicts).columns
    assert not diff(failing, known).regressed and diff(known, failing).regressed
    both = tmp_path / "both"
    shutil.copytree(full.path, both)
    res = judge_dir(both, parse_campaign(EDITED.replace("max = 63.2", mark.format("warm_6*")), source="tiny.toml"))
    v = res.verdicts.set_index(["scenario", "requirement"]).verdict
    assert res.code == 1 and v[("warm_60", "below_70")] == "xpass" and v[("warm_65", "below_70")] == "xfail"
    schema.validate(both / "junit.xml")
    root = ET.parse(both / "junit.xml").getroot()
    assert root.find("./testsuite[@name='warm_60']/testcase[@name='below_70']/failure").get("type") == "xpass"
    assert int(root.get("failures")) == int((res.verdicts.verdict == "xpass").sum()) >= 1
    assert "warm_60 / below_70: passed where a failure is known" in show(both)
    from enginesim import analysis
    from enginesim.analysis import report
    worst = analysis.scenario_verdicts(both)
    assert worst["warm_60"] == "xpass" and worst["warm_65"] == "xfail"
    assert "warm_60" in report.failed_scenarios(both) and "warm_65" not in report.failed_scenarios(both)
    html = report.render(both)
    assert "xfail 1" in html and 'href="#warm_60"' in html and 'href="#warm_65"' not in html
    with pytest.raises(CampaignError, match=r"xfail: pattern 'zz\*' matches no scenario"):
        parse_campaign(EDITED.replace("max = 63.2", mark.format("zz*")), source="tiny.toml")


def test_exit_codes_follow_the_contract():
    ok = pd.DataFrame({"status": ["ok", "ok"]})
    v = pd.DataFrame({"verdict": ["pass", "skipped"]})
    assert exit_code(ok, v) == 0
    assert exit_code(ok, v.assign(verdict=["pass", "fail"])) == 1
    assert exit_code(ok, v.assign(verdict=["pass", "xfail"])) == 0       # a known failure
    assert exit_code(ok, v.assign(verdict=["xpass", "xfail"])) == 1      # ... that no longer fails
    assert exit_code(pd.DataFrame({"status": ["ok", "failed"]}), v.assign(verdict=["fail", "error"])) == 3


def test_cli_show_and_usage_errors(full, tmp_path):
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "show", str(full.path)], capture_output=True,
                       text=True)
    assert r.returncode == 0 and "worst margins" in r.stdout and "ccm_alarm" in r.stdout
    for args in (["run", "nope.toml", "--out", str(tmp_path / "x")], ["show", str(tmp_path)],
                 ["run", str(full.path / "campaign.toml"), "--out", str(tmp_path / "y"), "--shard", "3/2"]):
        r = subprocess.run([sys.executable, "-m", "enginesim.cli", *args], capture_output=True, text=True)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, args
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_margins_are_finite_where_they_should_be(full):
    v = full.verdicts
    sig = v[v.kind == "always"]
    assert np.isfinite(sig.margin).all() and (sig.unit.isin(["rpm", "bar"])).all()


def test_parquet_files_carry_units_in_their_schema(full):
    import pyarrow.parquet as pq
    ts = pq.read_schema(next((full.path / "timeseries").glob("*.parquet")))
    assert ts.field("rail_p_bar").metadata[b"unit"] == b"bar"
    assert ts.field("p_cyl_bar_3").metadata[b"unit"] == b"bar" and ts.field("t_s").metadata[b"unit"] == b"s"
    meta = json.loads(ts.metadata[b"enginesim"])
    assert meta["table"] == "timeseries" and meta["units"]["speed_rpm"] == "rpm"
    v = pq.read_schema(full.path / "verdicts.parquet")
    assert json.loads(v.metadata[b"enginesim"])["table"] == "verdicts"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The README's first run, from the command line: (its results directory, the process)."""
    root = Path(__file__).parent.parent
    out = tmp_path_factory.mktemp("smoke") / "smoke"
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "run", str(root / "campaigns" / "smoke.toml"),
                        "--out", str(out), "--quiet"], capture_output=True, text=True)
    return out, r


def test_smoke_campaign_passes_from_the_command_line(smoke):
    """The README's first run: exit 0, every requirement judged, JUnit valid."""
    out, r = smoke
    assert r.returncode == 0, r.stdout + r.stderr
    assert "speed_recovers" in r.stdout and "exit 0" in r.stdout
    v = pd.read_parquet(out / "verdicts.parquet")
    assert len(v) == 16 and set(v.verdict) == {"pass"}
    xmlschema.XMLSchema(Path(__file__).parent / "data" / "junit.xsd").validate(out / "junit.xml")


@requires_chromium
def test_smoke_report_in_headless_chromium(smoke, tmp_path):
    """`enginesim report` of the smoke run, opened in headless Chromium (tests/browser.py):
    no console error, nothing fetched, every image decodes, and its screenshot is not blank."""
    from enginesim.cli import main
    out, r = smoke
    assert r.returncode == 0, r.stdout + r.stderr
    page = tmp_path / "report.html"
    assert main(["report", str(out), "--out", str(page)]) == 0
    v = visit(page)
    assert not v.console_errors and not v.page_errors and not v.blocked, (v.console_errors, v.page_errors, v.blocked)
    assert v.image_widths and min(v.image_widths) > 0 and v.tables >= 3
    assert ink(v.screenshot) > 0.02
