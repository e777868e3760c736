"""Throughput of `es.simulate` with the full plant and the reference ECS, in the style of
the brax / MJX speed tests: one JSON line per configuration.

    python benchmarks/throughput.py [--quick] [--out FILE] [--seconds S]
        [--engine x62df x92] [--batch 1 16 256 1024] [--mode fused host] [--devices one all]
        [--dtype float32 float64] [--batch-kind warm mixed]
        (each narrows the grid; --quick: x62df, batch 256, float32, both batch kinds)

Per configuration: engine, batch, batch kind, dt, mode (fused/host), devices (count and
kind), dtype, steps, compile seconds (first call minus a repeat call of the same shape),
run seconds (the better of two repeat calls),
scenario-steps/s, aggregate real-time factor (simulated s x scenarios / wall s), the steady
scenario-steps/s of a long run (a call with twice the horizon, minus the first) and the
fixed cost of a call that leaves (batch packing, transfers, tables), us per
step, peak RSS, XLA's flop count per scenario-step (compiled cost analysis of the batched
plant step plus the controller's share per step) and the achieved GFLOP/s beside a
roofline probe (a large fused elementwise kernel on the same devices) measured in the
same run. Both batch kinds are warm engines under governor control on the propeller curve
at 0.8 x rated speed, one seed each: "warm" all alike (started at that speed, crank 0),
"mixed" started at speeds evenly spread over 60-89 rpm and crank angles evenly spread
over 0-360 deg (the governor takes each to the setpoint).
Then, per engine, batch, dtype and batch kind measured both ways, one summary line: host
mode's share of fused mode's scenario-steps/s and all devices' speedup over one (fused),
and on the mixed line its share of the warm batch's (fused, most devices), from this run.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

import enginesim as es
from enginesim import plant
from enginesim.execution import Layout, batch_gate, lastwise
from enginesim.execution.devices import batch_sharding, configure_cpu_devices, pick_devices, shard
from enginesim.execution.gate import axis_of
from enginesim.ecs import ReferenceECS
from enginesim.sim.records import controller_inputs

# a script, so its process is the package's: 64-bit mode for the float64 runs' arrays made
# outside the package's calls, one CPU device per core before anything starts JAX
jax.config.update("jax_enable_x64", True)
configure_cpu_devices()

FULL = dict(engine=("x62df", "x92"), batch=(1, 16, 256, 1024), mode=("fused", "host"), devices=("one", "all"),
            dtype=("float32", "float64"), batch_kind=("warm", "mixed"))
QUICK = dict(engine=("x62df",), batch=(256,), mode=("fused", "host"), devices=("one", "all"),
             dtype=("float32",), batch_kind=("warm", "mixed"))


def scenarios(spec, batch, seconds, kind="warm"):
    """kind "warm": all at the setpoint, crank 0; "mixed": speeds 60-89 rpm, cranks 0-360 deg."""
    rpm = 0.8 * spec.engine.rated_speed_rpm
    mixed = kind == "mixed"
    speeds = np.linspace(60.0, 89.0, batch) if mixed else np.full(batch, rpm)
    cranks = np.linspace(0.0, 360.0, batch, endpoint=False) if mixed else np.zeros(batch)
    return [es.Scenario(name=f"s{i}", duration_s=seconds, seed=i,
                        initial=es.Initial(speed_rpm=float(speeds[i]), crank_deg=float(cranks[i])),
                        commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)]) for i in range(batch)]


def flops_per_step(spec, batch, dtype, ecs_period_s, kind):
    """XLA's flop count of one batched plant step as the fused chunk runs it (batch-last,
    `execution.lastwise`, with the batch's gate), plus the controller's per period / steps
    per period, per scenario (from the compiled cost analysis)."""
    params = plant.make_params(spec, dtype=dtype)
    n = max(batch, 2)
    b = es.make_batch(spec, params, scenarios(spec, n, 1.0, kind))
    inputs = plant.stack([plant.nominal_inputs(spec, dtype=dtype)] * n)
    gate = batch_gate("scenarios")
    held = Layout.of(b.state, first=("fb_ring",))
    lays = (Layout.of(b.scen, first=("table.rows",)), held, Layout.of(inputs))
    step_l = lastwise(lambda sc, s, i: plant.step(params, sc, s, i, gate), lays, held, n, axis_of(gate))
    # the held leaves in, the held leaves out: the chunk's loop carries them so
    step_b = jax.jit(step_l)
    args = [lay.held(x) for lay, x in zip(lays, (b.scen, b.state, inputs))]
    cost = lambda c: (c.cost_analysis()[0] if isinstance(c.cost_analysis(), list) else c.cost_analysis())["flops"]
    plant_f = cost(step_b.lower(*args).compile())
    ecs = ReferenceECS(spec, params, ecs_period_s)
    table = {"t_s": b.commands.t_s, **b.commands.values, "soi_offsets_deg": b.commands.soi_offsets_deg,
             "bus_loss": b.bus_loss}
    table = jax.tree.map(lambda a: jnp.asarray(a, params.dt_s.dtype), table)
    x = jax.vmap(lambda s, sc, tb: controller_inputs(params, sc, tb, s, 0.0))(b.state, b.scen, table)
    ctrl = ecs.init(spec, max(batch, 2))
    ecs_f = cost(jax.jit(lambda c, xx: ecs.step(c, xx, 0.0)).lower(ctrl, x).compile())
    n_ecs = round(ecs_period_s / float(params.dt_s))
    return (plant_f + ecs_f / n_ecs) / max(batch, 2)


def roofline_gflops(devices, dtype, n=1 << 24, depth=32):
    """A large elementwise kernel (depth fused multiply-adds per element) over the devices."""
    x = shard(np.linspace(0.0, 1.0, n, dtype=dtype).reshape(len(devices), -1), batch_sharding(devices))

    @jax.jit
    def probe(v):
        for _ in range(depth):
            v = v * 0.999 + 0.001
        return v
    jax.block_until_ready(probe(x))
    t = time.perf_counter()
    for _ in range(5):
        x = probe(x)
    jax.block_until_ready(x)
    return 2.0 * depth * n * 5 / (time.perf_counter() - t) / 1e9


def measure(engine, batch, mode, devices, dtype, kind, seconds, dt_s, ecs_period_s, roof):
    spec = es.load_engine(engine)
    devs = pick_devices(None if devices == "all" else 1)
    sc = scenarios(spec, batch, seconds, kind)
    kw = dict(dt_s=dt_s, ecs_period_s=ecs_period_s, mode=mode, devices=len(devs), dtype=dtype,
              chunk_s=seconds / 2, record_hz=10.0)
    t = time.perf_counter()
    es.simulate(spec, sc, **kw)
    first = time.perf_counter() - t
    # the better of two calls: on this shared machine one call in a few runs slow by
    # half a second, which made the steady rate below (a difference of calls) meaningless
    run_s = math.inf
    for _ in range(2):
        t = time.perf_counter()
        res = es.simulate(spec, sc, **kw)
        run_s = min(run_s, time.perf_counter() - t)
    steps = round(seconds / dt_s)
    # twice the horizon through the same compiled chunk: the extra time is the steady rate,
    # without the call's fixed cost (batch packing, transfers, tables)
    t = time.perf_counter()
    es.simulate(spec, scenarios(spec, batch, 2 * seconds, kind), **kw)
    marginal = steps * batch / max(time.perf_counter() - t - run_s, 1e-9)
    flops = flops_per_step(spec, batch, dtype, ecs_period_s, kind)
    sps = steps * batch / run_s
    failed = int((res.scenarios().status == "failed").sum())
    return dict(engine=engine, batch=batch, batch_kind=kind, dt_s=dt_s, mode=mode, devices=len(devs),
                device_kind=devs[0].device_kind, dtype=dtype, steps=steps,
                compile_s=round(max(first - run_s, 0.0), 2), run_s=round(run_s, 3),
                scenario_steps_per_s=round(sps), realtime_factor=round(sps * dt_s, 1),
                steady_steps_per_s=round(marginal), fixed_s=round(max(run_s - steps * batch / marginal, 0.0), 3),
                us_per_step=round(run_s / steps * 1e6, 1),
                peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
                flops_per_scenario_step=round(flops), gflops=round(flops * sps / 1e9, 2),
                roofline_gflops=round(roof, 1), failed=failed, machine=platform.machine(), jax=jax.__version__)


def summaries(rows):
    """Per (engine, batch, dtype, batch kind): host mode's share of fused mode on the most
    devices measured, fused mode's speedup from one device to that many, and for the mixed
    batch its share of the warm batch's fused scenario-steps/s on that many devices."""
    groups = {}
    for r in rows:
        key = (r["engine"], r["batch"], r["dtype"], r["batch_kind"])
        groups.setdefault(key, {})[r["mode"], r["devices"]] = r["scenario_steps_per_s"]
    out = []
    for (engine, batch, dtype, kind), g in groups.items():
        many = max(n for _, n in g)
        line = {}
        if ("fused", many) in g and ("host", many) in g:
            line["host_share_of_fused"] = round(g["host", many] / g["fused", many], 3)
        if many > 1 and ("fused", many) in g and ("fused", 1) in g:
            line["fused_speedup_all_over_one_device"] = round(g["fused", many] / g["fused", 1], 2)
        warm = groups.get((engine, batch, dtype, "warm"), {})
        if kind == "mixed" and ("fused", many) in g and ("fused", many) in warm:
            line["mixed_share_of_warm_fused"] = round(g["fused", many] / warm["fused", many], 3)
        if line:
            out.append(dict(summary=True, engine=engine, batch=batch, dtype=dtype, batch_kind=kind, devices=many,
                            **line))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="x62df, batch 256, float32 only (both batch kinds)")
    for key, values in FULL.items():
        ap.add_argument(f"--{key.replace('_', '-')}", nargs="+", type=int if key == "batch" else str, default=None,
                        choices=values if key == "batch_kind" else None,
                        help=f"default: {' '.join(map(str, values))}")
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds (default 4, quick 2)")
    ap.add_argument("--out", help="also write the lines to this JSON file (a list)")
    a = ap.parse_args()
    grid = dict(QUICK if a.quick else FULL)
    grid.update({k: tuple(getattr(a, k)) for k in FULL if getattr(a, k) is not None})
    seconds = a.seconds or (2.0 if a.quick else 4.0)
    lines, roofs = [], {}
    for engine, batch, mode, devices, dtype, kind in itertools.product(*grid.values()):
        key = (devices, dtype)
        if key not in roofs:
            roofs[key] = roofline_gflops(pick_devices(None if devices == "all" else 1), dtype)
        row = measure(engine, batch, mode, devices, dtype, kind, seconds, 1e-3, 0.01, roofs[key])
        print(json.dumps(row), flush=True)
        lines.append(row)
    for line in summaries(lines):
        print(json.dumps(line), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(lines, f, indent=1)


if __name__ == "__main__":
    main()
