"""An FMI co-simulation FMU as the ECS under test: FMUs built here from C sources
(`tests/fmu/`) with the system C compiler and the FMI headers fmpy ships, FMI 2.0 and 3.0
builds of one small ECS (a PI speed governor on speed_a, a PI rail pressure controller on
rail_p_a), run by campaigns in host mode. Its verdicts, its identity in the manifest, and
the isolation of an FMU that crashes (its batch's scenarios are errors, the run goes on)
or returns Error (that scenario is an error with the FMU's log line, the batch goes on);
and every bad FMU refused with one line before anything is written."""
import hashlib
import json
import shutil
import sys
import zipfile
from pathlib import Path

import pandas as pd
import pytest

pytest.importorskip("fmpy")
if shutil.which("cc") is None:
    pytest.skip("no C compiler to build the test FMUs", allow_module_level=True)

import enginesim as es  # noqa: E402
from enginesim import cli
from enginesim.runner import run_campaign

sys.path.insert(0, str(Path(__file__).parent / "fmu"))
import build  # noqa: E402

CAMPAIGN = """
[campaign]
name = "fmu_ecs"
engine = "x62df"
record_hz = 10

[controller]
fmu = "{fmu}"
{extra}

[[scenario]]
name = "steady_60rpm"
duration_s = 10.0
initial = {{ speed_rpm = 60.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 60.0 }}]

[[scenario]]
name = "steady_90rpm"
duration_s = 10.0
initial = {{ speed_rpm = 90.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 90.0 }}]

[[scenario]]
name = "load_step_60rpm"
duration_s = 10.0
initial = {{ speed_rpm = 60.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 60.0 }}]
faults = [{{ kind = "LoadStep", t_on_s = 5.0, scale = 1.3 }}]

[[requirement]]
name = "speed_held_60"
kind = "always"
signal = "speed_cycle_rpm"
min = 57.6
max = 62.4
from_s = 3.0
scenarios = ["*_60rpm"]

[[requirement]]
name = "speed_held_90"
kind = "always"
signal = "speed_cycle_rpm"
min = 86.4
max = 93.6
from_s = 3.0
scenarios = ["steady_90rpm"]

[[requirement]]
name = "speed_within_half_rpm"
description = "tighter than a PI governor holds through a 30 % load step"
kind = "always"
signal = "speed_cycle_rpm"
min = 59.3
max = 60.7
from_s = 5.0
# (0.7 rpm: the steady run holds 59.46 rpm and above from 5 s, once its integrator has made up
# for its warm start's propeller-law fuel, about 4 % short of the plant's part-load
# consumption; speed_cycle_rpm times each cycle to the 1 ms step, 0.06 rpm at 60 rpm)
scenarios = ["*_60rpm"]

[[requirement]]
name = "rail_held"
kind = "always"
signal = "rail_p_bar"
min = 800.0
max = 1000.0
from_s = 3.0
"""

# what the PI governor and rail controller give on these scenarios (both FMI versions)
EXPECTED = {("steady_60rpm", "speed_held_60"): "pass", ("load_step_60rpm", "speed_held_60"): "pass",
            ("steady_90rpm", "speed_held_90"): "pass", ("steady_60rpm", "speed_within_half_rpm"): "pass",
            ("load_step_60rpm", "speed_within_half_rpm"): "fail", ("steady_60rpm", "rail_held"): "pass",
            ("steady_90rpm", "rail_held"): "pass", ("load_step_60rpm", "rail_held"): "pass"}


@pytest.fixture(scope="session")
def fmus(tmp_path_factory, x62):
    d = tmp_path_factory.mktemp("fmus")
    out = {f"ecs{v}": build.build(d, x62, version=v, name=f"ecs{v}") for v in (2, 3)}
    out["crash"] = build.build(d, x62, version=2, name="crash", params={"crash_above_rpm": 85.0})
    out["error"] = build.build(d, x62, version=3, name="error", params={"error_above_rpm": 85.0})
    out["once"] = build.build(d, x62, version=2, name="once", once=True)
    out["me"] = build.build(d, x62, version=2, name="me", cosim=False)
    out["nobin"] = build.build(d, x62, version=3, name="nobin", binary=False)
    out["renamed"] = build.build(d, x62, version=3, name="renamed", names={"speed_a": "n_engine_rpm"},
                                 extra_inputs=("spare_in",))
    out["boolean"] = build.build(d, x62, version=2, name="boolean", extra_inputs=("rcs_start:bool",))
    return out


def campaign_file(tmp_path, fmu, extra="", name="c.toml"):
    p = tmp_path / name
    p.write_text(CAMPAIGN.format(fmu=fmu, extra=extra))
    return p


@pytest.fixture(scope="session")
def runs(fmus, tmp_path_factory):
    """The campaign with the FMI 2.0 and 3.0 builds: {version: (outcome, campaign file)}."""
    out = {}
    for v in (2, 3):
        d = tmp_path_factory.mktemp(f"fmi{v}")
        f = campaign_file(d, fmus[f"ecs{v}"])
        out[v] = (run_campaign(f, d / "r"), f)
    return out


@pytest.mark.parametrize("version", [2, 3])
def test_an_fmu_campaign_gives_the_expected_verdicts(runs, fmus, version):
    outcome, _ = runs[version]
    v = outcome.verdicts
    got = {(r.scenario, r.requirement): r.verdict for r in v.itertuples()}
    assert got == EXPECTED
    assert outcome.code == 1 and set(outcome.scenarios.status) == {"ok"}
    m = json.loads((outcome.path / "manifest.json").read_text())
    c = m["controller"]
    assert m["mode"] == "host" and c["kind"] == "fmu" and c["fmi_version"] == f"{version}.0"
    assert c["sha256"] == hashlib.sha256(fmus[f"ecs{version}"].read_bytes()).hexdigest()
    with zipfile.ZipFile(fmus[f"ecs{version}"]) as z:
        assert c["guid"] in z.read("modelDescription.xml").decode()


def test_fmi2_and_fmi3_builds_of_one_ecs_give_the_same_run_bit_for_bit(runs):
    a = es.open_results(runs[2][0].path).timeseries()
    b = es.open_results(runs[3][0].path).timeseries()
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    # the governor holds the load step's instantaneous speed (the firing ripple, about
    # +-1.2 rpm, on top) within 4 rpm: it is really governing (measured 56.5 rpm)
    ls = a[(a.scenario == "load_step_60rpm") & (a.t_s > 3.0)]
    assert ls.fcv_pct_1.std() > 0 and 56.0 < ls.speed_rpm.min() < 59.5


def test_a_crashing_fmu_makes_its_batch_errors_and_the_run_goes_on(fmus, tmp_path):
    f = campaign_file(tmp_path, fmus["crash"])
    outcome = run_campaign(f, tmp_path / "r", batch=1)            # one batch per scenario
    s = outcome.scenarios.set_index("scenario")
    assert s.loc["steady_90rpm", "status"] == "error"
    assert "died" in s.loc["steady_90rpm", "failed_detail"] and "SIGSEGV" in s.loc["steady_90rpm", "failed_detail"]
    assert list(s.loc[["steady_60rpm", "load_step_60rpm"], "status"]) == ["ok", "ok"]
    assert outcome.code == 3 and (tmp_path / "r" / "manifest.json").is_file()
    v = outcome.verdicts.set_index(["scenario", "requirement"]).verdict
    assert v["steady_90rpm", "speed_held_90"] == "error" and v["steady_60rpm", "speed_held_60"] == "pass"


def test_an_fmu_error_stops_its_scenario_with_the_fmu_log_line_and_the_batch_goes_on(fmus, runs, tmp_path):
    f = campaign_file(tmp_path, fmus["error"])
    outcome = run_campaign(f, tmp_path / "r")
    s = outcome.scenarios.set_index("scenario")
    assert s.loc["steady_90rpm", "status"] == "error" and s.loc["steady_90rpm", "failed_stage"] == "controller"
    assert "setpoint 90.0 rpm above this ECS's limit of 85.0 rpm" in s.loc["steady_90rpm", "failed_detail"]
    assert s.loc["steady_90rpm", "failed_t_s"] == pytest.approx(0.01)      # its first doStep
    assert set(s.drop("steady_90rpm").status) == {"ok"}
    # the others ran as in a batch without the failing FMU instance: bit for bit
    ts = es.open_results(outcome.path).timeseries()
    ref = es.open_results(runs[3][0].path).timeseries()
    keep = lambda t: t[t.scenario != "steady_90rpm"].reset_index(drop=True)
    pd.testing.assert_frame_equal(keep(ts), keep(ref), check_exact=True)


def _refused(args, capsys, *words):
    """The CLI's one line (exit 2) naming `words`, and nothing written."""
    code = cli.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("enginesim: "), err
    for w in words:
        assert w in err[0], (w, err[0])


@pytest.mark.parametrize("which, words", [
    ("missing", ("no such file",)),
    ("text", ("not an FMU", "zip")),
    ("zip", ("not an FMU", "modelDescription.xml")),
    ("me", ("no co-simulation",)),
    ("nobin", ("no binary for this platform", "x86_64-linux")),
    ("once", ("only once per process",)),
    ("renamed", ("'n_engine_rpm'", "no interface signal", "mapping")),
    ("boolean", ("input 'rcs_start' has type Boolean", "exchanges Real")),
])
def test_a_bad_fmu_is_refused_with_one_line_before_anything_is_written(fmus, tmp_path, capsys, which, words):
    if which == "missing":
        fmu = tmp_path / "absent.fmu"
    elif which == "text":
        fmu = tmp_path / "text.fmu"
        fmu.write_text("not a zip")
    elif which == "zip":
        fmu = tmp_path / "empty.fmu"
        with zipfile.ZipFile(fmu, "w") as z:
            z.writestr("readme.txt", "no model description")
    else:
        fmu = fmus[which]
    f = campaign_file(tmp_path, fmu)
    _refused(["run", str(f), "--out", str(tmp_path / "r"), "--quiet"], capsys, *words)
    assert not (tmp_path / "r").exists()


def test_mapping_and_ignore_match_fmu_variables_to_the_interface(fmus, tmp_path, capsys):
    """The renamed FMU calls speed_a n_engine_rpm and has a spare input: mapped and ignored
    it runs; a mapping to a name the interface lacks is refused."""
    bad = campaign_file(tmp_path, fmus["renamed"], 'mapping = { n_engine_rpm = "speed_z" }\nignore = ["spare_in"]',
                        "bad.toml")
    _refused(["run", str(bad), "--out", str(tmp_path / "bad"), "--quiet"], capsys, "'speed_z'", "no interface signal")
    good = campaign_file(tmp_path, fmus["renamed"], 'mapping = { n_engine_rpm = "speed_a" }\nignore = ["spare_in"]',
                         "good.toml")
    outcome = run_campaign(good, tmp_path / "good", only=("steady_60rpm",))
    assert outcome.scenarios.status.tolist() == ["ok"]
    m = json.loads((tmp_path / "good" / "manifest.json").read_text())
    assert m["controller"]["mapping"] == {"n_engine_rpm": "speed_a"} and m["controller"]["ignore"] == ["spare_in"]


def test_an_fmu_that_writes_few_commands_is_warned_about_once(fmus, x62, recwarn):
    from enginesim.ecs.controllers import ControllerSpec
    from enginesim.fmi import load_fmu
    c = load_fmu(ControllerSpec(fmu=str(fmus["ecs2"])), x62, dt_s=1e-3, ecs_period_s=0.01, dtype="float32")
    w = [str(x.message) for x in recwarn if "nominal frame" in str(x.message)]
    assert len(w) == 1 and "writes 14 of the" in w[0] and "inj_soi_* (12)" in w[0]
    assert c.outputs[:2] == ["inj_dur_1_1", "inj_dur_1_2"] and c.inputs == list(build.INPUTS)
