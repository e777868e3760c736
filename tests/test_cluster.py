"""A campaign on a Dask distributed LocalCluster: the same results, scenario for scenario,
as one machine; a worker killed mid-shard loses and duplicates nothing; a shard that fails
is reported as errors for its scenarios only; a resumed run skips finished shards."""
import os
import signal
import threading
import time

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from enginesim.campaign import parse_campaign
from enginesim import runner
from enginesim.runner import run_campaign
from helpers import assert_same_results  # noqa: E402

CAMPAIGN = parse_campaign("""
[campaign]
name = "cluster"
engine = "x62df"
record_hz = 20

[[sweep]]
name = "warm_{initial.speed_rpm:.0f}"
duration_s = 4.0
commands = [{ t_s = 0.0, speed_setpoint_rpm = 60.0 }]
over = { "initial.speed_rpm" = [50.0, 55.0, 60.0, 65.0, 70.0] }

[[scenario]]
name = "ccm3"
duration_s = 4.0
initial = { speed_rpm = 60.0 }
commands = [{ t_s = 0.0, speed_setpoint_rpm = 60.0 }]
faults = [{ kind = "CCMDropout", ccm = 3, t_on_s = 1.0 }]

[[requirement]]
name = "speed_band"
kind = "always"
signal = "speed_cycle_rpm"
min = 45.0
max = 75.0
""", source="cluster.toml")
BATCH = 1     # six shards


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("one_machine") / "r"
    run_campaign(CAMPAIGN, out, batch=BATCH)
    return out


@pytest.fixture(scope="session")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=40) as cl, distributed.Client(cl) as client:
        yield cl, client




def test_cluster_run_equals_one_machine(cluster, reference, tmp_path):
    _, client = cluster
    outcome = run_campaign(CAMPAIGN, tmp_path / "c", batch=BATCH, client=client)
    assert outcome.code == 0
    assert_same_results(tmp_path / "c", reference)


def test_a_worker_killed_mid_shard_loses_and_duplicates_nothing(cluster, reference, tmp_path):
    cl, client = cluster
    killed = {}

    def kill_one():
        # once a shard runs on a worker, kill that worker's process (its nanny restarts it),
        # if that shard is still running a moment later: a warm worker runs one of these
        # shards in well under a second, so a fixed wait into the shard could land after it
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            busy = {w: set(ks) for w, ks in client.processing().items() if ks}
            if busy:
                worker, keys = next(iter(busy.items()))
                pid = client.run(os.getpid, workers=[worker])[worker]
                time.sleep(0.1)    # into the shard
                still = keys & set(client.processing().get(worker, ()))
                if still:
                    os.kill(pid, signal.SIGKILL)          # as the OOM killer would
                    killed["keys"], killed["worker"] = still, worker
            time.sleep(0.02)

    t = threading.Thread(target=kill_one)
    t.start()
    outcome = run_campaign(CAMPAIGN, tmp_path / "k", batch=BATCH, client=client)
    t.join()
    assert killed.get("keys"), "no worker was killed mid-shard"
    assert outcome.code == 0
    assert_same_results(tmp_path / "k", reference)     # every scenario there, once, with the same results
    parts = sorted(p.name for p in (tmp_path / "k" / "timeseries").glob("*.parquet"))
    assert len(parts) == len(set(parts)) and len(parts) == len(list((reference / "timeseries").glob("*.parquet")))


def test_a_failing_shard_is_reported_as_errors_and_spoils_nothing(tmp_path, reference, monkeypatch):
    # a thread-based cluster shares this process, so the task can be broken for one shard
    bad = "ccm3"
    real = runner._run_batch

    def broken(campaign, out, key, group, *a, **kw):
        if any(e.scenario.name == bad for e in group):
            raise RuntimeError("planted shard failure")
        return real(campaign, out, key, group, *a, **kw)

    monkeypatch.setattr(runner, "_run_batch", broken)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
                                  silence_logs=40) as cl, distributed.Client(cl) as client:
        outcome = run_campaign(CAMPAIGN, tmp_path / "f", batch=BATCH, client=client)
    assert outcome.code == 3
    sc = pd.read_parquet(tmp_path / "f" / "scenarios.parquet").set_index("scenario")
    assert sc.loc[bad, "status"] == "error" and "planted shard failure" in sc.loc[bad, "failed_detail"]
    assert (sc.drop(index=bad).status == "ok").all()
    v = pd.read_parquet(tmp_path / "f" / "verdicts.parquet")
    assert v[v.scenario == bad].verdict.tolist() == ["error"]
    ref = pd.read_parquet(reference / "verdicts.parquet")
    pd.testing.assert_frame_equal(v[v.scenario != bad].reset_index(drop=True),
                                  ref[ref.scenario != bad].reset_index(drop=True))


def test_resume_after_a_client_crash_skips_finished_shards(cluster, reference, tmp_path):
    _, client = cluster
    seen = []

    def crash(key):
        seen.append(key)
        if len(seen) == 2:
            raise KeyboardInterrupt("client killed")

    with pytest.raises(KeyboardInterrupt):
        run_campaign(CAMPAIGN, tmp_path / "r", batch=BATCH, client=client, on_batch=crash)
    while any(client.processing().values()):   # the cluster finishes what it had started
        time.sleep(0.2)
    done_before = {p.parent.name for p in (tmp_path / "r" / "batches").glob("*/done.json")}
    assert len(done_before) >= 2
    again = []
    outcome = run_campaign(CAMPAIGN, tmp_path / "r", batch=BATCH, client=client, resume=True, on_batch=again.append)
    assert outcome.code == 0
    assert not set(again) & done_before and len(again) == 6 - len(done_before)
    assert_same_results(tmp_path / "r", reference)


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "run", "campaigns/smoke.toml", "--out",
                        str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:9"], capture_output=True, text=True,
                       cwd=__import__("pathlib").Path(__file__).parent.parent)
    assert r.returncode == 2 and "--scheduler" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x").exists()


ENTRY_MODULE = '''
"""A controller factory beside the campaign file, which each worker imports itself."""
import os

from enginesim.ecs.reference import reference_ecs


def make(engine, *, dt_s, ecs_period_s, dtype, detect_s=0.5):
    ecs = reference_ecs(engine, dt_s=dt_s, ecs_period_s=ecs_period_s, dtype=dtype, detect_s=detect_s)
    ecs.built_in = os.getpid()
    return ecs
'''


def test_workers_build_a_controller_from_an_entry_beside_the_campaign_file(cluster, tmp_path):
    """Each worker imports the module from the campaign file's directory (on the shared
    file system) and builds the controller itself: the results equal one machine's."""
    _, client = cluster
    d = tmp_path / "campaign"
    d.mkdir()
    (d / "cluster_ecs.py").write_text(ENTRY_MODULE)
    text = CAMPAIGN.text.replace('record_hz = 20\n', 'record_hz = 20\n\n[controller]\nentry = "cluster_ecs:make"\n'
                                 'settings = { detect_s = 0.3 }\n', 1)
    f = d / "cluster.toml"
    f.write_text(text)
    local = run_campaign(f, tmp_path / "local", batch=BATCH)
    on_cluster = run_campaign(f, tmp_path / "cluster", batch=BATCH, client=client)
    assert local.code == on_cluster.code == 0
    assert_same_results(tmp_path / "cluster", tmp_path / "local")
    pids = set(client.run(os.getpid).values())
    imported = client.run(lambda: __import__("sys").modules.get("cluster_ecs") is not None)
    assert any(imported.values()) and os.getpid() not in pids
    m = __import__("json").loads((tmp_path / "cluster" / "manifest.json").read_text())
    assert m["controller"]["entry"] == "cluster_ecs:make" and m["controller"]["settings"] == {"detect_s": 0.3}
