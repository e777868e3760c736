"""The ECS under test from outside the package: a campaign's `[controller]` entry (a
factory in a module beside the campaign file, or an installed package), the command
line's --controller and --controller-setting, what the run records of it (manifest,
JUnit replay, diff), the refusals (resume and merge with another controller, a bad entry,
module, factory, mode or first commands, requirement names the controller does not
declare), each one line with exit 2 and nothing written."""
import json
import os
import shlex
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from enginesim import cli
from enginesim.campaign import CampaignError, parse_campaign
from enginesim.ecs.controllers import ControllerSpec, tree_digest
from enginesim.runner import RunError, merge, run_campaign

ROOT = Path(__file__).parents[1]

MODULE = '''
"""A test engineer's controller factory: the reference ECS with its own detection delay."""
from enginesim.ecs.reference import reference_ecs


def make(engine, *, dt_s, ecs_period_s, dtype, detect_s=0.5):
    return reference_ecs(engine, dt_s=dt_s, ecs_period_s=ecs_period_s, dtype=dtype, detect_s=detect_s)
'''

CAMPAIGN = '''
[campaign]
name = "outside"
engine = "x62df"
record_hz = 10
{controller}

[[scenario]]
name = "warm_80"
duration_s = 2.0
initial = {{ speed_rpm = 80.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 80.0 }}]

[[scenario]]
name = "ccm3_80"
duration_s = 2.0
initial = {{ speed_rpm = 80.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 80.0 }}]
faults = [{{ kind = "CCMDropout", ccm = 3, t_on_s = 0.5 }}]

[[requirement]]
name = "speed_band"
kind = "always"
signal = "speed_rpm"
min = 55.0
max = 90.0
{extra}
'''


def write(d: Path, controller='[controller]\nentry = "outside_ecs:make"\nsettings = { detect_s = 0.4 }',
          extra="", module=MODULE, name="c.toml", module_name="outside_ecs") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    if module is not None:
        (d / f"{module_name}.py").write_text(textwrap.dedent(module))
    p = d / name
    p.write_text(CAMPAIGN.format(controller=controller, extra=extra))
    return p


@pytest.fixture(scope="module")
def night(tmp_path_factory):
    """A campaign with an entry beside it, run through the CLI: (its file, results dir)."""
    d = tmp_path_factory.mktemp("outside")
    f = write(d)
    assert cli.main(["run", str(f), "--out", str(d / "r"), "--quiet"]) == 0
    return f, d / "r"


def test_an_entry_beside_the_campaign_file_is_run_and_recorded(night):
    f, out = night
    m = json.loads((out / "manifest.json").read_text())
    c = m["controller"]
    assert (c["kind"], c["entry"], c["settings"], c["distribution"]) == ("entry", "outside_ecs:make",
                                                                           {"detect_s": 0.4}, None)
    assert c["sha256"] == tree_digest(f.parent / "outside_ecs.py") and m["mode"] == "fused"     # auto: fusable
    assert "ccm_3_lost" in m["controller_names"]["alarm_names"]
    props = {p.get("name"): p.get("value") for p in ET.parse(out / "junit.xml").getroot().iter("property")}
    assert props["replay"].startswith(f"enginesim run {f.resolve()} --only ")


def test_command_line_options_override_the_file_and_travel_into_the_replay(night, tmp_path, monkeypatch):
    f, _ = night
    out = tmp_path / "r"
    monkeypatch.chdir(f.parent)         # the campaign named relative to the working directory
    assert cli.main(["run", f.name, "--out", str(out), "--quiet", "--controller-setting", "detect_s=0.3"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["controller"]["settings"] == {"detect_s": 0.3}
    props = [p.get("value") for p in ET.parse(out / "junit.xml").getroot().iter("property") if p.get("name") == "replay"]
    assert props[0].endswith("--controller outside_ecs:make --controller-setting detect_s=0.3")
    # the replay command, run as it is from inside the run's directory, reproduces the
    # scenario with the run's controller options, beside that directory
    replay = shlex.split(props[0])
    assert Path(replay[2]) == f.resolve() and Path(replay[replay.index("--out") + 1]).is_absolute()
    monkeypatch.chdir(out)
    assert cli.main(replay[1:] + ["--quiet"]) == 0
    scenario = replay[replay.index("--only") + 1]
    r = json.loads((tmp_path / f"r-replay-{scenario}" / "manifest.json").read_text())
    assert r["controller"]["settings"] == {"detect_s": 0.3} and r["scenarios"] == 1


def test_diff_reports_a_controller_change_in_its_first_line(night, tmp_path, capsys):
    f, out = night
    other = tmp_path / "other"
    assert cli.main(["run", str(f), "--out", str(other), "--quiet", "--controller-setting", "detect_s=0.3"]) == 0
    capsys.readouterr()
    cli.main(["diff", str(out), str(other)])
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("controller CHANGED: ") and 'settings {"detect_s": 0.4} -> {"detect_s": 0.3}' in first
    cli.main(["diff", str(out), str(out)])
    assert capsys.readouterr().out.splitlines()[0].startswith("controller unchanged: outside_ecs:make (sha256 ")


def test_a_resume_with_another_controller_and_a_merge_of_shards_of_two_controllers_are_refused(night, tmp_path):
    f, _ = night

    def stop(key):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(f, tmp_path / "r", batch=1, on_batch=stop)
    with pytest.raises(RunError, match=r"--resume: the controller differs .*settings"):
        run_campaign(f, tmp_path / "r", batch=1, resume=True, controller_settings=(("detect_s", 0.3),))
    assert run_campaign(f, tmp_path / "r", batch=1, resume=True).code == 0
    run_campaign(f, tmp_path / "s1", shard=(1, 2))
    run_campaign(f, tmp_path / "s2", shard=(2, 2), controller_settings=(("detect_s", 0.3),))
    with pytest.raises(RunError, match="merge: .* ran another controller"):
        merge(tmp_path / "m", [tmp_path / "s1", tmp_path / "s2"])
    assert not (tmp_path / "m").exists()


def _refused(capsys, args, *words):
    code = cli.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("enginesim: "), err
    for w in words:
        assert w in err[0], (w, err[0])


BAD_MODULES = {
    "raises_on_import": ("x = 1\n\nraise ValueError('boom at import')\n", ("does not import", "ValueError: boom at import",
                                                                            "bad_ecs.py:3")),
    "syntax": ("def make(:\n    pass\n", ("SyntaxError", "bad_ecs.py:1")),
    "no_factory": ("def other():\n    pass\n", ("has no 'make'",)),
    "factory_raises": ("def make(engine, **kw):\n    raise RuntimeError('no gains given')\n",
                       ("the factory raised RuntimeError: no gains given", "bad_ecs.py:2")),
    "no_controller": ("def make(engine, **kw):\n    return 'not a controller'\n",
                      ("returned no controller", "str has no init(engine, batch_size)")),
    "numpy_in_fused": ('''
import numpy as np
class C:
    def init(self, engine, b):
        return np.zeros(b)
    def step(self, s, x, t):
        return s, {"fcv_pct": np.full((len(s), 2), 50.0)}
def make(engine, **kw):
    return C()
''', ("mode fused", "not declared pure JAX")),
    "wrong_shape": ('''
import numpy as np
class C:
    def init(self, engine, b):
        return np.zeros(b)
    def step(self, s, x, t):
        return s, {"fcv_pct": np.full((len(s), 7), 50.0)}
def make(engine, **kw):
    return C()
''', ("command 'fcv_pct': shape (2, 7), expected (2, 2)",)),
}


@pytest.mark.parametrize("case", sorted(BAD_MODULES))
def test_a_bad_module_or_factory_is_refused_with_one_line_before_anything_is_written(tmp_path, capsys, case):
    source, words = BAD_MODULES[case]
    mode = '\nmode = "fused"' if case == "numpy_in_fused" else ""
    f = write(tmp_path, controller=f'[controller]\nentry = "bad_ecs:make"', module=source, module_name="bad_ecs")
    f.write_text(f.read_text().replace('record_hz = 10', 'record_hz = 10' + mode))
    sys.modules.pop("bad_ecs", None)
    _refused(capsys, ["run", str(f), "--out", str(tmp_path / "r"), "--quiet"], *words)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("args, words", [
    (["--controller", "nowhere_ecs:make"], ("no module 'nowhere_ecs'", "not an installed package")),
    (["--controller", "not an entry"], ("--controller", "package.module:factory")),
    (["--controller-setting", "no_equals_sign"], ("--controller-setting", "KEY=VALUE")),
    (["--controller-setting", "detect_s=fast"], ("the factory raised", "detect_s")),
])
def test_bad_command_line_controller_options_are_one_line(night, tmp_path, capsys, args, words):
    f, _ = night
    _refused(capsys, ["run", str(f), "--out", str(tmp_path / "r"), "--quiet", *args], *words)
    assert not (tmp_path / "r").exists()


def test_requirement_names_are_checked_against_what_the_loaded_controller_declares(tmp_path, capsys):
    """The example NumPy ECS declares fuel_cmd_pct and the overspeed alarm, and nothing of
    the reference ECS's (no ccm_*_lost): checked once it is loaded, before any batch."""
    d = ROOT / "examples" / "simple_ecs"
    ok = '\n[[requirement]]\nname = "no_overspeed"\nkind = "never"\nevent = "overspeed"\n' \
         '\n[[requirement]]\nname = "fuel"\nkind = "always"\nsignal = "fuel_cmd_pct"\nmax = 110.0\n'
    bad = '\n[[requirement]]\nname = "ccm"\nkind = "event_within"\nevent = "ccm_*_lost"\nafter = "fault"\nwithin_s = 1.0\n'
    f = write(tmp_path, controller=f'[controller]\nentry = "simple_ecs:make"\npath = ["{d}"]', extra=ok, module=None)
    g = write(tmp_path, controller=f'[controller]\nentry = "simple_ecs:make"\npath = ["{d}"]', extra=ok + bad,
              module=None, name="bad.toml")
    _refused(capsys, ["run", str(g), "--out", str(tmp_path / "r"), "--quiet"], "[[requirement]] 4 'ccm'",
             "'ccm_*_lost' matches no event code")
    assert not (tmp_path / "r").exists()
    outcome = run_campaign(f, tmp_path / "ok", only=("warm_80",))
    assert set(outcome.verdicts.verdict) == {"pass"} and outcome.verdicts.requirement.tolist() == [
        "speed_band", "no_overspeed", "fuel"]
    # judge checks an edited campaign against the stored columns
    edited = tmp_path / "edited.toml"
    edited.write_text(f.read_text().replace('signal = "fuel_cmd_pct"', 'signal = "gas_share"'))
    _refused(capsys, ["judge", str(tmp_path / "ok"), "--campaign", str(edited)], "unknown signal 'gas_share'")


@pytest.mark.parametrize("text, words", [
    ('[ecs]\ndetect_s = 0.3\n[controller]\nentry = "a:b"', ("[controller]", "not both")),
    ('[controller]\nentry = "a.b"', ("[controller]", "entry", "package.module:factory")),
    ('[controller]\nentry = "a:b"\nfmu = "x.fmu"', ("exactly one",)),
    ('[controller]\nentry = "a:b"\nmapping = { x = "speed_a" }', ("mapping: only for an FMU",)),
    ('[controller]\nfmu = "x.fmu"\npath = ["."]', ("path: only for an entry",)),
    ('[controller]\nentry = "a:b"\nsettings = 3', ("settings: expected a table",)),
    ('[controller]\nentry = "a:b"\ngains = 3', ("gains: unknown key",)),
    ('[controller]\nentry = "a:b"\nsettings = { t = 1979-05-27 }', ("settings: t: expected a string, number",)),
])
def test_a_bad_controller_table_is_one_line(text, words):
    with pytest.raises(CampaignError) as e:
        parse_campaign(CAMPAIGN.format(controller=text, extra=""), source="c.toml")
    for w in words:
        assert w in str(e.value), str(e.value)


def test_an_installed_package_is_recorded_with_its_distribution_and_version(tmp_path):
    """examples/simple_ecs installed (into a target directory): the identity names the
    distribution and its version, and the sha256 covers the installed package."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--target", str(target), str(ROOT / "examples" / "simple_ecs")], check=True,
                   capture_output=True)
    code = ("import json, enginesim as es; from enginesim.ecs.controllers import ControllerSpec, build, identity; "
            "cs = ControllerSpec(entry='simple_ecs:make'); spec = es.load_engine('x62df'); "
            "c = build(cs, spec, dt_s=1e-3, ecs_period_s=0.01, dtype='float32'); print(json.dumps(identity(cs, c)))")
    env = {**os.environ, "PYTHONPATH": str(target)}
    r = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env,
                       cwd=tmp_path)
    ident = json.loads(r.stdout.strip().splitlines()[-1])
    assert (ident["distribution"], ident["version"]) == ("simple-ecs", "0.1.0")
    assert ident["path"] == str(target / "simple_ecs") and ident["sha256"] == tree_digest(target / "simple_ecs")


def test_parsing_a_campaign_imports_nothing(tmp_path):
    f = write(tmp_path, controller='[controller]\nentry = "never_imported_ecs:make"',
              module="raise RuntimeError('imported')\n", module_name="never_imported_ecs")
    c = parse_campaign(f.read_text(), source=str(f), base=tmp_path)
    assert c.controller.entry == "never_imported_ecs:make" and c.controller.base == str(tmp_path)
    assert "never_imported_ecs" not in sys.modules


def test_settings_from_the_command_line_are_toml_values():
    from enginesim.ecs.controllers import parse_setting
    assert parse_setting("kp=0.5") == ("kp", 0.5) and parse_setting("on=true") == ("on", True)
    assert parse_setting("gains=[1, 2]") == ("gains", [1, 2]) and parse_setting("name=fast") == ("name", "fast")
    cs = ControllerSpec(entry="a:b").overridden(None, [("kp", 0.5)])
    assert cs.cli_args() == ["--controller", "a:b", "--controller-setting", "kp=0.5"]


def test_fuzzing_runs_the_controller_of_the_command_line_and_its_replay_file_names_it(night, tmp_path, capsys):
    # detect_s 0.3 on the command line, as the tests above (the file says 0.4): the replay's
    # run below is one warm scenario of this campaign, as their replay is, and so reuses their
    # compiled program instead of compiling one of its own (the search's batch compiles its own)
    f, _ = night
    fuzz_toml = f.read_text() + '\n[fuzz]\nkinds = ["CCMDropout"]\nbatch = 4\n'
    g = f.parent / "fuzz_me.toml"
    g.write_text(fuzz_toml)
    code = cli.main(["fuzz", str(g), "--budget", "4", "--quiet", "--out", str(tmp_path / "fz"),
                     "--controller-setting", "detect_s=0.3"])
    assert code in (0, 1), capsys.readouterr().err
    report = json.loads((tmp_path / "fz" / "fuzz.json").read_text())
    assert report["simulations"] == 4
    # the replay file of a violation names the controller as the run had it (absolute paths)
    import dataclasses

    from enginesim.campaign import load_campaign
    from enginesim.fuzz import FuzzReport
    c = load_campaign(g)
    cs = c.controller.overridden(None, [("detect_s", 0.3)])
    sc = dataclasses.replace(c.scenarios[0], name="x")
    rep = FuzzReport(campaign="c", budget=4, falsified=True, simulations=1, first_falsified=1, wall_s=0.0,
                     worst=None, history=None, requirement=c.requirements[0], counterexample=sc, shrunk=sc,
                     margin=-1.0, engine="x62df", settings=c.settings, controller=cs, mode="fused")
    (tmp_path / "elsewhere").mkdir()
    replay = tmp_path / "elsewhere" / "replay.toml"
    replay.write_text(rep.replay_toml())
    again = load_campaign(replay)
    assert again.controller.entry == "outside_ecs:make" and again.controller.path == (str(f.parent),)
    assert again.controller.settings_dict == {"detect_s": 0.3}
    assert run_campaign(replay, tmp_path / "rr").scenarios.status.tolist() == ["ok"]
