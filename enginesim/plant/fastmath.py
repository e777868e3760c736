"""Elementary functions of the step in forms XLA's CPU backend vectorises: `jnp.mod` on
floats is a scalar libm `fmod` call per element, and `jnp.interp` runs a while loop of
binary search per call (the measurements: docs/performance.md)."""
from __future__ import annotations

import math

import jax.numpy as jnp
from jax import lax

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


def log(x):
    """Natural log of float x > 0 (finite, normal; no checks) by the exponent's bits and
    the atanh series of the mantissa on [sqrt(1/2), sqrt(2)) (to s^9 in float32, s^17 in
    float64: truncation below 3e-9 and 3e-16). XLA's CPU `log` and `log1p` ran at about
    3 and 5 ns an element, several times a multiply-add polynomial (docs/performance.md)."""
    f64 = x.dtype == jnp.float64
    ints, bits, bias = (jnp.int64, 52, 1023) if f64 else (jnp.int32, 23, 127)
    b = lax.bitcast_convert_type(x, ints)
    frac = (b & ((1 << bits) - 1)) | (bias << bits)
    m = lax.bitcast_convert_type(frac, x.dtype)                  # [1, 2)
    e = ((b >> bits) - bias).astype(x.dtype)
    big = m > math.sqrt(2.0)
    m = jnp.where(big, 0.5 * m, m)
    e = jnp.where(big, e + 1.0, e)
    s = (m - 1.0) / (m + 1.0)                                     # |s| < 0.172
    s2 = s * s
    n = 8 if f64 else 4
    poly = 1.0 / (2 * n + 1)
    for j in range(n - 1, -1, -1):
        poly = poly * s2 + 1.0 / (2 * j + 1)
    return e * math.log(2.0) + 2.0 * s * poly


# erfinv in float32: M. Giles, "Approximating the erfinv function" (GPU Computing Gems,
# Jade Edition, 2011), its single-precision polynomials in w = -log(1 - x^2), central
# (w < 5, in w - 2.5) and tail (in sqrt(w) - 3), highest power first
_ERFINV_CENTRAL = (2.81022636e-08, 3.43273939e-07, -3.5233877e-06, -4.39150654e-06, 0.00021858087,
                   -0.00125372503, -0.00417768164, 0.246640727, 1.50140941)
_ERFINV_TAIL = (-0.000200214257, 0.000100950558, 0.00134934322, -0.00367342844, 0.00573950773,
                -0.0076224613, 0.00943887047, 1.00167406, 2.83297682)


def erfinv(x):
    """The inverse error function of float x in (-1, 1): Giles' polynomials above in
    float32 with `log` for w (XLA's `erf_inv` takes a `log1p` there), `lax.erf_inv` in
    float64. Relative error about 1e-7 in float32 (Giles)."""
    if x.dtype == jnp.float64:
        return lax.erf_inv(x)
    w = -log((1.0 - x) * (1.0 + x))
    central, tail = w - 2.5, jnp.sqrt(w) - 3.0
    p, q = _ERFINV_CENTRAL[0], _ERFINV_TAIL[0]
    for a, b in zip(_ERFINV_CENTRAL[1:], _ERFINV_TAIL[1:]):
        p, q = p * central + a, q * tail + b
    return jnp.where(w < 5.0, p, q) * x
