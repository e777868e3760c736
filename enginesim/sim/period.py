"""One ECS period of plant steps for a batch, the part fused and host mode share: the
steps on the batch held batch-last, failed scenarios frozen at the period's start, the
crank-window samples, the cycle ring, and the controller's inputs at the period's end."""
from __future__ import annotations

import dataclasses
from functools import partial

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import plant
from ..execution import Layout, batch_gate, lastwise
from ..execution.gate import axis_of
from ..plant.health import healthy
from ..plant.inputs import PlantInputs
from .records import CYCLE_VALUES, controller_inputs, cycle_values, plant_frame, resolved_frame


N_CYC = len(CYCLE_VALUES) + 1     # the cycle ring's values and the completion time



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



class Rows(NamedTuple):
    """A sub-batch's per-row constants (B leading): scenario params, the command table, the
    commands' template frame, the load scale and the crank windows' start steps."""
    scen: object
    table: dict
    template: object
    load: object
    win_start: tuple


@dataclasses.dataclass(frozen=True)
class WindowLayout:
    """Static layout of the crank-angle windows: per window its length in steps and its
    signals (with their widths); per-scenario start steps are data."""
    steps: tuple[int, ...]
    signals: tuple[tuple[str, ...], ...]



def _resolved_vector(params, s, signals):
    f = resolved_frame(params, s)
    return jnp.concatenate([jnp.reshape(f[k], (-1,)) for k in signals])



def where_b(mask, a, b):
    """Per scenario: a where mask (B,) else b, for every leaf."""
    return jax.tree.map(lambda x, y: jnp.where(jnp.reshape(mask, (-1,) + (1,) * (x.ndim - 1)), x, y), a, b)



def _ring_slots(state, n_ecs):
    """(B, n_ecs) the feedback ring's slots that the next n_ecs steps write."""
    return lax.rem(state.step[:, None] + jnp.arange(n_ecs, dtype=state.step.dtype)[None, :],
                   jnp.asarray(state.fb_ring.shape[1], state.step.dtype))        # steps count from 0



def ring_saved(state, n_ecs):
    """What the feedback ring holds (B, n_ecs, N) in the slots the next n_ecs steps write."""
    return jnp.take_along_axis(state.fb_ring, _ring_slots(state, n_ecs)[:, :, None], axis=1,
                               mode="promise_in_bounds")



def period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start, saved=None):
    """One ECS period of plant steps with held commands, for the batch. Returns the new
    plant carry (state, health, window buffers), the controller inputs at its end and the
    per-scenario relief-valve flags (B, 2) of the period. saved: `ring_saved` of the
    period's start state, taken by the caller at the end of the period before (None: taken
    here). The caller takes it because, taken here in a loop over periods, its read of the
    ring made XLA copy the whole ring twice a period (docs/performance.md)."""
    state0, hl, bufs, cyc = plant_carry
    # the vmap axis is named apart from the devices' mesh axis ("batch"), so the step's
    # batch-wide predicates reduce over this device's rows, never across devices
    gate = batch_gate("scenarios")
    # the steps run on the batch held batch-last (`execution.lastwise`), the feedback ring
    # and the fault tables batch-first where they lie (a batch-last copy of the tables, made
    # once a chunk, is slower); the period's ends see batch-first trees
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
    saved = ring_saved(state0, n_ecs) if saved is None else saved
    state, (ys, relief) = lax.scan(one, held.held(state0), None, length=n_ecs)
    state = held.tree(state)
    ok = jax.vmap(healthy)(state) & ~hl.failed
    newly = ~ok & ~hl.failed
    rows = jnp.broadcast_to(jnp.arange(slots.shape[0])[:, None], slots.shape)
    ring = state.fb_ring.at[rows, jnp.where(ok[:, None], d, slots)].set(saved, mode="drop")
    no_ring = lambda s: dataclasses.replace(s, fb_ring=None)
    state = dataclasses.replace(where_b(ok, no_ring(state), no_ring(state0)), fb_ring=ring)
    hl = Health(failed=~ok, fail_step=jnp.where(newly, state0.step, hl.fail_step),
                fail_cmd=where_b(newly, cmd, hl.fail_cmd), cmd_bad=hl.cmd_bad)
    new_bufs = []
    for buf, y, start in zip(bufs, ys, win_start):
        # step number of each sample minus the window's first step; outside: dropped
        idx = state0.step[:, None] + 1 + jnp.arange(n_ecs)[None, :] - start[:, None]
        idx = jnp.where((idx >= 0) & (idx < buf.shape[1]) & ok[:, None], idx, buf.shape[1])
        rows = jnp.broadcast_to(jnp.arange(buf.shape[0])[:, None], idx.shape)
        new_bufs.append(buf.at[rows, idx].set(jnp.swapaxes(y, 0, 1), mode="drop"))
    t = state.step[0].astype(params.dt_s.dtype) * params.dt_s
    cyc = _record_cycles(params, cyc, state0.cycle, state.cycle, ok)
    x = batch_inputs(params, scen, table, state, t)
    # relief flags per step (n_ecs, B, 2) -> (B, 2)
    return (state, hl, tuple(new_bufs), cyc), x, jnp.any(relief, axis=0), t



def _record_cycles(params, cyc, before, after, ok):
    """Per-cylinder cycle results into a ring (B, K, C, N_CYC) at slot (cycle number mod
    K): `records.cycle_values` (the completion time last). A cylinder completes at
    most one cycle per ECS period, so checking once a period catches every cycle,
    whatever the record rate."""
    done = (after.cycles > before.cycles) & (after.cycles >= 1) & ok[:, None]
    k = cyc.shape[1]
    slot = jnp.where(done, jnp.mod(after.cycles, k), k)
    vals = cycle_values(params, after)
    rows = jnp.broadcast_to(jnp.arange(cyc.shape[0])[:, None], slot.shape)
    cols = jnp.broadcast_to(jnp.arange(cyc.shape[2])[None, :], slot.shape)
    return cyc.at[rows, slot, cols].set(vals, mode="drop")



def primed(params, scen, plant_carry):
    """The plant carry with the states' look-ups set for their step (`plant.prime`)."""
    state, *rest = plant_carry
    return (jax.vmap(lambda sc, s: plant.prime(params, sc, s))(scen, state), *rest)



def batch_inputs(params, scen, table, state, t):
    """The controller inputs of every row (`records.controller_inputs`) at time t (s)."""
    return jax.vmap(lambda s, sc, tb: controller_inputs(params, sc, tb, s, t))(state, scen, table)


def output_shapes(params, scen, table, state):
    """The shapes and dtypes of a period's controller inputs and plant record (host mode
    packs them), from the batch's state: a period keeps its state's shapes, so they need
    no trace of the period (which took about 3 s of every host-mode program's trace)."""
    def outputs(state):
        t = state.step[0].astype(params.dt_s.dtype) * params.dt_s
        return batch_inputs(params, scen, table, state, t), jax.vmap(lambda s: plant_frame(params, s))(state)
    return jax.eval_shape(outputs, state)



def window_starts(windows, names, b, dt_s):
    starts = []
    for w in windows:
        s = np.full((b,), -(2 ** 30), np.int32)       # never: all samples dropped
        for i, name in enumerate(names):
            if w.scenarios is None or name in w.scenarios:
                s[i] = round(w.t_on_s / dt_s)
        starts.append(s)
    return tuple(starts)
