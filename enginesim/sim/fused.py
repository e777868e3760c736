"""Fused mode: the controller traced into the plant's scan, a chunk of records per
dispatch, each device running its own rows in tiles."""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import numpy as np
import jax.numpy as jnp
from jax.sharding import PartitionSpec

from .commands import CommandFrame, first_bad
from ..execution import by_tiles, opaque_scan, placement, put, replicated
from .records import plant_frame
from .period import flag_commands, period, primed, ring_saved, where_b
from .calls import TRACER_ERRORS, not_pure, sample, status_of, stepped


@partial(jax.jit, static_argnames=("controller", "n_records", "per_record", "n_ecs", "layout", "tile", "mesh"))
def fused_chunk(params, scen, table, template, load_scale, win_start, carry, controller, n_records,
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



def _fused_rows(params, scen, table, template, load_scale, win_start, carry, controller, n_records,
                per_record, n_ecs, layout):
    plant_carry = primed(params, scen, carry[0])
    carry = (plant_carry, ring_saved(plant_carry[0], n_ecs)) + tuple(carry[1:])

    frame = CommandFrame.of(template)
    nominal = frame.merge(template, template, load_scale)

    def ecs_period(carry, _):
        plant_carry, saved, ctrl, cmd = carry
        plant_carry, x, relief, t = period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start,
                                           saved)
        ctrl, new = stepped(controller, ctrl, x, t)
        cmd = frame.merge(template, new, load_scale)
        # a scenario whose commands are not finite stops there (an error of the controller's);
        # the plant holds the nominal frame for it, so nothing non-finite enters the step
        bad = first_bad(cmd)
        state, hl, bufs, cyc = plant_carry
        plant_carry = (state, flag_commands(hl, bad, state.step), bufs, cyc)
        cmd = where_b(bad != 0, nominal, cmd)
        return (plant_carry, ring_saved(plant_carry[0], n_ecs), ctrl, cmd), relief

    def record(carry, _):
        carry, relief = opaque_scan(ecs_period, carry, per_record)
        (state, hl, _, _), _, ctrl, cmd = carry
        frame = jax.vmap(lambda s: plant_frame(params, s))(state)
        return carry, sample(frame, cmd, status_of(controller, ctrl), jnp.any(relief, axis=0), hl.failed)

    carry, records = opaque_scan(record, carry, n_records)
    return (carry[0],) + carry[2:], records


def fused_loop(run, params, controller, ctrl, rows, plant_carry, cycles, take, bar):
    """Fused mode over a sub-batch (`run.RunPlan`, `period.Rows`): chunk after chunk of
    records, the next dispatched before this one's records are read, so the host copies
    and tables them while the devices run (dispatch is asynchronous). Returns the plant
    carry, the controller state and the controller's errors (none in fused mode). The first
    commands held are the template frame at the scenarios' load."""
    sharding, mesh = placement(run.devs)
    inputs = dataclasses.replace(rows.template, load_scale=rows.load)
    scen, table, template_b, load, win_start, plant_carry, ctrl, inputs = put(
        (*rows, plant_carry, ctrl, inputs), sharding)
    # the engine's parameters committed to every device once, not copied there per call
    params = put(params, replicated(run.devs), batched=False)
    carry, pending, done = (plant_carry, ctrl, inputs), None, 0

    def collect(first, rec, ring, counts):
        take(first, jax.tree.map(np.asarray, rec))
        cycles.take(ring, counts)
        bar(min(first + run.n_chunk, run.n_total))

    while done < run.n_total:
        try:
            carry, rec = fused_chunk(params, scen, table, template_b, load, win_start, carry,
                                     controller=controller, n_records=run.n_chunk, per_record=run.per_record,
                                     n_ecs=run.n_ecs, layout=run.layout, tile=run.tile, mesh=mesh)
        except TRACER_ERRORS as e:        # traced at the first call: the controller is not JAX
            raise not_pure(controller, e) from None
        if pending:
            collect(*pending)
        pending = (done, rec, carry[0][3], carry[0][0].cycle.cycles)
        done += run.n_chunk
    collect(*pending)
    return carry[0], carry[1], {}
