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
import math
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .. import plant
from ..catalog import load_engine
from ..commands import CommandFrame
from ..execution import fitting_batch, pad_rows, pick_devices, placement, replicated, return_free_memory, shard, tiling
from ..ecs import ReferenceECS
from ..ecs.protocol import check_protocol
from ..limits import max_revolutions, timing
from ..plant.health import diagnose
from ..records import Window, resolved_frame
from ..results import Failure, RecordSink, Results
from ..scenario import BatchShape, ScenarioError, make_batch
from ..spec import EngineSpec
from ..jaxmode import entry
from .period import N_CYC, Health, WindowLayout, window_starts
from .calls import TRACER_ERRORS, close, command_reason, not_pure
from .cycles import CycleCollector
from .fused import fused_chunk
from .host import host_loop


MODES = ("fused", "host")
DTYPES = ("float32", "float64")


@entry
def simulate(engine, scenarios, *, controller=None, dt_s: float = 1e-3, ecs_period_s: float = 0.01,
             record_hz: float = 100.0, mode: str = "fused", devices=None, progress=None,
             dtype="float32", chunk_s: float = 10.0, windows=(), out=None,
             max_batch: int | None = None, shape: BatchShape | None = None, out_part: str = "part",
             tile_rows: int | None = None) -> Results:
    """Run scenarios against a controller (default: the reference ECS).

    mode "fused" traces `controller.step` into the plant scan (pure JAX); "host" calls it
    in Python once per ECS period with NumPy arrays. `devices`: None for all local
    devices, an int for the first n. `windows`: `es.Window`s of crank-angle resolved
    records (every plant step). `progress`: a callable taking the fraction done, or True
    for a progress bar on stderr. `out`: a results directory the timeseries is streamed to
    chunk by chunk (memory then stays flat with the horizon); `Results.write(out)` adds the
    other tables and the manifest. `max_batch`: the most scenarios run at once (default:
    what fits in a quarter of the memory, the machine's and an accelerator's own); larger
    batches run as equal sub-batches through one compiled program, with the same results.
    `shape`: an `es.BatchShape` to pad to (rows per sub-batch, fault slots, ...), so that
    batches of different sizes share one compiled program. `out_part`: the name prefix of the streamed timeseries parts.
    `tile_rows`: the most rows a device steps at once (its rows then run tile after tile;
    default 128 on CPU, where larger tiles outgrow the cache, all rows on other devices);
    results do not depend on it."""
    spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
    if mode not in MODES:
        raise ScenarioError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if _dtype_name(dtype) not in DTYPES:
        raise ScenarioError(f"dtype: expected one of {', '.join(DTYPES)}, got {dtype!r}")
    try:
        n_ecs, per_record = timing(dt_s, ecs_period_s, record_hz)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    try:
        devs = pick_devices(devices)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    batch = make_batch(spec, params, scenarios, shape=shape)
    shape = BatchShape(rows=(shape or BatchShape()).rows, fault_slots=batch.scen.faults.kind.shape[1],
                       command_rows=batch.commands.t_s.shape[1], fault_windows=batch.scen.table.n_windows,
                       bus_windows=batch.bus_loss.shape[1])
    windows = tuple(windows)
    for w in windows:
        if not isinstance(w, Window):
            raise ScenarioError(f"windows: expected es.Window, got {type(w).__name__}")
        w.check(batch.names, float(batch.duration_s.max()))
    controller = controller or ReferenceECS(spec, params, ecs_period_s)
    check_protocol(controller)
    rec_dt = per_record * n_ecs * dt_s
    n_total = int(math.ceil(float(batch.duration_s.max()) / rec_dt - 1e-9))
    n_chunk = max(1, min(n_total, int(round(chunk_s / rec_dt))))
    if max_batch is None:
        max_batch = fitting_batch(spec, batch, n_chunk, devs)
    if isinstance(max_batch, bool) or not isinstance(max_batch, int) or max_batch < 1:
        raise ScenarioError(f"max_batch: expected a positive integer, got {max_batch!r}")
    sink = RecordSink(batch.names, batch.duration_s, getattr(controller, "alarm_names", ()),
                      getattr(controller, "mode_names", {}), out=out, part=out_part)
    cycles, failures, crank = [], {}, []
    bar = _progress(progress, n_total * -(-len(batch.names) // max_batch))
    t_start = time.perf_counter()
    # batches larger than memory run as equal sub-batches through one compiled program, each
    # with at least two rows per device: XLA compiles a batch of one to scalar code that
    # rounds differently from the vector code of larger batches; from two up a scenario's
    # results do not depend on its batch, bit for bit, so a replay alone reproduces it
    per_dev = max(-(-min(len(batch.names), max_batch) // len(devs)), 2)
    if shape.rows is not None:
        if shape.rows < min(len(batch.names), max_batch):
            raise ScenarioError(f"shape.rows: {shape.rows} rows hold fewer than the "
                                f"{min(len(batch.names), max_batch)} scenarios of a batch")
        per_dev = max(per_dev, -(-shape.rows // len(devs)))
    try:
        per_dev, tile = tiling(per_dev, devs, tile_rows)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    rows = per_dev * len(devs)
    for k, first in enumerate(range(0, len(batch.names), max_batch)):
        group = batch if max_batch >= len(batch.names) else make_batch(
            spec, params, batch.scenarios[first:first + max_batch], shape=shape)
        c, f, w = _run_group(spec, params, group, controller, devs, rows, tile, windows, sink, first, mode, dtype,
                             dt_s, n_ecs, per_record, n_total, n_chunk, lambda n, k=k: bar(k * n_total + n))
        cycles += c
        failures.update(f)
        crank.append(w)
    wall_s = time.perf_counter() - t_start
    crank = [(w, np.concatenate([g[i] for g in crank])) for i, w in enumerate(windows)]
    return Results(spec, batch, sink, dt_s=dt_s, failures=failures, windows=crank, cycles=cycles,
                   alarm_names=tuple(getattr(controller, "alarm_names", ())),
                   mode_names=dict(getattr(controller, "mode_names", {})),
                   run={"mode": mode, "ecs_period_s": ecs_period_s, "record_hz": record_hz,
                        "dtype": str(params.dt_s.dtype), "devices": len(devs), "device_kind": devs[0].device_kind,
                        "wall_s": wall_s, "controller": type(controller).__name__, "max_batch": max_batch,
                        "tile_rows": tile or per_dev})



def _dtype_name(dtype) -> str | None:
    try:
        return np.dtype(dtype).name
    except TypeError:
        return None



def _run_group(spec, params, batch, controller, devs, b, tile, windows, sink, offset, mode, dtype, dt_s, n_ecs,
               per_record, n_total, n_chunk, bar):
    """One (sub-)batch of n_real scenarios on b rows; its records go to the sink at `offset`.
    Returns its cycle rows, failures and crank-window buffers."""
    n_real = len(batch.names)
    rec_dt = per_record * n_ecs * dt_s

    fdt = params.dt_s.dtype
    table = {"t_s": batch.commands.t_s, **batch.commands.values,
             "soi_offsets_deg": batch.commands.soi_offsets_deg, "bus_loss": batch.bus_loss}
    table = jax.tree.map(lambda a: np.asarray(a, fdt), table)
    layout = WindowLayout(steps=tuple(int(round((w.t_off_s - w.t_on_s) / dt_s)) for w in windows),
                          signals=tuple(tuple(w.signals) for w in windows))
    pad = b - n_real
    scen, state0, table = pad_rows((batch.scen, batch.state, table), pad)
    load = pad_rows(np.asarray(batch.load_scale), pad)
    win_start = window_starts(windows, batch.names + ("",) * pad, b, dt_s)
    template = plant.nominal_inputs(spec, fcv_pct=0.0, dtype=dtype)
    template_b = plant.stack([template] * b)
    inputs = dataclasses.replace(template_b, load_scale=np.asarray(load))
    one_state = jax.tree.map(lambda x: x[0], batch.state)
    width = lambda sig: sum(int(np.prod(np.shape(resolved_frame(params, one_state)[k]))) for k in sig)
    bufs = tuple(np.full((b, n, width(sig)), np.nan, fdt) for n, sig in zip(layout.steps, layout.signals))
    hl = Health(failed=np.zeros((b,), bool), fail_step=np.zeros((b,), np.int32), fail_cmd=inputs,
                cmd_bad=np.zeros((b,), np.int32))
    # cycles a chunk can complete, with margin
    n_slots = int(math.ceil(max_revolutions(n_chunk * rec_dt, spec.engine.rated_speed_rpm))) + 4
    cyc = np.full((b, n_slots, spec.n_cyl, N_CYC), np.nan, fdt)
    cycles = CycleCollector(n_real, spec.n_cyl, n_slots, np.asarray(batch.state.cycle.cycles), dtype=fdt)

    plant_carry = (state0, hl, bufs, cyc)
    ctrl = controller.init(spec, b)

    def take(first, rec):
        """Records first .. first + T of the chunk, (T, B, ...) -> (B, T, ...) real scenarios."""
        n = min(next(iter(rec.values())).shape[0], n_total - first)
        sink.add((np.arange(first, first + n) + 1) * rec_dt,
                 {k: np.swapaxes(v[:n], 0, 1)[:n_real] for k, v in rec.items()}, offset)
        return_free_memory()

    done = 0
    if mode == "fused":
        sharding, mesh = placement(devs)
        scen, table, template_b, load, win_start, plant_carry, ctrl, inputs = shard(
            (scen, table, template_b, load, win_start, plant_carry, ctrl, inputs), sharding)
        # the engine's parameters committed to every device once, not copied there per call
        params = shard(params, replicated(devs))
        carry, pending, errors = (plant_carry, ctrl, inputs), None, {}

        def collect(first, rec, ring, counts):
            take(first, jax.tree.map(np.asarray, rec))
            cycles.take(ring, counts)
            bar(min(first + n_chunk, n_total))

        # the next chunk is dispatched before this one's records are read, so the host
        # copies and tables them while the devices run (dispatch is asynchronous)
        while done < n_total:
            try:
                carry, rec = fused_chunk(params, scen, table, template_b, load, win_start, carry,
                                         controller=controller, n_records=n_chunk, per_record=per_record,
                                         n_ecs=n_ecs, layout=layout, tile=tile, mesh=mesh)
            except TRACER_ERRORS as e:        # traced at the first call: the controller is not JAX
                raise not_pure(controller, e) from None
            if pending:
                collect(*pending)
            pending = (done, rec, carry[0][3], carry[0][0].cycle.cycles)
            done += n_chunk
        collect(*pending)
        plant_carry, ctrl = carry[0], carry[1]
    else:
        plant_carry, adapter = host_loop(params, controller, ctrl, scen, table, template_b, load, win_start,
                                         plant_carry, n_total, per_record, n_ecs, layout, bar, n_chunk, cycles,
                                         take, tile, devs)
        errors = adapter.errors
    state, hl, bufs, _ = plant_carry
    close(controller, ctrl)
    reason = partial(command_reason, CommandFrame.of(template_b).column_names(), errors)
    failures = _failures(params, batch, state, hl, n_real, n_ecs, reason)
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
    if progress is True:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, unit="rec", leave=False)

        def update(n, _last=[0]):
            bar.update(n - _last[0])
            _last[0] = n
            if n >= total:
                bar.close()
        return update
    if callable(progress):
        return lambda n: progress(n / total)
    return lambda n: None
