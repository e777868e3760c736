"""A run's identity and its writes under stress: a resume refused when anything it resumes
differs (campaign, engine file, mode, controller, package source, JAX), a full disk as one
line that loses nothing (resuming after space is freed equals an uninterrupted run, bit
for bit, with no temporary file left), a vacuous green night turned red, an empty shard
as a valid empty directory that merge accepts, and Dask's relative paths and lost
batches."""
import errno
import json
import os
import re
import types
from pathlib import Path

import pandas as pd
import pytest

from enginesim import cli, runner
from enginesim.runner import RunError, merge, run_campaign
from helpers import assert_same_results, results_tables

CAMPAIGN = """
[campaign]
name = "rel"
engine = "{engine}"
record_hz = 10

[[scenario]]
name = "a"
duration_s = 2.0
initial = {{ speed_rpm = 80.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 80.0 }}]

[[scenario]]
name = "b"
duration_s = 2.0
initial = {{ speed_rpm = 70.0 }}
commands = [{{ t_s = 0.0, speed_setpoint_rpm = 70.0 }}]
faults = [{{ kind = "CCMDropout", ccm = 3, t_on_s = 0.5 }}]

[[requirement]]
name = "speed"
kind = "always"
signal = "speed_rpm"
min = 40.0
{extra}
"""


def write(d: Path, engine="x62df", extra="", name="c.toml") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    p = d / name
    p.write_text(CAMPAIGN.format(engine=engine, extra=extra))
    return p




@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    d = tmp_path_factory.mktemp("whole")
    f = write(d)
    assert run_campaign(f, d / "r", batch=1).code == 0
    return f, d / "r"


def _interrupted(f, out):
    def stop(key):
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        run_campaign(f, out, batch=1, on_batch=stop)


def test_a_resume_is_refused_when_what_it_resumes_differs(whole, tmp_path, monkeypatch):
    f, _ = whole
    d = tmp_path / "c"
    own = Path(__file__).parents[1] / "enginesim" / "engines" / "x62df.toml"
    eng = d / "engine.toml"
    d.mkdir()
    eng.write_text(own.read_text())
    g = write(d, engine="engine.toml")
    out = tmp_path / "r"
    _interrupted(g, out)
    # the engine file changed under the run (the campaign file did not)
    eng.write_text(re.sub(r"(?m)^friction_mep_bar = ([0-9.]+)", lambda m: f"friction_mep_bar = {float(m[1]) * 1.1}",
                          own.read_text()))
    assert eng.read_text() != own.read_text()
    with pytest.raises(RunError, match="--resume: an engine file differs"):
        run_campaign(g, out, batch=1, resume=True)
    eng.write_text(own.read_text())
    with pytest.raises(RunError, match="--resume: the mode differs .*'fused' there, 'host' now"):
        run_campaign(g, out, batch=1, resume=True, mode="host")
    with pytest.raises(RunError, match="--resume: the controller differs"):
        run_campaign(g, out, batch=1, resume=True, controller_settings=(("detect_s", 0.3),))
    real = runner.package_identity()
    monkeypatch.setattr(runner, "package_identity", lambda: {**real, "sha256": "0" * 64})
    with pytest.raises(RunError, match="--resume: enginesim's source differs"):
        run_campaign(g, out, batch=1, resume=True)
    monkeypatch.undo()
    real_jax = runner.jax_identity()
    monkeypatch.setattr(runner, "jax_identity", lambda: {**real_jax, "jaxlib": "0.0.1"})
    with pytest.raises(RunError, match="--resume: the JAX backend or version differs"):
        run_campaign(g, out, batch=1, resume=True)
    monkeypatch.undo()
    g.write_text(g.read_text().replace("record_hz = 10", "record_hz = 20"))
    with pytest.raises(RunError, match="--resume: the campaign file differs"):
        run_campaign(g, out, batch=1, resume=True)
    g.write_text(g.read_text().replace("record_hz = 20", "record_hz = 10"))
    assert run_campaign(g, out, batch=1, resume=True, devices=1).code == 0     # the device count may differ
    sc = pd.read_parquet(out / "scenarios.parquet")
    assert sc.engine_hash.nunique() == 1


class _Full:
    """A writer that runs out of disk space at its n-th call (as ENOSPC from the OS)."""

    def __init__(self, real, n):
        self.real, self.n, self.calls = real, n, 0

    def __call__(self, df, path, *a, **kw):
        self.calls += 1
        if self.calls >= self.n:
            # what a full disk leaves: a temporary file cut short
            Path(path).with_name(f".{Path(path).name}.tmp-{os.getpid()}").write_bytes(b"PAR1")
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return self.real(df, path, *a, **kw)


def test_a_full_disk_is_one_line_and_a_resume_after_freeing_space_loses_nothing(whole, tmp_path, capsys,
                                                                                  monkeypatch):
    f, ref = whole
    from enginesim.sim import results
    sims = []
    real_sim = __import__("enginesim.sim", fromlist=["simulate"]).simulate
    monkeypatch.setattr("enginesim.sim.simulate", lambda *a, **k: sims.append(1) or real_sim(*a, **k))
    full = _Full(results.write_parquet, 5)
    monkeypatch.setattr(results, "write_parquet", full)
    monkeypatch.setattr(runner, "write_parquet", full)
    out = tmp_path / "r"
    code = cli.main(["run", str(f), "--out", str(out), "--batch", "1", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "no space left on the device" in err[0] and "MB free" in err[0] and "--resume" in err[0], err[0]
    assert len(sims) == 1, "the failed batch was simulated again"
    monkeypatch.undo()                                       # space freed
    assert run_campaign(f, out, batch=1, resume=True).code == 0
    assert_same_results(out, ref)
    left = [p for p in out.rglob(".*") if p.name != ".enginesim.lock"]
    assert left == [], left


def test_a_vacuous_night_is_red_and_a_replay_may_skip(whole, tmp_path, capsys):
    f = write(tmp_path, extra='\n[[requirement]]\nname = "after_overspeed"\nkind = "always"\nsignal = "speed_rpm"\n'
                              'max = 200.0\nafter = "event:overspeed"\n')
    assert cli.main(["run", str(f), "--out", str(tmp_path / "r"), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "requirement after_overspeed: every verdict skipped, it checked nothing: the night is not green" in out
    m = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert m["vacuous"] == ["after_overspeed"] and m["exit_code"] == 1
    assert cli.main(["run", str(f), "--out", str(tmp_path / "o"), "--quiet", "--only", "a"]) == 0
    assert "(a shard or an --only replay: not a failure)" in capsys.readouterr().out


def test_an_empty_shard_is_a_valid_empty_directory_that_merge_accepts(whole, tmp_path, capsys):
    f, ref = whole
    for k in (1, 2, 3):
        assert cli.main(["run", str(f), "--out", str(tmp_path / f"s{k}"), "--shard", f"{k}/3", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "no scenario in this selection" in out
    empty = tmp_path / "s3"
    assert pd.read_parquet(empty / "scenarios.parquet").empty and list(
        pd.read_parquet(empty / "scenarios.parquet").columns)[:2] == ["scenario", "duration_s"]
    assert json.loads((empty / "manifest.json").read_text())["scenarios"] == 0
    merged = merge(tmp_path / "m", [tmp_path / f"s{k}" for k in (1, 2, 3)])
    assert merged.code == 0 and len(merged.scenarios) == 2
    t = results_tables(tmp_path / "m")
    r = results_tables(ref)
    pd.testing.assert_frame_equal(t["timeseries"], r["timeseries"])


def test_a_relative_out_reaches_the_dask_workers_and_a_lost_batch_is_run_again(whole, tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    f, ref = whole
    monkeypatch.chdir(tmp_path)
    real = runner._run_batch
    lost = {}

    def dies(campaign, out, key, group, *a, **kw):
        if group[0].scenario.name == "b" and not lost:
            lost["key"] = key
            raise distributed.KilledWorker("task", types.SimpleNamespace(address="tcp://lost"), 0)
        return real(campaign, out, key, group, *a, **kw)

    monkeypatch.setattr(runner, "_run_batch", dies)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
                                  silence_logs=40) as cl, distributed.Client(cl) as client:
        outcome = run_campaign(f, "rel_out", batch=1, client=client)
        assert outcome.code == 3 and (tmp_path / "rel_out" / "manifest.json").is_file()
        sc = outcome.scenarios.set_index("scenario")
        assert sc.loc["b", "status"] == "error" and sc.loc["a", "status"] == "ok"
        again = run_campaign(f, "rel_out", batch=1, client=client, resume=True)
    assert again.code == 0
    assert_same_results(tmp_path / "rel_out", ref)


def test_workers_that_cannot_see_the_results_directory_are_one_line(tmp_path):
    class Blind:
        def run(self, fn, *args):
            return {"tcp://w1": fn(*args), "tcp://w2": False}
    f = write(tmp_path)
    with pytest.raises(RunError, match="1 of 2 workers cannot write"):
        run_campaign(f, tmp_path / "r", client=Blind())
    assert not (tmp_path / "r").exists()


def test_the_revolution_speed_counts_revolutions_so_a_missing_row_cannot_halve_it():
    import numpy as np

    from enginesim.testbench.requirements import revolution_speed
    t = np.array([1.0, 1.6, 2.2, 3.4, 4.0])        # a row (2.8 s) missing
    np.testing.assert_allclose(revolution_speed(t, [5, 6, 7, 9, 10]), [100.0, 100.0, 100.0, 100.0, 100.0])
    np.testing.assert_allclose(revolution_speed(t)[3], 50.0)          # what counting rows gave


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 KiB tmpfs (root and a kernel that allows it; otherwise the patched writer above
    stands in), grown to 64 MiB by `grow()`: room for the estimate of the run's results,
    not for its files."""
    import subprocess
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root): the patched writer covers a full disk")
    grow = lambda: subprocess.run(["mount", "-o", "remount,size=64m", str(d)], check=True)
    yield d, grow
    subprocess.run(["umount", str(d)], capture_output=True)


def test_a_real_full_disk_is_one_line_and_resumes_bit_for_bit(whole, tiny_disk, capsys):
    f, ref = whole
    disk, grow = tiny_disk
    out = disk / "r"
    code = cli.main(["run", str(f), "--out", str(out), "--batch", "1", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no space left on the device" in err[0], err
    grow()
    assert run_campaign(f, out, batch=1, resume=True).code == 0
    assert_same_results(out, ref)
    assert [p for p in out.rglob(".*")] == []
