"""The batched falsifier (`enginesim fuzz`): it finds a planted ECS bug within its budget,
shrinks the counterexample to the one fault that matters, and the replay file it writes
reproduces the verdict and margin through `enginesim run`."""
import math
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from enginesim.sim import faults as flt
from enginesim.campaign import load_campaign, parse_campaign, scenario_from_table, scenario_to_table
from enginesim.fuzz import _scale, _simpler, fuzz, write_report
from enginesim.testbench.requirements import Requirement
from enginesim.testing import FaultSpace

DATA = Path(__file__).parent.parent / "campaigns"
BUDGET = 96


@pytest.fixture(scope="session")
def planted(tmp_path_factory):
    """The fuzzer against the broken ECS (the rail backup never takes over)."""
    campaign = load_campaign(DATA / "planted_bug.toml")
    report = fuzz(campaign, BUDGET)          # the campaign's [fuzz] table: 16 at a time, seed 0
    out = tmp_path_factory.mktemp("fuzz")
    write_report(report, out)
    return campaign, report, out


def test_planted_bug_is_found_within_the_budget_and_shrunk_to_one_fault(planted):
    _, report, out = planted
    assert report.falsified and report.first_falsified <= BUDGET
    assert report.simulations == report.first_falsified     # the search stops at the first violation
    assert report.requirement.name == "rail_floor" and report.margin < 0
    # the fault that matters: CCM 2 hosts the rail controller; shrunk to its simplest form
    assert report.shrunk.faults == (flt.CCMDropout(ccm=2, t_on_s=1.0),)
    assert len(report.counterexample.faults) >= len(report.shrunk.faults)
    assert report.shrink_simulations > 0
    assert (out / "replay.toml").exists() and (out / "fuzz.json").exists()
    h = pd.read_parquet(out / "history.parquet")
    assert len(h) == report.simulations and (h.objective < 0).any()


def test_the_shrunk_fault_passes_with_the_working_ecs(planted, tmp_path):
    # the same scenario against the reference ECS with its takeover: the bug is the cause
    _, report, out = planted
    text = (out / "replay.toml").read_text().replace("rail_takeover_s = inf", "")
    good = tmp_path / "good.toml"
    good.write_text(text)
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "run", str(good), "--out", str(tmp_path / "r"),
                        "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_replay_file_reproduces_the_verdict_and_margin(planted, tmp_path):
    _, report, out = planted
    replay = load_campaign(out / "replay.toml")
    assert [e.scenario for e in replay.entries] == [report.shrunk]
    assert replay.ecs.rail_takeover_s == math.inf
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "run", str(out / "replay.toml"), "--out",
                        str(tmp_path / "replay"), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    v = pd.read_parquet(tmp_path / "replay" / "verdicts.parquet")
    assert v.verdict.tolist() == ["fail"]
    # another batch and padding, same bits: a scenario's results do not depend on its batch
    assert v.margin.iloc[0] == report.margin


def test_fuzz_cli_exit_codes(tmp_path):
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "fuzz", str(DATA / "planted_bug.toml"),
                        "--budget", "0"], capture_output=True, text=True)
    assert r.returncode == 2 and "budget" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "fuzz", str(DATA / "planted_bug.toml"),
                        "--budget", "4", "--kinds", "Meteor"], capture_output=True, text=True)
    assert r.returncode == 2 and "Meteor" in r.stderr and "Traceback" not in r.stderr


def test_scenario_tables_round_trip(x62):
    space = FaultSpace(x62, duration_s=30.0)
    import numpy as np
    rng = np.random.default_rng(3)
    pick = lambda d: d.value(int(rng.integers(d.size)))
    for i in range(200):
        sc = space.scenario(pick, f"s{i}")
        back, engine = scenario_from_table(scenario_to_table(sc, engine="x62df"))
        assert back == sc and engine == "x62df"


def test_fuzz_table_is_checked():
    base = '[campaign]\nname = "c"\nengine = "x62df"\n[[scenario]]\nname = "a"\nduration_s = 1.0\n'
    assert parse_campaign(base + '[fuzz]\nkinds = ["BusLoss"]\n').fuzz.kinds == ("BusLoss",)
    for bad, key in (('kinds = ["Meteor"]', "kinds"), ("max_faults = 0", "max_faults"), ("budget = 3", "budget")):
        with pytest.raises(ValueError, match=rf"\[fuzz\]: {key}"):
            parse_campaign(base + f"[fuzz]\n{bad}\n")


def test_ecs_table_is_checked():
    base = '[campaign]\nname = "c"\nengine = "x62df"\n[[scenario]]\nname = "a"\nduration_s = 1.0\n'
    assert parse_campaign(base + "[ecs]\ndetect_s = 0.8\n").ecs.detect_s == 0.8
    for bad, key in (("detect_s = -1.0", "detect_s"), ("nonsense = 1", "nonsense"), ("detect_s = nan", "detect_s"),
                     ("speed_window_deg = 1000.0", "speed_window_deg")):
        with pytest.raises(ValueError, match=rf"\[ecs\]: {key}"):
            parse_campaign(base + f"[ecs]\n{bad}\n")


def test_shrink_steps_and_scales():
    space = FaultSpace(__import__("enginesim").load_engine("x62df"), duration_s=30.0)
    f = flt.SensorFault(sensor="rail_p_a", mode="offset", t_on_s=9.0, t_off_s=11.0, value=-37.0)
    simpler = _simpler(space, f)
    assert flt.SensorFault(sensor="rail_p_a", mode="offset", t_on_s=1.0, t_off_s=3.0, value=-37.0) in simpler
    assert flt.SensorFault(sensor="rail_p_a", mode="offset", t_on_s=5.0, t_off_s=7.0, value=-37.0) in simpler
    assert any(g.t_off_s == math.inf and g.t_on_s == 9.0 for g in simpler)
    assert {g.value for g in simpler} >= {0.0, -40.0}
    assert _scale(Requirement(name="r", kind="always", signal="rail_p_bar", min=500.0)) == 500.0
    assert _scale(Requirement(name="r", kind="always", signal="speed_rpm", min=50.0, max=70.0)) == 20.0
