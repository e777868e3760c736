"""Host mode: one compiled ECS period per dispatch, the controller called in Python on
NumPy arrays between dispatches (through the host adapter, one array each way)."""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from ..execution import Bundle, Packer, by_tiles, placement, replicated, shard
from .host_adapter import HostAdapter
from .records import plant_frame
from .period import flag_commands, output_shapes, period, primed, ring_saved
from .calls import sample, status_of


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
    several devices each runs its own rows, `tile` at a time (as `fused_chunk`)."""
    tiles = by_tiles(partial(_host_rows, n_ecs=n_ecs, layout=layout, packers=packers), tile, out_axes=(0, 0),
                     carried=(0, 1))

    def run(params, rows, carry, cmd_in):
        # the ring's slots the period writes, read before the tiles' loop (read in it, XLA
        # copied the whole ring twice, as in a fused chunk's loop over periods: `period`)
        saved = ring_saved(packers.carry.unpack(carry, jnp)[0], n_ecs)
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
    state, hl, bufs, cyc = primed(params, scen, packers.carry.unpack(carry, jnp))
    plant_carry = (state, flag_commands(hl, bad, state.step), bufs, cyc)
    plant_carry, x, relief, _ = period(params, scen, table, plant_carry, cmd, n_ecs, layout, win_start, saved)
    state, hl, _, _ = plant_carry
    out = {"x": x, "frame": jax.vmap(lambda s: plant_frame(params, s))(state), "relief_open": relief,
           "failed": hl.failed}
    return packers.carry.pack(plant_carry, jnp), packers.out.pack(out, jnp, dtype=params.dt_s.dtype)



def host_loop(run, params, controller, ctrl, rows, plant_carry, cycles, take, bar):
    """Host mode: per ECS period one compiled dispatch, then the controller through the
    host adapter (one array each way). The arrays come in and the plant carry goes out on
    the host (NumPy). Returns the plant carry, the controller state and the controller's
    errors (`HostAdapter.errors`). Arguments as `fused.fused_loop`'s."""
    scen, table, template_b, load, win_start = rows
    n_total, per_record, n_ecs, layout, n_chunk, tile = (run.n_total, run.per_record, run.n_ecs, run.layout,
                                                         run.n_chunk, run.tile)
    template_np = jax.tree.map(np.asarray, template_b)
    load_np = np.asarray(load)
    fdt = np.dtype(params.dt_s.dtype)
    shape_x, frame_like = output_shapes(params, scen, table, plant_carry[0])
    b = load_np.shape[0]
    out_like = {"x": shape_x, "frame": frame_like,
                "relief_open": jax.ShapeDtypeStruct((b, 2), bool), "failed": jax.ShapeDtypeStruct((b,), bool)}
    out_packer = Packer.of(out_like)
    adapter = HostAdapter(controller, template_np, load_np, Packer.of(shape_x), fdt)
    host = lambda tree: jax.tree.map(np.asarray, tree)
    param_b, rows_b, carry_b = (Bundle.of(params, batched=False), Bundle.of((scen, table, win_start)),
                                Bundle.of(plant_carry))
    packers = HostPacking(adapter.commands, out_packer, param_b, rows_b, carry_b)
    sharding, mesh = placement(run.devs)
    params_p = shard(param_b.pack(host(params)), replicated(run.devs))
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
        # the rest of the result only on record periods (unpacking all its leaves every period costs)
        relief_acc |= out_np[:, relief_cols] != 0.0
        if (k + 1) % per_record == 0:
            out = out_packer.unpack(out_np, np)
            status = jax.tree.map(np.asarray, status_of(controller, ctrl))
            # a scenario the controller just stopped is recorded as failed from here, as in fused mode
            failed = out["failed"] | (cmd_in[:, -1] != 0.0)
            samples.append(sample(out["frame"], adapter.unpack(cmd_in), status, relief_acc, failed))
            relief_acc = np.zeros((b, 2), bool)
            bar(done + len(samples))
            if len(samples) == n_chunk or done + len(samples) == n_total:
                # (T, B, ...) as the fused scan returns them
                take(done, {key: np.stack([x[key] for x in samples], axis=0) for key in samples[0]})
                plant_carry = carry_b.unpack(host(carry_p), np)
                cycles.take(plant_carry[3], plant_carry[0].cycle.cycles)
                done += len(samples)
                samples = []
    return plant_carry, ctrl, adapter.errors
