"""Plant throughput without the ECS: compile time and scenario-steps/s of the compiled
chunk for the full plant (fuel systems, feedback, sensors) under the fixed-fuel loop
(`plant.FixedFuel`), at several batch sizes, one JSON line each.

    python benchmarks/plant_step.py [--engine x62df] [--batches 1 16 256] [--seconds 10]
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import time

import jax
import jax.numpy as jnp

import enginesim as es
from enginesim import plant


def measure(spec, batch, seconds, dt_s, dtype):
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    scen = plant.scenario_params(spec, dt_s=dt_s, dtype=dtype)
    state = plant.init_state(params, speed_rpm=spec.engine.rated_speed_rpm)
    inputs = plant.nominal_inputs(spec, dtype=dtype)
    ctrl = plant.fixed_fuel(spec, spec.rated_fuel_kg_per_cycle, dtype=dtype)
    every = 10
    n_rec = int(round(seconds / dt_s)) // every
    if batch > 1:
        scen, state, inputs, ctrl = (plant.stack([x] * batch) for x in (scen, state, inputs, ctrl))
        fn = plant.run_chunk_batch
    else:
        fn = plant.run_chunk
    args = (params, scen, state, inputs, ctrl)
    kw = dict(n_records=n_rec, every=every, control=plant.fixed_fuel_control)
    t0 = time.perf_counter()
    compiled = fn.lower(*args, **kw).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # warm-up, finished before timing
    t0 = time.perf_counter()
    out = compiled(*args)
    jax.block_until_ready(out)
    run_s = time.perf_counter() - t0
    steps = n_rec * every
    return dict(engine=spec.name, batch=batch, dt_s=dt_s, dtype=str(jnp.dtype(dtype)), steps=steps,
                devices=1, device_kind=jax.devices()[0].device_kind, compile_s=round(compile_s, 3),
                run_s=round(run_s, 3), scenario_steps_per_s=round(steps * batch / run_s),
                realtime_factor=round(steps * dt_s * batch / run_s, 1),
                us_per_step=round(run_s / steps * 1e6, 2),
                peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
                machine=platform.machine(), jax=jax.__version__)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", default="x62df")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--dt-ms", type=float, default=1.0)
    ap.add_argument("--dtype", default="float32")
    a = ap.parse_args()
    spec = es.load_engine(a.engine)
    for b in a.batches:
        print(json.dumps(measure(spec, b, a.seconds, a.dt_ms / 1e3, a.dtype)), flush=True)


if __name__ == "__main__":
    main()
