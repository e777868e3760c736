"""Elementary functions of the step in forms XLA's CPU backend vectorises. Measured in a
scan over a (256, 48) float32 array (benchmarks/stages.py finds them in the step):
`jnp.mod` on floats is a scalar libm `fmod` call per element (3.5 ns against 0.09 ns for
the floor form below), and `jnp.interp` runs a while loop of binary search per call."""
from __future__ import annotations

import math

import jax.numpy as jnp

TWO_PI = 2.0 * math.pi


def wrap(x, period=TWO_PI):
    """x modulo period, in [0, period], for float x (as jnp.mod; like it, a tiny negative x
    may round to `period` itself)."""
    return x - period * jnp.floor(x * (1.0 / period))


def interp_weights(x, xp):
    """Where x (any shape) falls on the increasing grid xp (K,): one-hot rows (..., K) that
    give jnp.interp(x, xp, fp) as `weights @ fp` for every table fp on that grid (ends held
    outside the grid). Compare-all against K points instead of a binary search."""
    k = xp.shape[0]
    i = jnp.clip(jnp.sum(x[..., None] >= xp[1:-1], axis=-1), 0, k - 2)          # interval
    lo = jnp.arange(k) == i[..., None]
    hi = jnp.arange(k) == i[..., None] + 1
    x0, x1 = jnp.sum(jnp.where(lo, xp, 0.0), -1), jnp.sum(jnp.where(hi, xp, 0.0), -1)
    w = jnp.clip((x - x0) / (x1 - x0), 0.0, 1.0)[..., None]
    return jnp.where(lo, 1.0 - w, 0.0) + jnp.where(hi, w, 0.0)


def interp(x, xp, fp):
    """jnp.interp(x, xp, fp) by `interp_weights` (a sum of products, not a dot, which XLA
    would hand to a matmul library)."""
    return jnp.sum(interp_weights(x, xp) * fp, -1)
