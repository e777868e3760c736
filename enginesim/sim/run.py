"""`es.simulate`: scenarios against a controller, in fused mode (the controller traced into
the plant scan) or host mode (a compiled ECS period of plant steps, then `controller.step`
in Python on NumPy arrays). Chunks of records in a Python loop, so memory and compile time
do not grow with the horizon; the scenario axis sharded over the devices.

Per ECS period: the plant runs the held commands for `ecs_period_s / dt_s` steps; a
scenario that goes numerically wrong is frozen there and marked failed; the sensors and the
remote-control commands that arrived go to `controller.step`, whose commands the plant holds
for the next period. Records are taken every `1 / record_hz` (a whole number of periods):
the plant signals at that instant, the commands just issued and the controller's status.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .. import plant
from ..catalog import load_engine
from .commands import CommandFrame
from ..execution import pad_rows, return_free_memory
from ..ecs import ReferenceECS
from ..ecs.protocol import check_protocol
from ..limits import max_revolutions
from ..plant.health import diagnose
from .records import resolved_frame
from .results import Failure, RecordSink, Results, code_legend
from .scenario import BatchShape, make_batch
from ..spec import EngineSpec
from ..jaxmode import entry
from .period import N_CYC, Health, Rows, window_starts
from .plan import Execution, Recording, RunPlan, Timing, check, options, plan
from .calls import close, command_reason
from .cycles import CycleCollector
from .fused import fused_loop
from .host import host_loop


@entry
def simulate(engine, scenarios, *, controller=None, timing: Timing | None = None, recording: Recording | None = None,
             execution: Execution | None = None, **keywords) -> Results:
    """Run scenarios against a controller (default: the reference ECS).

    The options come in three groups: `timing` (`es.Timing`: dt_s, ecs_period_s,
    record_hz), `recording` (`es.Recording`: windows, out, out_part, progress) and
    `execution` (`es.Execution`: mode, devices, dtype, chunk_s, max_batch, shape,
    tile_rows); each field can also be given as a keyword of its own
    (`simulate(engine, scenarios, dt_s=1e-3, mode="host")`). Their docstrings say what each
    does. `Results.write(out)` adds the other tables and the manifest to a streamed run."""
    timing, recording, execution = options(timing, recording, execution, keywords)
    spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
    checked = check(timing, execution)
    params = plant.make_params(spec, dt_s=timing.dt_s, dtype=execution.dtype)
    batch = make_batch(spec, params, scenarios, shape=execution.shape)
    shape = BatchShape(rows=(execution.shape or BatchShape()).rows, fault_slots=batch.scen.faults.kind.shape[1],
                       command_rows=batch.commands.t_s.shape[1], fault_windows=batch.scen.table.n_windows,
                       bus_windows=batch.bus_loss.shape[1])
    run = plan(spec, batch, timing, recording, execution, shape, checked)
    controller = controller or _reference_ecs(spec, timing.dt_s, execution.dtype, timing.ecs_period_s)
    check_protocol(controller)
    sink = RecordSink(batch.names, batch.duration_s, getattr(controller, "alarm_names", ()),
                      getattr(controller, "mode_names", {}), out=recording.out, part=recording.out_part,
                      legend=code_legend(controller))
    cycles, failures, crank = [], {}, []
    bar = _progress(recording.progress, run.n_total * -(-len(batch.names) // run.max_batch))
    t_start = time.perf_counter()
    for k, first in enumerate(range(0, len(batch.names), run.max_batch)):
        group = batch if run.max_batch >= len(batch.names) else make_batch(
            spec, params, batch.scenarios[first:first + run.max_batch], shape=shape)
        c, f, w = _run_group(run, spec, params, group, controller, sink, first,
                             lambda n, k=k: bar(k * run.n_total + n))
        cycles += c
        failures.update(f)
        crank.append(w)
    wall_s = time.perf_counter() - t_start
    crank = [(w, np.concatenate([g[i] for g in crank])) for i, w in enumerate(run.windows)]
    return Results(spec, batch, sink, dt_s=timing.dt_s, failures=failures, windows=crank, cycles=cycles,
                   alarm_names=tuple(getattr(controller, "alarm_names", ())),
                   mode_names=dict(getattr(controller, "mode_names", {})),
                   run={"mode": run.mode, "ecs_period_s": timing.ecs_period_s, "record_hz": timing.record_hz,
                        "dtype": str(params.dt_s.dtype), "devices": len(run.devs),
                        "device_kind": run.devs[0].device_kind, "wall_s": wall_s,
                        "controller": type(controller).__name__, "max_batch": run.max_batch,
                        "tile_rows": run.tile or run.rows // len(run.devs)})


@functools.lru_cache(maxsize=8)
def _reference_ecs(spec: EngineSpec, dt_s: float, dtype, period_s: float) -> ReferenceECS:
    """The default controller, one per engine, step, dtype and ECS period (`make_params`
    gives the same params for them): building it was 8 ms of a warm call's set-up."""
    return ReferenceECS(spec, plant.make_params(spec, dt_s=dt_s, dtype=dtype), period_s)


def _run_group(run: RunPlan, spec, params, batch, controller, sink, offset, bar):
    """One (sub-)batch on run.rows rows; its records go to the sink at `offset`.
    Returns its cycle rows, failures and crank-window buffers."""
    n_real, b = len(batch.names), run.rows
    fdt = params.dt_s.dtype
    table = batch.command_table(fdt)
    pad = b - n_real
    scen, state0, table = pad_rows((batch.scen, batch.state, table), pad)
    load = pad_rows(np.asarray(batch.load_scale), pad)
    win_start = window_starts(run.windows, batch.names + ("",) * pad, b, run.dt_s)
    template = plant.nominal_inputs(spec, fcv_pct=0.0, dtype=run.dtype)
    template_b = plant.stack([template] * b)
    inputs = dataclasses.replace(template_b, load_scale=np.asarray(load))
    one_state = jax.tree.map(lambda x: x[0], batch.state)
    width = lambda sig: sum(int(np.prod(np.shape(resolved_frame(params, one_state)[k]))) for k in sig)
    bufs = tuple(np.full((b, n, width(sig)), np.nan, fdt) for n, sig in zip(run.layout.steps, run.layout.signals))
    hl = Health(failed=np.zeros((b,), bool), fail_step=np.zeros((b,), np.int32), fail_cmd=inputs,
                cmd_bad=np.zeros((b,), np.int32))
    # cycles a chunk can complete, with margin
    n_slots = int(math.ceil(max_revolutions(run.n_chunk * run.rec_dt, spec.engine.rated_speed_rpm))) + 4
    cyc = np.full((b, n_slots, spec.n_cyl, N_CYC), np.nan, fdt)
    cycles = CycleCollector(n_real, spec.n_cyl, n_slots, np.asarray(batch.state.cycle.cycles), dtype=fdt)

    plant_carry = (state0, hl, bufs, cyc)
    ctrl = controller.init(spec, b)
    rows = Rows(scen, table, template_b, load, win_start)

    def take(first, rec):
        """Records first .. first + T of the chunk, (T, B, ...) -> (B, T, ...) real scenarios."""
        n = min(next(iter(rec.values())).shape[0], run.n_total - first)
        sink.add((np.arange(first, first + n) + 1) * run.rec_dt,
                 {k: np.swapaxes(v[:n], 0, 1)[:n_real] for k, v in rec.items()}, offset)
        return_free_memory()

    run_mode = fused_loop if run.mode == "fused" else host_loop
    plant_carry, ctrl, errors = run_mode(run, params, controller, ctrl, rows, plant_carry, cycles, take, bar)
    state, hl, bufs, _ = plant_carry
    close(controller, ctrl)
    reason = partial(command_reason, CommandFrame.of(template_b).column_names(), errors)
    failures = _failures(params, batch, state, hl, n_real, run.n_ecs, reason)
    return cycles.rows(), failures, [np.asarray(buf)[:n_real] for buf in bufs]


def _failures(params, batch, state, hl, n_real, n_ecs, reason) -> dict:
    """name -> Failure for the scenarios that were stopped: those the controller stopped
    (an error, `reason(code, row)`), the others with the replayed step and stage."""
    failed = np.asarray(hl.failed)[:n_real]
    bad = np.asarray(hl.cmd_bad)[:n_real]
    out = {}
    dt = float(params.dt_s)
    for i in np.flatnonzero(failed & (bad != 0)):
        out[batch.names[i]] = Failure(t_s=int(np.asarray(hl.fail_step)[i]) * dt, stage="controller",
                                      detail=reason(int(bad[i]), int(i)), status="error")
    for i in np.flatnonzero(failed & (bad == 0)):
        one = lambda tree: jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[i]), tree)
        step, stage, detail = diagnose(params, one(batch.scen), one(state), one(hl.fail_cmd), n_ecs)
        fail_step = step if step is not None else int(np.asarray(hl.fail_step)[i]) + n_ecs
        out[batch.names[i]] = Failure(t_s=fail_step * float(params.dt_s), stage=stage, detail=detail)
    return out



def _progress(progress, total):
    """progress: True (a bar over the records, reading "compiling" until the first chunk is
    in), a callable given the fraction done, or None."""
    if progress is True:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, unit="rec", leave=False, postfix="compiling")

        def update(n, _last=[0]):
            if bar.postfix:
                bar.set_postfix_str("", refresh=False)
            bar.update(n - _last[0])
            _last[0] = n
            if n >= total:
                bar.close()
        return update
    if callable(progress):
        return lambda n: progress(n / total)
    return lambda n: None
