"""Throughput of two checkouts of enginesim against each other: alternating subprocess runs
of the same public-API measure (`es.simulate` only, so it runs on any commit), as the
issues' cost targets ask ("the median ratio over alternating subprocess runs of both
commits").

    python benchmarks/against.py CHECKOUT_A CHECKOUT_B [--rounds 4] [--calls 4]
        [--devices 2] [--kinds warm mixed] [--interleave PAIRS]

A and B are directories holding an `enginesim` package (e.g. `git worktree add` of each
commit); each run imports the package from its directory (PYTHONPATH) with this
interpreter. Per run and batch kind (x62df, batch 256, fused, float32, 2 s, records at
10 Hz, chunks of 1 s; "warm": every scenario at 0.8 x rated speed, crank 0; "mixed":
speeds 60-89 rpm, cranks 0-360 deg, seeds all different, as `throughput.py`'s): the best
of `calls` calls after the first, as k scenario-steps/s from the wall clock and from the
process's CPU time. Prints one line per round (A / B per kind) and the medians of the
per-round ratios A / B.

`--interleave PAIRS`: one long-lived subprocess per checkout instead (each compiles, one
after the other, then waits), and the calls alternated between them, A B then B A, PAIRS
times per batch kind: each pair's two calls are seconds apart, so the machine's slow spells
(minutes long on these shared machines, a third of the rate) fall on both. Prints each
pair's ratio A / B and the medians, from the wall clock and the CPU time.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time


def calls_of(devices: int, kinds: list[str]) -> dict:
    """{kind: a function that runs one call of that batch kind}, each called once (compiled)."""
    import numpy as np
    import enginesim as es
    spec = es.load_engine("x62df")
    batch, seconds = 256, 2.0
    rpm = 0.8 * spec.engine.rated_speed_rpm
    kw = dict(dt_s=1e-3, ecs_period_s=0.01, mode="fused", devices=devices, dtype="float32", chunk_s=seconds / 2,
              record_hz=10.0)
    calls = {}
    for kind in kinds:
        mixed = kind == "mixed"
        speeds = np.linspace(60.0, 89.0, batch) if mixed else np.full(batch, rpm)
        cranks = np.linspace(0.0, 360.0, batch, endpoint=False) if mixed else np.zeros(batch)
        sc = [es.Scenario(name=f"s{i}", duration_s=seconds, seed=i,
                          initial=es.Initial(speed_rpm=float(speeds[i]), crank_deg=float(cranks[i])),
                          commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)]) for i in range(batch)]
        calls[kind] = lambda sc=sc: es.simulate(spec, sc, **kw)
        calls[kind]()
    return calls


STEPS = 2.0 / 1e-3 * 256     # scenario-steps of one call


def measure(calls: int, devices: int, kinds: list[str]) -> dict:
    """The measure itself, in the process that imports the checkout's enginesim."""
    import enginesim as es
    out = {"package": os.path.dirname(es.__file__)}
    for kind, run in calls_of(devices, kinds).items():
        wall, cpu = [], []
        for _ in range(calls):
            c, t = time.process_time(), time.perf_counter()
            run()
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        out[kind] = round(STEPS / min(wall) / 1e3, 1)
        out[kind + "_cpu"] = round(STEPS / min(cpu) / 1e3, 1)
    return out


def serve(devices: int, kinds: list[str]):
    """The child of `--interleave`: compiles each kind, prints "ready", then runs one call
    of the kind named on each line of stdin and prints its wall and CPU seconds."""
    calls = calls_of(devices, kinds)
    print("ready", flush=True)
    for line in sys.stdin:
        c, t = time.process_time(), time.perf_counter()
        calls[line.strip()]()
        print(json.dumps({"wall": time.perf_counter() - t, "cpu": time.process_time() - c}), flush=True)


def interleave(a) -> None:
    """`--interleave`: the two checkouts' servers, calls alternated (see the module's docstring)."""
    procs = []
    for checkout in (a.a, a.b):
        env = dict(os.environ, PYTHONPATH=os.path.abspath(checkout))
        p = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--serve", str(a.devices), *a.kinds], env=env,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                             cwd=os.path.dirname(os.path.abspath(checkout)))
        if p.stdout.readline().strip() != "ready":
            _fail(f"{checkout}: the run failed (its stderr is above)")
        procs.append(p)

    def call(p, kind):
        p.stdin.write(kind + "\n")
        p.stdin.flush()
        line = p.stdout.readline()
        if not line:
            _fail("a run failed (its stderr is above)")
        return json.loads(line)

    ratios = {k + s: [] for k in a.kinds for s in ("", "_cpu")}
    for i in range(a.interleave):
        for kind in a.kinds:
            order = procs if i % 2 == 0 else procs[::-1]
            got = {id(p): call(p, kind) for p in order}
            ta, tb = got[id(procs[0])], got[id(procs[1])]
            ratios[kind].append(tb["wall"] / ta["wall"])
            ratios[kind + "_cpu"].append(tb["cpu"] / ta["cpu"])
            print(f"pair {i + 1} {kind}: A {ta['wall']:.3f} s, B {tb['wall']:.3f} s "
                  f"({ratios[kind][-1]:.3f}; CPU {ratios[kind + '_cpu'][-1]:.3f})", flush=True)
    for p in procs:
        p.stdin.close()
        p.wait()
    print(json.dumps({"median_" + k: round(statistics.median(v), 3) for k, v in ratios.items()}))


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
    if sys.argv[1:2] == ["--serve"]:
        serve(int(sys.argv[2]), sys.argv[3:])
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--calls", type=int, default=4)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--kinds", nargs="+", choices=("warm", "mixed"), default=["warm", "mixed"])
    ap.add_argument("--interleave", type=int, metavar="PAIRS", help="alternate calls of two long-lived runs")
    a = ap.parse_args()
    for d in (a.a, a.b):
        if not os.path.isdir(os.path.join(d, "enginesim")):
            _fail(f"{d}: no enginesim package in this directory")
    if a.interleave is not None:
        if a.interleave < 1:
            _fail(f"--interleave: expected a positive number of pairs, got {a.interleave}")
        interleave(a)
        return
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
