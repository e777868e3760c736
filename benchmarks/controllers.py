"""Host-mode throughput of three kinds of ECS under test, side by side in one process: the
reference ECS (pure JAX, one jitted call per ECS period), the example NumPy ECS
(`examples/simple_ecs`, a Python entry) and the C FMU of the tests (`tests/fmu`, built
here with the system C compiler; FMI 2.0, one instance per scenario in a child process).

    python benchmarks/controllers.py [--batch 256] [--seconds 2] [--rounds 5] [--engine x62df]

Warm engines at 80 % of rated speed under governor control, dt 1 ms, ECS period 10 ms,
records at 10 Hz. After one call each (compilation, the FMU's process), the controllers
are called in turn, round after round; one JSON line per controller: the median
scenario-steps/s over the rounds, its min and max, and the median share of the reference
ECS's rate in the same round."""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import enginesim as es
from enginesim.ecs.controllers import ControllerSpec, build

ROOT = Path(__file__).parents[1]


def controllers(spec, tmp):
    sys.path.insert(0, str(ROOT / "tests" / "fmu"))
    import build as fmu_build
    fmu = fmu_build.build(tmp, spec, version=2, name="bench_ecs")
    kw = dict(dt_s=1e-3, ecs_period_s=0.01, dtype="float32")
    return {"reference": build(ControllerSpec(entry="enginesim.ecs.reference:reference_ecs"), spec, **kw),
            "simple_ecs (NumPy entry)": build(ControllerSpec(entry="simple_ecs:make",
                                                             base=str(ROOT / "examples" / "simple_ecs")), spec, **kw),
            "C FMU (FMI 2.0)": build(ControllerSpec(fmu=str(fmu)), spec, **kw)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", default="x62df")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    spec = es.load_engine(a.engine)
    rpm = 0.8 * spec.engine.rated_speed_rpm
    scs = [es.Scenario(name=f"s{i}", duration_s=a.seconds, initial=es.Initial(speed_rpm=rpm), seed=i,
                       commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)]) for i in range(a.batch)]
    steps = round(a.seconds / 1e-3) * a.batch
    with tempfile.TemporaryDirectory() as tmp:
        ctrls = controllers(spec, tmp)
        run = lambda c: es.simulate(spec, scs, controller=c, mode="host", dt_s=1e-3, ecs_period_s=0.01,
                                    record_hz=10.0, chunk_s=a.seconds / 2)
        first = {}
        for name, c in ctrls.items():
            t = time.perf_counter()
            res = run(c)
            first[name] = time.perf_counter() - t
            assert set(res.scenarios().status) == {"ok"}, name
        rates = {name: [] for name in ctrls}
        for _ in range(a.rounds):
            for name, c in ctrls.items():
                t = time.perf_counter()
                run(c)
                rates[name].append(steps / (time.perf_counter() - t))
    ref = rates["reference"]
    for name, r in rates.items():
        print(json.dumps({"controller": name, "engine": a.engine, "batch": a.batch, "mode": "host",
                          "ecs_period_s": 0.01, "scenario_steps_per_s": round(statistics.median(r)),
                          "min": round(min(r)), "max": round(max(r)), "first_call_s": round(first[name], 2),
                          "share_of_reference": round(statistics.median(x / y for x, y in zip(r, ref)), 3)}),
              flush=True)


if __name__ == "__main__":
    main()
