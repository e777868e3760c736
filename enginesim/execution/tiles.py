"""How a device runs its rows: in tiles of a few hundred rows, in loops whose trip count
XLA cannot see (so a scenario's bits do not depend on its batch or its record rate).
docs/design.md "Why the execution looks the way it does"."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

# rows a CPU device steps at once (`by_tiles`), the fastest tile measured (docs/performance.md)
TILE_ROWS_CPU = 128
# a tile's rows are a multiple of this: 8 float32 (or 4 float64) lanes of an AVX2 vector,
# so no row of a tile falls in a loop's scalar remainder (docs/design.md "The bit-for-bit promise")
ROW_MULTIPLE = 8


def by_tiles(fn, tile, out_axes, carried):
    """fn(params, *rows) run on `tile` rows at a time, one tile after the other, for a
    device's rows (a multiple of tile; None: all at once, no loop). On CPU the step's
    intermediates for a few hundred rows outgrow the core's L2 cache.
    out_axes: per output (a prefix of its tree), the axis its rows lie on. carried:
    (output, argument) indices of the output that updates an argument of the same shapes
    (the plant's carry), which the loop then updates in place instead of writing a copy."""
    def run(params, *rows):
        n = jax.tree.leaves(rows)[0].shape[0]
        if tile is None:
            return fn(params, *rows)
        out_i, arg_i = carried
        # jitted, so that the shapes' trace is the loop body's too (jit caches it): traced
        # twice, the chunk took 2 s more to trace, most of a second process's start with
        # the compilation cache
        f = jax.jit(fn)
        shapes = jax.eval_shape(f, params, *jax.tree.map(lambda x: x[:tile], rows))
        full = tuple(rows[arg_i] if i == out_i else
                     jax.tree.map(lambda x, ax=ax: jnp.zeros(x.shape[:ax] + (n,) + x.shape[ax + 1:], x.dtype), sh)
                     for i, (ax, sh) in enumerate(zip(out_axes, shapes)))

        def body(i, outs):
            args = rows[:arg_i] + (outs[out_i],) + rows[arg_i + 1:]
            o = f(params, *jax.tree.map(lambda x: lax.dynamic_slice_in_dim(x, i * tile, tile, 0), args))
            return tuple(jax.tree.map(lambda a, b: lax.dynamic_update_slice_in_dim(a, b, i * tile, ax), fa, fo)
                         for ax, fa, fo in zip(out_axes, outs, o))
        # a trip count XLA cannot see: one loop body, the same for one tile or many, so a
        # scenario's bits cannot depend on how many tiles its batch needs (lax.map over
        # reshaped tiles rounded differently from the untiled program on one device)
        return lax.fori_loop(0, lax.optimization_barrier(jnp.int32(n // tile)), body, full)
    return run


def opaque_scan(f, carry, n: int):
    """`lax.scan(f, carry, None, length=n)` with a trip count XLA cannot see: one loop
    body for every n. XLA inlines a loop of one trip into the loop around it and fuses its
    body with what surrounds it there, which moved float32 results by rounding: a record
    of one ECS period (100 Hz records) gave other cycles than a record of several."""
    # traced once, for the shapes and the body alike (jit keeps the trace; inline splices it
    # into the loop, so the program is op for op the one of two traces): traced twice per
    # level, a fused chunk traced its ECS period four times
    fj = jax.jit(f, inline=True)
    ys = jax.eval_shape(fj, carry, None)[1]
    ys = jax.tree.map(lambda s: jnp.zeros((n,) + s.shape, s.dtype), ys)

    def body(i, cy):
        c, y = fj(cy[0], None)
        return c, jax.tree.map(lambda a, b: lax.dynamic_update_index_in_dim(a, b, i, 0), cy[1], y)
    return lax.fori_loop(0, lax.optimization_barrier(jnp.int32(n)), body, (carry, ys))


def tiling(per_dev, devs, tile_rows):
    """(rows per device, rows per tile or None): the rows padded to a whole number of equal
    tiles of at most tile_rows, each a multiple of ROW_MULTIPLE rows (so is a device's
    rows where it runs them all at once, off CPU). XLA's CPU code steps a batch's arrays in
    vectors of 8 float32 lanes and leaves the rest to a scalar loop, which rounds some
    results differently: a row's bits depended on where its batch's size put it (the 5th
    row of 5 in float64, every row of 4 in float32, against a batch of 8)."""
    if tile_rows is None:
        tile_rows = TILE_ROWS_CPU if devs[0].platform == "cpu" else None
    elif isinstance(tile_rows, bool) or not isinstance(tile_rows, int) or tile_rows < 1 or tile_rows % ROW_MULTIPLE:
        raise ValueError(f"tile_rows: expected a positive multiple of {ROW_MULTIPLE}, got {tile_rows!r}")
    if tile_rows is None:
        return _round_up(per_dev, ROW_MULTIPLE), None
    n = -(-per_dev // tile_rows)
    tile = _round_up(-(-per_dev // n), ROW_MULTIPLE)
    return n * tile, tile


def _round_up(n, k):
    return -(-n // k) * k


def pad_rows(tree, n):
    """Repeat the last scenario n times (fills the batch to a multiple of the devices)."""
    if n == 0:
        return tree
    return jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], n, 0)]), tree)
