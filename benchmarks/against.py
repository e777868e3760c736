"""Throughput of two checkouts of enginesim against each other: alternating subprocess runs
of the same public-API measure (`es.simulate` only, so it runs on any commit), as the
issues' cost targets ask ("the median ratio over alternating subprocess runs of both
commits").

    python benchmarks/against.py CHECKOUT_A CHECKOUT_B [--rounds 4] [--calls 4]
        [--devices 2] [--kinds warm mixed]

A and B are directories holding an `enginesim` package (e.g. `git worktree add` of each
commit); each run imports the package from its directory (PYTHONPATH) with this
interpreter. Per run and batch kind (x62df, batch 256, fused, float32, 2 s, records at
10 Hz, chunks of 1 s; "warm": every scenario at 0.8 x rated speed, crank 0; "mixed":
speeds 60-89 rpm, cranks 0-360 deg, seeds all different, as `throughput.py`'s): the best
of `calls` calls after the first, as k scenario-steps/s from the wall clock and from the
process's CPU time. Prints one line per round (A / B per kind) and the medians of the
per-round ratios A / B.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time


def measure(calls: int, devices: int, kinds: list[str]) -> dict:
    """The measure itself, in the process that imports the checkout's enginesim."""
    import numpy as np
    import enginesim as es
    spec = es.load_engine("x62df")
    batch, seconds, dt = 256, 2.0, 1e-3
    rpm = 0.8 * spec.engine.rated_speed_rpm
    kw = dict(dt_s=dt, ecs_period_s=0.01, mode="fused", devices=devices, dtype="float32", chunk_s=seconds / 2,
              record_hz=10.0)
    out = {"package": os.path.dirname(es.__file__)}
    for kind in kinds:
        mixed = kind == "mixed"
        speeds = np.linspace(60.0, 89.0, batch) if mixed else np.full(batch, rpm)
        cranks = np.linspace(0.0, 360.0, batch, endpoint=False) if mixed else np.zeros(batch)
        sc = [es.Scenario(name=f"s{i}", duration_s=seconds, seed=i,
                          initial=es.Initial(speed_rpm=float(speeds[i]), crank_deg=float(cranks[i])),
                          commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)]) for i in range(batch)]
        es.simulate(spec, sc, **kw)
        wall, cpu = [], []
        for _ in range(calls):
            c, t = time.process_time(), time.perf_counter()
            es.simulate(spec, sc, **kw)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        steps = seconds / dt * batch
        out[kind] = round(steps / min(wall) / 1e3, 1)
        out[kind + "_cpu"] = round(steps / min(cpu) / 1e3, 1)
    return out


def _fail(msg: str):
    print(f"against.py: {msg}", file=sys.stderr)
    sys.exit(2)


def run(checkout: str, a) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(checkout))
    args = [sys.executable, os.path.abspath(__file__), "--child", str(a.calls), str(a.devices), *a.kinds]
    done = subprocess.run(args, env=env, capture_output=True, text=True, cwd=os.path.dirname(os.path.abspath(checkout)))
    if done.returncode:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        _fail(f"{checkout}: the run failed: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    if sys.argv[1:2] == ["--child"]:
        calls, devices, *kinds = sys.argv[2:]
        print(json.dumps(measure(int(calls), int(devices), kinds)))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--calls", type=int, default=4)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--kinds", nargs="+", choices=("warm", "mixed"), default=["warm", "mixed"])
    a = ap.parse_args()
    for d in (a.a, a.b):
        if not os.path.isdir(os.path.join(d, "enginesim")):
            _fail(f"{d}: no enginesim package in this directory")
    keys = [k + s for k in a.kinds for s in ("", "_cpu")]
    ratios = {k: [] for k in keys}
    for i in range(a.rounds):
        ra, rb = run(a.a, a), run(a.b, a)
        for k in keys:
            ratios[k].append(ra[k] / rb[k])
        print(f"round {i + 1}: " + "  ".join(f"{k} {ra[k]}/{rb[k]} ({ra[k] / rb[k]:.3f})" for k in keys), flush=True)
    print(json.dumps({"median_" + k: round(statistics.median(v), 3) for k, v in ratios.items()}))


if __name__ == "__main__":
    main()
