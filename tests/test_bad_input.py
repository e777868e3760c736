"""Bad input, table-driven: every case is a command line (with the files it needs) that
must end with exit 2 (or as the case says), one line on stderr that names the problem,
and nothing written. By class: campaign settings that could only fail at run time, work
beyond the limits, requirements that could only be skipped, bad paths and numbers,
engine values outside their physical range, corrupt results directories, a second
writer on one directory."""
import collections
import os
import shutil
import textwrap
from pathlib import Path

import pytest

from enginesim import cli
from enginesim.runner import locked, run_campaign

BASE = """
[campaign]
name = "bad"
engine = "{engine}"
dt_s = {dt_s}
ecs_period_s = {ecs_period_s}
record_hz = {record_hz}

[[scenario]]
name = "warm"
duration_s = {duration_s}
initial = {{ speed_rpm = 80.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 80.0 }}]
faults = [{{ kind = "CCMDropout", ccm = 3, t_on_s = 1.0 }}]
{more}

[[requirement]]
name = "speed"
kind = "always"
signal = "speed_rpm"
min = 50.0
{requirement}
"""


def campaign(tmp, engine="x62df", dt_s=0.001, ecs_period_s=0.01, record_hz=20, duration_s=2.0, more="",
             requirement="", name="c.toml") -> Path:
    p = Path(tmp) / name
    p.write_text(BASE.format(engine=engine, dt_s=dt_s, ecs_period_s=ecs_period_s, record_hz=record_hz,
                             duration_s=duration_s, more=more, requirement=requirement))
    return p


def refused(capsys, args, code=2, words=()):
    try:
        got = cli.main([str(a) for a in args])
    except SystemExit as e:             # argparse's own refusals (the same one line, exit 2)
        got = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code, err
    assert len(err) == 1 and err[0].startswith("enginesim: ") and "Traceback" not in err[0], err
    for w in words:
        assert w in err[0], (w, err[0])
    return err[0]


# ------------------------------------------------------------------ campaign settings and work

SETTINGS = [
    (dict(ecs_period_s=0.0105), ("ecs_period_s", "whole number of plant steps")),
    (dict(ecs_period_s=0.0005), ("ecs_period_s", "at least one plant step")),
    (dict(record_hz=7), ("record_hz", "whole number of ECS periods")),
    (dict(record_hz=1e6), ("record_hz", "at least one ECS period")),
    (dict(dt_s=1), ("dt_s", "1e-05 to 0.002 s")),
    (dict(dt_s=1e-9), ("dt_s", "1e-05 to 0.002 s")),
    (dict(ecs_period_s=5.0, record_hz=0.1), ("ecs_period_s", "at most 1 s")),
    (dict(dt_s=1e-5, duration_s=86400.0, more="\n".join(
        f'[[scenario]]\nname = "long{i}"\nduration_s = 86400.0' for i in range(20))),
     ("scenario-steps", "--force")),
    (dict(more='[[sweep]]\nname = "s_{initial.crank_deg}_{seed}"\nduration_s = 1.0\n'
               'over = { "initial.crank_deg" = { from = 0, to = 359, step = 0.01 }, seed = [1, 2, 3, 4, 5, 6, 7] }'),
     ("over:", "35901 x 7 = 251,307 scenarios", "200,000")),
    (dict(requirement='after = "fault:Nonsense"'), ("after: no fault kind 'Nonsense'",)),
    (dict(requirement='after = "fault:LoadStep"'), ("no selected scenario has LoadStep fault", "skipped")),
    (dict(requirement='from_s = 5.0'), ("from_s", "after every selected scenario has ended")),
    (dict(requirement='after = "fault"\nfrom_s = 1.5'), ("from_s", "window opens 1.5 s after the anchor")),
]


@pytest.mark.parametrize("kw, words", SETTINGS, ids=[f"settings{i}" for i in range(len(SETTINGS))])
def test_a_campaign_that_could_only_fail_later_is_refused_at_once(tmp_path, capsys, kw, words):
    f = campaign(tmp_path, **kw)
    refused(capsys, ["run", f, "--out", tmp_path / "r", "--quiet"], words=words)
    assert not (tmp_path / "r").exists()


def test_more_devices_than_there_are_is_one_line(tmp_path, capsys):
    f = campaign(tmp_path)
    refused(capsys, ["run", f, "--out", tmp_path / "r", "--quiet", "--devices", "99"], words=("--devices", "99"))
    assert not (tmp_path / "r").exists()


def test_results_larger_than_the_free_space_are_refused(tmp_path, capsys, monkeypatch):
    f = campaign(tmp_path)
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10_000, 9_000, 1_000))
    refused(capsys, ["run", f, "--out", tmp_path / "r", "--quiet"], words=("the results need about", "MB are free"))
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------ paths and numbers

def test_bad_paths_for_the_results_are_one_line(tmp_path, capsys):
    f = campaign(tmp_path)
    (tmp_path / "file").write_text("x")
    refused(capsys, ["run", f, "--out", tmp_path / "file", "--quiet"], words=("is a file",))
    refused(capsys, ["run", f, "--out", tmp_path / "file" / "r", "--quiet"], words=("lies under", "a file"))
    refused(capsys, ["run", f, "--out", tmp_path / "new", "--resume", "--quiet"], words=("nothing to resume",))
    assert not (tmp_path / "new").exists()
    if os.geteuid() != 0:                        # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        refused(capsys, ["run", f, "--out", ro / "r", "--quiet"], words=("not writable",))


@pytest.mark.parametrize("args, words", [
    (["demo", "--seconds", "nan"], ("--seconds", "finite")),
    (["demo", "--seconds", "inf"], ("--seconds", "finite")),
    (["demo", "--dt-ms", "nan"], ("--dt-ms", "finite")),
    (["demo", "--dt-ms", "1000"], ("--dt-ms", "0.01 to 2 ms")),
    (["demo", "--fuel-g", "-5"], ("--fuel-g", "3x rated")),
    (["demo", "--fuel-g", "nan"], ("--fuel-g", "finite")),
    (["demo", "--batch", "0"], ("--batch", "positive")),
    (["diff", "a", "b", "--tol", "nan"], ("--tol", "finite")),
    (["diff", "a", "b", "--tol", "-5"], ("--tol", ">= 0")),
    (["show", "a", "--worst", "0"], ("--worst", "positive")),
    (["run", "c.toml", "--out", "r", "--batch", "0"], ("--batch", "positive")),
])
def test_bad_numbers_on_the_command_line_are_one_line(capsys, args, words):
    refused(capsys, args, words=words)


def test_an_engine_value_outside_its_physical_range_is_one_line(tmp_path, capsys):
    src = Path(__file__).parents[1] / "enginesim" / "engines" / "x62df.toml"
    text = src.read_text()
    assert "inertia_kg_m2 = " in text
    lines = [("inertia_kg_m2 = 1e300" if ln.strip().startswith("inertia_kg_m2") else ln) for ln in text.splitlines()]
    eng = tmp_path / "heavy.toml"
    eng.write_text("\n".join(lines) + "\n")
    f = campaign(tmp_path, engine=str(eng))
    refused(capsys, ["run", f, "--out", tmp_path / "r", "--quiet"],
            words=("mechanics.inertia_kg_m2", "must be <= 100000000.0 kg m2"))


# ------------------------------------------------------------------ results directories

@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished results directory of the small campaign (copied by each case)."""
    d = tmp_path_factory.mktemp("done")
    f = campaign(d)
    outcome = run_campaign(f, d / "r")
    assert outcome.code == 0
    return d / "r"


CORRUPT = [("manifest.json", b'{"complete": tr'), ("run.json", b"[1, 2"), ("verdicts.parquet", b"PAR1\x00\x01"),
           ("scenarios.parquet", b""), ("batches/*/done.json", b"{")]


@pytest.mark.parametrize("name, data", CORRUPT, ids=[c[0].split("/")[-1] for c in CORRUPT])
@pytest.mark.parametrize("command", ["show", "judge", "diff", "report", "plot", "resume"])
def test_a_corrupt_results_file_is_one_line_naming_it(done, tmp_path, capsys, name, data, command):
    r = tmp_path / "r"
    shutil.copytree(done, r)
    target = next(r.glob(name))
    target.write_bytes(data)
    args = {"show": ["show", r], "judge": ["judge", r], "diff": ["diff", done, r], "report": ["report", r],
            "plot": ["plot", r, "--out", tmp_path / "plots"],
            "resume": ["run", r / "campaign.toml", "--out", r, "--resume", "--quiet"]}[command]
    needs = {"show": ("manifest.json", "scenarios.parquet", "verdicts.parquet"),
             "diff": ("manifest.json", "scenarios.parquet", "verdicts.parquet"),
             "resume": ("run.json", "done.json"), "plot": ("manifest.json", "scenarios.parquet", "verdicts.parquet"),
             "report": ("manifest.json", "scenarios.parquet", "verdicts.parquet"),
             "judge": ("manifest.json", "scenarios.parquet")}[command]
    if target.name not in needs:
        pytest.skip(f"{command} does not read {target.name}")
    if command == "resume":
        shutil.copy(done.parent / "c.toml", r / "campaign.toml")
    line = refused(capsys, args, words=(target.name,))
    assert "corrupt" in line or "missing" in line


def test_a_second_writer_on_one_directory_is_one_line(done, tmp_path, capsys):
    r = tmp_path / "r"
    shutil.copytree(done, r)
    f = done.parent / "c.toml"
    with locked(r):
        refused(capsys, ["judge", r], words=("another enginesim process", str(os.getpid())))
        refused(capsys, ["run", f, "--out", r, "--resume", "--quiet"], words=("another enginesim process",))
    fresh = tmp_path / "fresh"
    with locked(fresh):                 # two fresh runs into one new directory: the second waits for nobody
        refused(capsys, ["run", f, "--out", fresh, "--quiet"], words=("another enginesim process",))
    assert not (fresh / "run.json").exists()
    shard = tmp_path / "shard"
    run_campaign(f, shard, shard=(1, 1))
    m = tmp_path / "merged"
    with locked(m):
        refused(capsys, ["merge", m, shard], words=("another enginesim process",))
    assert cli.main(["judge", str(r)]) == 0 and not (r / ".enginesim.lock").exists()


def test_report_out_that_is_a_directory_is_one_line(done, tmp_path, capsys):
    refused(capsys, ["report", done, "--out", tmp_path], words=("is a directory",))


def test_an_unknown_or_missing_campaign_or_engine_is_one_line(tmp_path, capsys):
    refused(capsys, ["run", tmp_path / "none.toml", "--out", tmp_path / "r"], words=("none.toml", "cannot read"))
    f = campaign(tmp_path, engine="no_such_engine")
    refused(capsys, ["run", f, "--out", tmp_path / "r"], words=("no_such_engine",))
    assert not (tmp_path / "r").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent("""
        [campaign]
        name = "x"
        engine = "x62df"
        [[scenario]
        """))
    refused(capsys, ["run", bad, "--out", tmp_path / "r"], words=("TOML syntax",))
