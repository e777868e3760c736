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
import os
import time
import warnings
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import PartitionSpec

from . import plant
from .catalog import load_engine
from .commands import CommandFrame, first_bad
from .execution import (BatchGate, Bundle, Layout, Packer, batch_gate, by_tiles, fitting_batch, lastwise,
                        opaque_scan, pad_rows, pick_devices, placement, replicated, return_free_memory, shard,
                        tiling)
from .execution.gate import axis_of
from .ecs import ReferenceECS
from .ecs.protocol import ControllerError, check_protocol, is_fusable
from .host_adapter import HostAdapter
from .limits import MAX_SPEED_FACTOR, max_revolutions, timing
from .plant.health import diagnose, healthy
from .plant.inputs import PlantInputs
from .records import CYCLE_VALUES, Window, command_frame, controller_inputs, cycle_values, plant_frame, resolved_frame
from .results import RAILS, Failure, RecordSink, Results, column_names, timeseries_columns
from .scenario import BatchShape, Scenario, ScenarioError, make_batch
from .spec import EngineSpec
from .jaxmode import entry

N_CYC = len(CYCLE_VALUES) + 1     # the cycle ring's values and the completion time

MODES = ("fused", "host")
DTYPES = ("float32", "float64")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Health:
    """(B,) failed flags, the step at the start of the failing period, and the commands
    held in it (for the replay that names the stage). cmd_bad: 0, or why the controller
    stopped the scenario: 1 + the column (`CommandFrame.column_names`) of its first
    non-finite command, or -1 where the controller reported the scenario failed
    (`errors(state)`, host mode)."""
    failed: jnp.ndarray
    fail_step: jnp.ndarray
    fail_cmd: PlantInputs
    cmd_bad: jnp.ndarray


def flag_commands(hl: Health, bad, step, xp=jnp) -> Health:
    """Scenarios whose controller's commands were bad (`commands.first_bad`, or -1) stop
    there, as a failure of the controller's, not the plant's."""
    newly = (bad != 0) & ~hl.failed
    return dataclasses.replace(hl, failed=hl.failed | newly, fail_step=xp.where(newly, step, hl.fail_step),
                               cmd_bad=xp.where(newly, bad, hl.cmd_bad).astype(np.int32))


@dataclasses.dataclass(frozen=True)
class WindowLayout:
    """Static layout of the crank-angle windows: per window its length in steps and its
    signals (with their widths); per-scenario start steps are data."""
    steps: tuple[int, ...]
    signals: tuple[tuple[str, ...], ...]


def _resolved_vector(params, s, signals):
    f = resolved_frame(params, s)
    return jnp.concatenate([jnp.reshape(f[k], (-1,)) for k in signals])


def _where_b(mask, a, b):
    """Per scenario: a where mask (B,) else b, for every leaf."""
    return jax.tree.map(lambda x, y: jnp.where(jnp.reshape(mask, (-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


def _ring_slots(state, n_ecs):
    """(B, n_ecs) the feedback ring's slots that the next n_ecs steps write."""
    return lax.rem(state.step[:, None] + jnp.arange(n_ecs, dtype=state.step.dtype)[None, :],
                   jnp.asarray(state.fb_ring.shape[1], state.step.dtype))        # steps count from 0


def _ring_saved(state, n_ecs):
    """What the feedback ring holds (B, n_ecs, N) in the slots the next n_ecs steps write."""
    return jnp.take_along_axis(state.fb_ring, _ring_slots(state, n_ecs)[:, :, None], axis=1,
                               mode="promise_in_bounds")


def _period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start, saved=None):
    """One ECS period of plant steps with held commands, for the batch. Returns the new
    plant carry (state, health, window buffers), the controller inputs at its end and the
    per-scenario relief-valve flags (B, 2) of the period. saved: `_ring_saved` of the
    period's start state, taken by the caller at the end of the period before (None: taken
    here). Taken here, in a loop over periods, its read of the ring at the start made XLA
    copy the whole ring (B, D, N) twice a period, for the steps to update it in place:
    8 % of a fused run (x62df batch 256)."""
    state0, hl, bufs, cyc = plant_carry
    # the vmap axis is named apart from the devices' mesh axis ("batch"), so the step's
    # batch-wide predicates reduce over this device's rows, never across devices
    gate = batch_gate("scenarios")
    # the steps run on the batch held batch-last (`execution.lastwise`), the feedback ring
    # and the fault tables batch-first where they lie (a batch-last copy of the tables, made
    # once a chunk, was slower); the period's ends see batch-first trees
    held = Layout.of(state0, first=("fb_ring",))
    args = (Layout.of(scen, first=("table.rows",)), held, Layout.of(cmd))
    step_l = lastwise(lambda sc, s, i: plant.step(params, sc, s, i, gate), args, held, state0.step.shape[0],
                      axis_of(gate))
    scen_l, cmd_l = args[0].held(scen), args[2].held(cmd)

    def one(c, _):
        c = step_l(scen_l, c, cmd_l)
        s = held.tree(c)            # only what the records read is transposed (XLA drops the rest)
        ys = tuple(jax.vmap(lambda x: _resolved_vector(params, x, sig))(s) for sig in layout.signals)
        return c, (ys, s.relief > 0.0)

    # a failed scenario goes back to its state at the period's start; of the feedback ring
    # (most of the state) only the slots the period writes are kept for that (a period
    # longer than the ring writes a slot twice: both saved values are the start's), so the
    # ring is updated in place, not copied and selected whole every period (reading the
    # slots in the loop, before each step writes them, made XLA copy the ring every step)
    d = state0.fb_ring.shape[1]
    slots = _ring_slots(state0, n_ecs)
    saved = _ring_saved(state0, n_ecs) if saved is None else saved
    state, (ys, relief) = lax.scan(one, held.held(state0), None, length=n_ecs)
    state = held.tree(state)
    ok = jax.vmap(healthy)(state) & ~hl.failed
    newly = ~ok & ~hl.failed
    rows = jnp.broadcast_to(jnp.arange(slots.shape[0])[:, None], slots.shape)
    ring = state.fb_ring.at[rows, jnp.where(ok[:, None], d, slots)].set(saved, mode="drop")
    no_ring = lambda s: dataclasses.replace(s, fb_ring=None)
    state = dataclasses.replace(_where_b(ok, no_ring(state), no_ring(state0)), fb_ring=ring)
    hl = Health(failed=~ok, fail_step=jnp.where(newly, state0.step, hl.fail_step),
                fail_cmd=_where_b(newly, cmd, hl.fail_cmd), cmd_bad=hl.cmd_bad)
    new_bufs = []
    for buf, y, start in zip(bufs, ys, win_start):
        # step number of each sample minus the window's first step; outside: dropped
        idx = state0.step[:, None] + 1 + jnp.arange(n_ecs)[None, :] - start[:, None]
        idx = jnp.where((idx >= 0) & (idx < buf.shape[1]) & ok[:, None], idx, buf.shape[1])
        rows = jnp.broadcast_to(jnp.arange(buf.shape[0])[:, None], idx.shape)
        new_bufs.append(buf.at[rows, idx].set(jnp.swapaxes(y, 0, 1), mode="drop"))
    t = state.step[0].astype(params.dt_s.dtype) * params.dt_s
    cyc = _record_cycles(params, cyc, state0.cycle, state.cycle, ok, t)
    x = jax.vmap(lambda s, sc, tb: controller_inputs(params, sc, tb, s, t))(state, scen, table)
    # relief flags per step (n_ecs, B, 2) -> (B, 2)
    return (state, hl, tuple(new_bufs), cyc), x, jnp.any(relief, axis=0), t


def _record_cycles(params, cyc, before, after, ok, t):
    """Per-cylinder cycle results into a ring (B, K, C, N_CYC) at slot (cycle number mod
    K): `records.cycle_values` (the completion time last). A cylinder completes at
    most one cycle per ECS period, so checking once a period catches every cycle,
    whatever the record rate."""
    done = (after.cycles > before.cycles) & (after.cycles >= 1) & ok[:, None]
    k = cyc.shape[1]
    slot = jnp.where(done, jnp.mod(after.cycles, k), k)
    vals = cycle_values(params, after, t)
    rows = jnp.broadcast_to(jnp.arange(cyc.shape[0])[:, None], slot.shape)
    cols = jnp.broadcast_to(jnp.arange(cyc.shape[2])[None, :], slot.shape)
    return cyc.at[rows, slot, cols].set(vals, mode="drop")


def _stepped(controller, ctrl, x, t):
    """controller.step, held to its (state, commands) contract."""
    out = controller.step(ctrl, x, t)
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ControllerError(f"controller: step must return (state, commands), got {type(out).__name__}")
    return out


def command_reason(columns, errors, code: int, row: int) -> str:
    """The failure detail of a scenario its controller stopped (`Health.cmd_bad` code):
    a command column that was not finite, or the controller's own message (-1)."""
    if code < 0:
        return f"the controller reported: {errors.get(row, 'an error')}"
    return f"command {columns[code - 1]} is not finite"


def _status(controller, ctrl) -> dict:
    """The controller's status for the records (mode, alarms, fuel command, ...); a
    controller without `status` records none."""
    return dict(controller.status(ctrl)) if hasattr(controller, "status") else {}


def _sample(frame, cmd, status, relief, failed):
    """One record of the batch (JAX or NumPy arrays): the plant frame, the commands just
    issued, the controller's status (its mode as `ecs_mode`), relief and failure flags."""
    return {**frame, **command_frame(cmd), **{f"ecs_{k}" if k == "mode" else k: v for k, v in status.items()},
            "relief_open": relief, "failed": failed}


@partial(jax.jit, static_argnames=("controller", "n_records", "per_record", "n_ecs", "layout", "tile", "mesh"))
def _fused_chunk(params, scen, table, template, load_scale, win_start, carry, controller, n_records,
                 per_record, n_ecs, layout, tile=None, mesh=None):
    """n_records records of per_record ECS periods. On several devices (`mesh`) each runs
    its own rows as an independent program (shard_map): the batch-wide program GSPMD made
    of it exchanged data between the devices every ECS period (the batch's time from row 0,
    the cycle ring's scatter), so each device waited for the other. Each device runs its
    rows `tile` at a time (`execution.by_tiles`)."""
    run = by_tiles(partial(_fused_rows, controller=controller, n_records=n_records, per_record=per_record,
                            n_ecs=n_ecs, layout=layout), tile, out_axes=(0, 1), carried=(0, 5))
    if mesh is None:
        return run(params, scen, table, template, load_scale, win_start, carry)
    rows = PartitionSpec("batch")
    return jax.shard_map(run, mesh=mesh, in_specs=(PartitionSpec(),) + (rows,) * 6,
                         out_specs=(rows, PartitionSpec(None, "batch")), check_vma=False)(
        params, scen, table, template, load_scale, win_start, carry)


def _primed(params, scen, plant_carry):
    """The plant carry with the states' look-ups set for their step (`plant.prime`)."""
    state, *rest = plant_carry
    return (jax.vmap(lambda sc, s: plant.prime(params, sc, s))(scen, state), *rest)


def _fused_rows(params, scen, table, template, load_scale, win_start, carry, controller, n_records,
                per_record, n_ecs, layout):
    plant_carry = _primed(params, scen, carry[0])
    carry = (plant_carry, _ring_saved(plant_carry[0], n_ecs)) + tuple(carry[1:])

    frame = CommandFrame.of(template)
    nominal = frame.merge(template, template, load_scale)

    def ecs_period(carry, _):
        plant_carry, saved, ctrl, cmd = carry
        plant_carry, x, relief, t = _period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start,
                                            saved)
        ctrl, new = _stepped(controller, ctrl, x, t)
        cmd = frame.merge(template, new, load_scale)
        # a scenario whose commands are not finite stops there (an error of the controller's);
        # the plant holds the nominal frame for it, so nothing non-finite enters the step
        bad = first_bad(cmd)
        state, hl, bufs, cyc = plant_carry
        plant_carry = (state, flag_commands(hl, bad, state.step), bufs, cyc)
        cmd = _where_b(bad != 0, nominal, cmd)
        return (plant_carry, _ring_saved(plant_carry[0], n_ecs), ctrl, cmd), relief

    def record(carry, _):
        carry, relief = opaque_scan(ecs_period, carry, per_record)
        (state, hl, _, _), _, ctrl, cmd = carry
        frame = jax.vmap(lambda s: plant_frame(params, s))(state)
        return carry, _sample(frame, cmd, _status(controller, ctrl), jnp.any(relief, axis=0), hl.failed)

    carry, records = opaque_scan(record, carry, n_records)
    return (carry[0],) + carry[2:], records


class HostPacking(NamedTuple):
    """Host mode's layouts (static): the commands in and the outputs out (`Packer`), and the
    engine's parameters, the scenarios' constants and the plant's carry as they stay on the
    devices between dispatches (`Bundle`)."""
    cmd: Packer
    out: Packer
    params: Bundle
    rows: Bundle
    carry: Bundle


@partial(jax.jit, static_argnames=("n_ecs", "layout", "packers", "tile", "mesh"), donate_argnames=("carry",))
def _host_period(params, rows, carry, cmd_in, n_ecs, layout, packers, tile=None, mesh=None):
    """Host mode: one dispatch per ECS period, one array in (the packed commands) and one
    out (the packed controller inputs, plant record, relief and failure flags). What stays
    on the devices between dispatches stays packed too (`Bundle`): the engine's parameters,
    the scenarios' constants (scen, table, window starts) and the plant's carry. On
    several devices each runs its own rows, `tile` at a time (as `_fused_chunk`)."""
    tiles = by_tiles(partial(_host_rows, n_ecs=n_ecs, layout=layout, packers=packers), tile, out_axes=(0, 0),
                      carried=(0, 1))

    def run(params, rows, carry, cmd_in):
        # the ring's slots the period writes, read before the tiles' loop (read in it, XLA
        # copied the whole ring twice, as in a fused chunk's loop over periods: `_period`)
        saved = _ring_saved(packers.carry.unpack(carry, jnp)[0], n_ecs)
        return tiles(packers.params.unpack(params, jnp), rows, carry, cmd_in, saved)
    if mesh is None:
        return run(params, rows, carry, cmd_in)
    r = PartitionSpec("batch")
    return jax.shard_map(run, mesh=mesh, in_specs=(PartitionSpec(), r, r, r), out_specs=r,
                         check_vma=False)(params, rows, carry, cmd_in)


def _host_rows(params, rows, carry, cmd_in, saved, n_ecs, layout, packers):
    scen, table, win_start = packers.rows.unpack(rows, jnp)
    # the full frame, merged by the host adapter, and its column of scenarios it stopped
    cmd, bad = packers.cmd.unpack(cmd_in[:, :-1], jnp), cmd_in[:, -1].astype(jnp.int32)
    state, hl, bufs, cyc = _primed(params, scen, packers.carry.unpack(carry, jnp))
    plant_carry = (state, flag_commands(hl, bad, state.step), bufs, cyc)
    plant_carry, x, relief, _ = _period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start, saved)
    state, hl, _, _ = plant_carry
    out = {"x": x, "frame": jax.vmap(lambda s: plant_frame(params, s))(state), "relief_open": relief,
           "failed": hl.failed}
    return packers.carry.pack(plant_carry, jnp), packers.out.pack(out, jnp, dtype=params.dt_s.dtype)


@partial(jax.jit, static_argnames=("n_ecs", "layout"))
def _period_outputs(params, scen, table, plant_carry, cmd, win_start, n_ecs, layout):
    """The controller inputs and the plant record after a period: host mode packs them, and
    takes their shapes from this function's `eval_shape`, whose trace jit keeps (tracing the
    period anew took 0.3 s of every host-mode call)."""
    pc, x, _, _ = _period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start)
    return x, jax.vmap(lambda s: plant_frame(params, s))(pc[0])


def _window_starts(windows, names, b, dt_s):
    starts = []
    for w in windows:
        s = np.full((b,), -(2 ** 30), np.int32)       # never: all samples dropped
        for i, name in enumerate(names):
            if w.scenarios is None or name in w.scenarios:
                s[i] = round(w.t_on_s / dt_s)
        starts.append(s)
    return tuple(starts)


def signal_names(engine, *, dt_s: float = 1e-3, ecs_period_s: float = 0.01, controller=None,
                 status: dict | None = None) -> list[str]:
    """The columns a run of `engine` records: timeseries signals (as `Results.timeseries`)
    then the per-cycle ones (`Results.cycles`); found from shapes, nothing is run.
    `status`: {name: shape without the batch axis} of the controller's status (`Probe`);
    None: traced from `controller` (a fusable one; default the reference ECS)."""
    spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
    params = plant.make_params(spec, dt_s=dt_s)
    if status is None:
        controller = controller or ReferenceECS(spec, params, ecs_period_s)
        status = {k: v.shape[1:] for k, v in
                  jax.eval_shape(lambda: _status(controller, controller.init(spec, 1))).items()}
    state = jax.eval_shape(lambda: plant.init_state(params))
    frame = jax.eval_shape(lambda s: plant_frame(params, s), state)
    cmd = command_frame(plant.nominal_inputs(spec))
    shapes = {k: v.shape for k, v in frame.items()} | {k: np.shape(v) for k, v in cmd.items()}
    shapes |= {(f"ecs_{k}" if k == "mode" else k): tuple(v) for k, v in status.items()}
    cycles = [c for k in CYCLE_VALUES for c in column_names(k, spec.n_cyl)]
    return timeseries_columns(shapes) + cycles


def event_codes(engine, *, dt_s: float = 1e-3, ecs_period_s: float = 0.01, controller=None,
                alarm_names=None) -> list[str]:
    """The event codes a run can have: fault kinds (source scenario), `command` (rcs), the
    controller's alarms (`alarm_names`, default the controller's, the reference ECS's
    without one) and `mode` (ecs), relief valves (plant), `scenario_failed` (driver)."""
    from .faults import FAULT_TYPES
    if alarm_names is None:
        spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
        if controller is None:
            controller = ReferenceECS(spec, plant.make_params(spec, dt_s=dt_s), ecs_period_s)
        alarm_names = getattr(controller, "alarm_names", ())
    return ([t.__name__ for t in FAULT_TYPES] + ["command", "mode", *alarm_names]
            + [f"relief_valve_{r}_rail" for r in RAILS] + ["scenario_failed"])


@dataclasses.dataclass(frozen=True)
class Probe:
    """What a controller declared when it was tried once (`probe_controller`): its status
    entries' shapes (without the batch axis) and its names."""
    status: dict
    alarm_names: tuple
    mode_names: dict
    fuel_mode_names: dict

    def names(self) -> dict:
        """For a manifest: what `judge` later checks requirements against."""
        return {"status": {k: list(v) for k, v in self.status.items()}, "alarm_names": list(self.alarm_names),
                "mode_names": {str(k): v for k, v in self.mode_names.items()},
                "fuel_mode_names": {str(k): v for k, v in self.fuel_mode_names.items()}}


def example_sensors(spec: EngineSpec, params, b: int = 2) -> dict:
    """A sensors dict as a controller gets it (NumPy, b rows): an engine at rest, every
    sensor valid, no remote command yet, the bus up and every control module alive."""
    batch = make_batch(spec, params, [Scenario(name="probe", duration_s=1.0)])
    table = {"t_s": batch.commands.t_s, **batch.commands.values, "soi_offsets_deg": batch.commands.soi_offsets_deg,
             "bus_loss": batch.bus_loss}
    table = jax.tree.map(lambda a: np.asarray(a, params.dt_s.dtype), table)
    x = jax.eval_shape(jax.vmap(lambda s, sc, tb: controller_inputs(params, sc, tb, s, 0.0)),
                       batch.state, batch.scen, table)
    out = {k: np.zeros((b, *v.shape[1:]), v.dtype) for k, v in x.items()}
    out["valid"][:] = 1
    for k in out:
        if k.startswith("rcs_"):
            out[k][:] = np.nan
    out["bus_ok"][:] = 1
    out["ccm_alive"][:] = True
    return out


def probe_controller(controller, spec: EngineSpec, *, dt_s: float = 1e-3, ecs_period_s: float = 0.01,
                     dtype: str = "float32", mode: str = "host") -> Probe:
    """Try a controller once, on a batch of two engines at rest, before a run: its protocol,
    its first commands' names, shapes and kinds (ControllerError, one line), and what its
    status declares. A fusable controller in fused mode is traced, not run; any other is
    called (init, step, status, close)."""
    check_protocol(controller)
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    x = example_sensors(spec, params)
    tpl = jax.tree.map(np.asarray, plant.stack([plant.nominal_inputs(spec, fcv_pct=0.0, dtype=dtype)] * 2))
    frame, load = CommandFrame.of(tpl), np.ones((2,), np.dtype(dtype))

    def once(x):
        state = controller.init(spec, 2)
        state, new = _stepped(controller, state, x, ecs_period_s)
        frame.merge(jax.tree.map(jnp.asarray, tpl) if traced else tpl, new, load, xp=jnp if traced else np)
        return _status(controller, state), state

    traced = is_fusable(controller) or mode == "fused"
    if traced:
        try:
            status, _ = jax.eval_shape(once, jax.tree.map(jnp.asarray, x))
        except _TRACER_ERRORS as e:
            raise _not_pure(controller, e) from None
    else:
        status, state = once(x)
        _close(controller, state)
    shapes = {k: tuple(np.shape(v))[1:] for k, v in status.items()}
    return Probe(status=shapes, alarm_names=tuple(getattr(controller, "alarm_names", ())),
                 mode_names=dict(getattr(controller, "mode_names", {})),
                 fuel_mode_names=dict(getattr(controller, "fuel_mode_names", {})))


_TRACER_ERRORS = (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
                  jax.errors.TracerBoolConversionError, jax.errors.TracerIntegerConversionError)


def _not_pure(controller, e) -> ControllerError:
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return ControllerError(f"controller: {type(controller).__name__}.step is not pure JAX, so it cannot be fused "
                           f"into the plant scan ({type(e).__name__}: {first[:160]}); run it in host mode")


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
    win_start = _window_starts(windows, batch.names + ("",) * pad, b, dt_s)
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
                carry, rec = _fused_chunk(params, scen, table, template_b, load, win_start, carry,
                                          controller=controller, n_records=n_chunk, per_record=per_record,
                                          n_ecs=n_ecs, layout=layout, tile=tile, mesh=mesh)
            except _TRACER_ERRORS as e:        # traced at the first call: the controller is not JAX
                raise _not_pure(controller, e) from None
            if pending:
                collect(*pending)
            pending = (done, rec, carry[0][3], carry[0][0].cycle.cycles)
            done += n_chunk
        collect(*pending)
        plant_carry, ctrl = carry[0], carry[1]
    else:
        plant_carry, adapter = _host_loop(params, controller, ctrl, scen, table, template_b, load, win_start,
                                          plant_carry, n_total, per_record, n_ecs, layout, bar, n_chunk, cycles,
                                          take, tile, devs)
        errors = adapter.errors
    state, hl, bufs, _ = plant_carry
    _close(controller, ctrl)
    reason = partial(command_reason, CommandFrame.of(template_b).column_names(), errors)
    failures = _failures(params, batch, state, hl, n_real, n_ecs, reason)
    return cycles.rows(), failures, [np.asarray(buf)[:n_real] for buf in bufs]


def _host_loop(params, controller, ctrl, scen, table, template_b, load, win_start, plant_carry, n_total,
               per_record, n_ecs, layout, bar, n_chunk, cycles, take, tile, devs):
    """Host mode: per ECS period one compiled dispatch, then the controller through the
    host adapter (one array each way). The arrays come in and the plant carry goes out on
    the host (NumPy). Returns the plant carry and the adapter (its controller errors)."""
    template_np = jax.tree.map(np.asarray, template_b)
    load_np = np.asarray(load)
    fdt = np.dtype(params.dt_s.dtype)
    cmd = CommandFrame.of(template_np).merge(template_np, template_np, load_np, xp=np)
    shape_x, frame_like = _period_outputs.eval_shape(params, scen, table, plant_carry, cmd, win_start,
                                                     n_ecs=n_ecs, layout=layout)
    b = load_np.shape[0]
    out_like = {"x": shape_x, "frame": frame_like,
                "relief_open": jax.ShapeDtypeStruct((b, 2), bool), "failed": jax.ShapeDtypeStruct((b,), bool)}
    out_packer = Packer.of(out_like)
    adapter = HostAdapter(controller, template_np, load_np, Packer.of(shape_x), fdt)
    host = lambda tree: jax.tree.map(np.asarray, tree)
    param_b, rows_b, carry_b = (Bundle.of(params, batched=False), Bundle.of((scen, table, win_start)),
                                Bundle.of(plant_carry))
    packers = HostPacking(adapter.commands, out_packer, param_b, rows_b, carry_b)
    sharding, mesh = placement(devs)
    params_p = shard(param_b.pack(host(params)), replicated(devs))
    rows_p, carry_p = shard((rows_b.pack(host((scen, table, win_start))), carry_b.pack(host(plant_carry))),
                            sharding)
    dt = float(params.dt_s)
    x_cols, relief_cols = out_packer.columns("x"), out_packer.columns("relief_open")
    samples, relief_acc, done = [], np.zeros((b, 2), bool), 0
    cmd_in = adapter.initial
    for k in range(n_total * per_record):
        carry_p, out = _host_period(params_p, rows_p, carry_p, cmd_in, n_ecs=n_ecs, layout=layout, packers=packers,
                                    tile=tile, mesh=mesh)
        out_np = np.asarray(out)
        t = (k + 1) * n_ecs * dt
        ctrl, cmd_in = adapter.step(ctrl, out_np[:, x_cols], t)
        # the rest of the result only on record periods (unpacking its 26 leaves: 0.1 ms)
        relief_acc |= out_np[:, relief_cols] != 0.0
        if (k + 1) % per_record == 0:
            out = out_packer.unpack(out_np, np)
            status = jax.tree.map(np.asarray, _status(controller, ctrl))
            # a scenario the controller just stopped is recorded as failed from here, as in fused mode
            failed = out["failed"] | (cmd_in[:, -1] != 0.0)
            samples.append(_sample(out["frame"], adapter.unpack(cmd_in), status, relief_acc, failed))
            relief_acc = np.zeros((b, 2), bool)
            bar(done + len(samples))
            if len(samples) == n_chunk or done + len(samples) == n_total:
                # (T, B, ...) as the fused scan returns them
                take(done, {key: np.stack([x[key] for x in samples], axis=0) for key in samples[0]})
                plant_carry = carry_b.unpack(host(carry_p), np)
                cycles.take(plant_carry[3], plant_carry[0].cycle.cycles)
                done += len(samples)
                samples = []
    return plant_carry, adapter


class CycleCollector:
    """Host side of the cycle ring. After each chunk the cycles each cylinder completed in
    it are read from their slots into a window of pending rows per scenario (indexed by
    cycle number); rows that every cylinder has completed leave the window as compact
    float32 blocks. Memory is then 4 values per cylinder and cycle, exactly, and the window
    holds only the last chunk's cycles, however long the horizon."""

    def __init__(self, n_real, n_cyl, n_slots, counts, dtype=np.float32):
        self.n_real, self.n_cyl, self.n_slots = n_real, n_cyl, n_slots
        self.counts = np.asarray(counts)[:n_real].astype(np.int64)
        self.base = self.counts.min(axis=1) + 1 if n_real else np.zeros(0, np.int64)  # first pending cycle
        self.values = np.full((n_real, n_slots + 8, n_cyl, N_CYC), np.nan, dtype)
        self.blocks = [[] for _ in range(n_real)]      # per scenario: (cycle numbers, values) blocks

    def take(self, ring, counts):
        ring, counts = np.asarray(ring)[:self.n_real], np.asarray(counts)[:self.n_real].astype(np.int64)
        if np.any(counts - self.counts > self.n_slots):
            warnings.warn(f"more cycles in a chunk than the ring holds (speed above {MAX_SPEED_FACTOR}x rated); "
                          "the oldest are missing from cycles()", RuntimeWarning, stacklevel=3)
        lo = np.maximum(np.maximum(self.counts + 1, counts - self.n_slots + 1), 1)
        k = np.maximum(counts - lo + 1, 0).ravel()
        self.counts = counts
        total = int(k.sum())
        if not total:
            return
        # every (scenario, cylinder, cycle) completed in this chunk, as flat index arrays
        cell = np.repeat(np.arange(k.size), k)
        n = np.repeat(lo.ravel(), k) + np.arange(total) - np.repeat(np.cumsum(k) - k, k)
        b, j = cell // self.n_cyl, cell % self.n_cyl
        row = n - self.base[b]
        if row.max() >= self.values.shape[1]:
            cap = max(2 * self.values.shape[1], int(row.max()) + 1)
            grown = np.full((self.n_real, cap, self.n_cyl, N_CYC), np.nan, self.values.dtype)
            grown[:, :self.values.shape[1]] = self.values
            self.values = grown
        self.values[b, row, j] = ring[b, n % self.n_slots, j]
        self._flush()

    def _flush(self):
        """Move each scenario's leading complete rows out of the window."""
        complete = np.all(np.isfinite(self.values[:, :, :, -1]), axis=2)            # (B, W)
        lead = np.argmin(np.c_[complete, np.zeros((self.n_real, 1), bool)], axis=1)  # first pending row
        for b in np.flatnonzero(lead):
            self.blocks[b].append((self.base[b] + np.arange(lead[b]), self.values[b, :lead[b]].copy()))
        w = self.values.shape[1]
        src = np.arange(w)[None, :] + lead[:, None]                                   # shift left by lead
        shifted = np.take_along_axis(self.values, np.minimum(src, w - 1)[:, :, None, None], axis=1)
        shifted[src >= w] = np.nan
        self.values = shifted
        self.base = self.base + lead

    def rows(self):
        """Per scenario: (cycle numbers (N,), values (N, C, 4)) of the complete cycles, with
        those still in the window behind one a cylinder never completed (cycles lost above
        limits.MAX_SPEED_FACTOR x rated speed)."""
        out = []
        for b, blocks in enumerate(self.blocks):
            done = np.flatnonzero(np.all(np.isfinite(self.values[b, :, :, -1]), axis=1))
            blocks = blocks + [(self.base[b] + done, self.values[b, done])]
            out.append(tuple(np.concatenate(x) for x in zip(*blocks)))
        return out


def _close(controller, ctrl):
    """The controller's optional `close(state)`, once its run is over (an FMU's instances)."""
    close = getattr(controller, "close", None)
    if callable(close):
        close(ctrl)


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
