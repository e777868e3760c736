"""Elementary functions of the step in forms XLA's CPU backend vectorises: `jnp.mod` on
floats is a scalar libm `fmod` call per element, and `jnp.interp` runs a while loop of
binary search per call (the measurements: docs/performance.md)."""
from __future__ import annotations

import math

import jax.numpy as jnp

TWO_PI = 2.0 * math.pi


def wrap(x, period=TWO_PI):
    """x modulo period, in [0, period], for float x (as jnp.mod; like it, a tiny negative x
    may round to `period` itself)."""
    return x - period * jnp.floor(x * (1.0 / period))


def take(x, index: tuple):
    """x[index] along the first axis for a static index tuple, as slices of its runs of
    consecutive entries: a gather, even with constant indices, keeps XLA's CPU backend from
    vectorising the whole fusion it lands in (the sensor stage ran as scalar code)."""
    runs, start = [], 0
    for k in range(1, len(index) + 1):
        if k == len(index) or index[k] != index[k - 1] + 1:
            runs.append(x[index[start]:index[k - 1] + 1])
            start = k
    return runs[0] if len(runs) == 1 else jnp.concatenate(runs)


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


# pi/2 in three parts for the range reduction: the first has 8 significant bits, so k x part
# is exact for the quadrant counts k of any angle the step meets
_PIO2 = (1.5703125, 4.838267948966e-4, (math.pi / 2 - 1.5703125) - 4.838267948966e-4)


def sincos(x):
    """(sin x, cos x) for float x by quadrant reduction and Taylor polynomials on
    [-pi/4, pi/4] (to x^9 in float32, x^17 in float64: truncation below 2e-9 and 5e-17).
    XLA's CPU backend turns jnp.sin and jnp.cos into a scalar libm `sincosf` call per
    element, inside every fusion the angle is fused into; this is multiplies and adds."""
    f64 = x.dtype == jnp.float64
    k = jnp.round(x * (2.0 / math.pi))
    r = x - k * _PIO2[0]
    r = r - k * _PIO2[1]
    r = r - k * _PIO2[2]
    r2 = r * r
    n = 8 if f64 else 4           # sin to r^(2n+1), cos to r^(2n+2)
    s, c = 1.0 / math.factorial(2 * n + 1), 1.0 / math.factorial(2 * n + 2)
    for j in range(n, -1, -1):
        if j < n:
            s = s * -r2 + 1.0 / math.factorial(2 * j + 1)
        c = c * -r2 + 1.0 / math.factorial(2 * j)
    s = s * r                     # the sum above is sin r / r
    q = k.astype(jnp.int32) & 3
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos
