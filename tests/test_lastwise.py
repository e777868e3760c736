"""execution.lastwise: a per-scenario function evaluated on a batch held batch-last against
jax.vmap of it: each rule bit for bit, the whole plant step over a mixed batch to rounding."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from enginesim import plant
from enginesim.execution import BatchGate, Layout, lastwise

from helpers import RESIDUALS, mixed_scenarios

PEAK_ANGLES = {".cycle.pmax_angle": np.radians(2.0), ".cycle.last_pmax_angle": np.radians(2.0)}   # rad, float32

AXIS = "rows"


def _vmapped_and_lastwise(fun, args, first=(), n_calls=1):
    """fun applied n_calls times (its output fed back as its first argument) by jax.vmap
    and by execution.lastwise (the leaves whose path holds one of `first` held batch-first),
    both as batch-first trees."""
    n = jax.tree.leaves(args[0])[0].shape[0]
    by_vmap = jax.vmap(fun, axis_name=AXIS)

    @jax.jit
    def vm(*a):
        return lax.fori_loop(0, n_calls, lambda _, x: by_vmap(x, *a[1:]), a[0])

    @jax.jit
    def lw(*a):
        lays = tuple(Layout.of(x, first=first) for x in a)
        out_lay = lays[0]
        g = lastwise(fun, lays, out_lay, n, AXIS)
        held = [lay.held(x) for lay, x in zip(lays, a)]
        out = lax.fori_loop(0, n_calls, lambda _, x: g(x, *held[1:]), held[0])
        return out_lay.tree(out)
    return vm(*args), lw(*args)


def _rules(x, table, k):
    """Per scenario: x {"v": (3,), "s": ()}, table (4, 5), k () int32."""
    v, s = x["v"], x["s"]
    a = v * s + 1.0                                                  # a scalar broadcast over (3,)
    row = lax.dynamic_index_in_dim(table, 2, 0, keepdims=False)       # a common index, batch-first
    picked = table[k % 4, jnp.arange(3)]                              # a per-scenario gather
    big = lax.pmax(jnp.max(v), AXIS) > 0.5                            # a predicate of the batch
    c = lax.cond(big, lambda: a * 2.0, lambda: a - jnp.sum(table, axis=0)[:3])
    w = jnp.where(v > s, c, jnp.concatenate([row[:2], s[None]]))      # select, concatenate
    m = jnp.reshape(table, (20,))[::7] @ jnp.ones(3, table.dtype)     # reshape, strided slice, dot
    return {"v": w + picked + jnp.transpose(table[:3, :3]).sum(0), "s": s * 0.5 + m + jnp.mean(v)}


@pytest.mark.parametrize("scale", [0.1, 1.0])
def test_rules_equal_vmap(scale):
    """Each rule the evaluator has (and the jax.vmap fallback), with the batch predicate
    false (scale 0.1) and true (1.0), the table held batch-first."""
    rng = np.random.default_rng(3)
    n = 5
    x = {"v": jnp.asarray(rng.random((n, 3)) * scale, jnp.float32), "s": jnp.asarray(rng.random(n), jnp.float32)}
    table = jnp.asarray(rng.random((n, 4, 5)), jnp.float32)
    k = jnp.arange(n, dtype=jnp.int32)
    want, got = _vmapped_and_lastwise(_rules, (x, table, k), first=("",), n_calls=3)
    for w, g in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        np.testing.assert_array_equal(g, w)
    want, got = _vmapped_and_lastwise(_rules, (x, table, k), n_calls=3)     # all batch-last
    for w, g in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("dtype, mixed", [("float32", True), ("float64", True), ("float32", False)])
def test_plant_step_agrees_with_vmapped_step(x62, dtype, mixed):
    """1600 steps of the plant step through lastwise (the feedback ring and fault tables held
    batch-first, as the driver holds them) against the vmapped step, every leaf of the
    state: a mixed batch (start air, a start, faults in different segments, gas operation:
    none of the step's batch-level skips applies) and two copies of one warm diesel
    scenario (all apply). Integers (steps, cycle counts, segments) and flags equal; floats
    to rounding, 5e-4 (float32) or 1e-12 (float64) of each leaf's largest magnitude (found:
    3.7e-4 on a burning cylinder's heat rate, and 5e-15). float32 is only held to its own
    accumulated rounding, which wall heat and the nozzle law up to 0.995 raised from 5.5e-6:
    the same scenario ends at 1442.55 K alone, 1442.31 K in a batch (the vmapped layout),
    1442.55 K through lastwise, 1442.52 K in float64; float64 is the layouts' check of
    doing the same operations. Residuals to `helpers.RESIDUALS`: the operations are the
    same, but XLA fuses, and so contracts multiply-adds, differently in the two layouts."""
    params = plant.make_params(x62, dtype=dtype)
    states, inputs, scens = mixed_scenarios(x62, params)
    if not mixed:
        states, inputs, scens = ([xs[3]] * 2 for xs in (states, inputs, scens))
    state, inp, scen = (jax.tree.map(jnp.asarray, plant.stack(xs)) for xs in (states, inputs, scens))
    state = jax.jit(jax.vmap(lambda sc, s: plant.prime(params, sc, s)))(scen, state)

    def step(s, sc, i):
        return plant.step(params, sc, s, i, BatchGate(AXIS))
    want, got = _vmapped_and_lastwise(step, (state, scen, inp), first=("fb_ring", "table.rows"), n_calls=1600)
    assert int(want.step[0]) == 1600
    tol = 5e-4 if dtype == "float32" else 1e-12
    for (path, w), g in zip(jax.tree_util.tree_flatten_with_path(want)[0], jax.tree.leaves(got)):
        w, g, where = np.asarray(w), np.asarray(g), jax.tree_util.keystr(path)
        if where in PEAK_ANGLES and dtype == "float32":
            # the angle of the cycle's peak pressure: an argmax, which rounding moves across a
            # flat peak (found: 1.1 deg on a gas cylinder's first peak, the pressures equal)
            np.testing.assert_allclose(g, w, rtol=0, atol=PEAK_ANGLES[where], err_msg=where)
        elif where in RESIDUALS:
            # balance residuals: differences of quantities far larger than themselves, so
            # they carry those quantities' rounding, held to an absolute tolerance in their
            # own unit (the envelope's ratios trip at 1; the mass error is a share of the mass)
            np.testing.assert_allclose(g, w, rtol=0, atol=RESIDUALS[where][dtype == "float64"], err_msg=where)
        elif np.issubdtype(w.dtype, np.inexact):
            np.testing.assert_allclose(g, w, rtol=0, atol=tol * max(float(np.max(np.abs(w), initial=0.0)), 1e-30),
                                       err_msg=where)
        else:
            np.testing.assert_array_equal(g, w, err_msg=where)
