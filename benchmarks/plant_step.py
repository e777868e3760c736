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
from enginesim.execution.devices import configure_cpu_devices
from enginesim.sim.demo import fixed_fuel_program

# a script, so its process is the package's: 64-bit mode for the float64 runs' arrays made
# outside the package's calls, one CPU device per core before anything starts JAX
jax.config.update("jax_enable_x64", True)
configure_cpu_devices()


def measure(spec, batch, seconds, dt_s, dtype):
    run = fixed_fuel_program(spec, seconds=seconds, dt_s=dt_s, batch=batch, dtype=dtype)
    compile_s = run.compile_s
    jax.block_until_ready(run.compiled(*run.args))  # warm-up, finished before timing
    t0 = time.perf_counter()
    jax.block_until_ready(run.compiled(*run.args))
    run_s = time.perf_counter() - t0
    steps = run.steps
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
