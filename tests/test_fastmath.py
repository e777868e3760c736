"""The step's hand-written elementary functions against NumPy's."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import enginesim  # noqa: F401  (64-bit mode)
from enginesim.plant.fastmath import erfinv, interp, log, sincos, take, wrap

# angles the step meets: the shaft angle plus one step, minus a TDC offset, over a few turns
ANGLES = np.linspace(-13.0, 13.0, 100_001)


@pytest.mark.parametrize("dtype, tol", [(np.float32, 1.2e-7), (np.float64, 1e-15)])
def test_sincos_agrees_with_numpy_to_an_ulp_or_two(dtype, tol):
    """Max abs error against float64 NumPy: float32 libm's own is 6e-8 here, one ulp of 1
    is 1.2e-7 (float32) and 2.2e-16 (float64)."""
    x = ANGLES.astype(dtype)          # the package runs JAX in 64-bit mode
    s, c = jax.jit(sincos)(jnp.asarray(x))
    assert s.dtype == dtype and c.dtype == dtype
    ref = x.astype(np.float64)
    assert np.abs(np.asarray(s, np.float64) - np.sin(ref)).max() < tol
    assert np.abs(np.asarray(c, np.float64) - np.cos(ref)).max() < tol


def test_sincos_keeps_sign_symmetry_and_the_unit_circle():
    x = jnp.asarray(ANGLES, jnp.float32)
    s, c = sincos(x)
    s_neg, c_neg = sincos(-x)
    np.testing.assert_array_equal(np.asarray(s_neg), -np.asarray(s))
    np.testing.assert_array_equal(np.asarray(c_neg), np.asarray(c))
    assert np.abs(np.asarray(s) ** 2 + np.asarray(c) ** 2 - 1.0).max() < 3e-7


@given(st.lists(st.integers(0, 9), min_size=1, max_size=12))
def test_take_equals_indexing(index):
    x = np.arange(40.0).reshape(10, 4)
    np.testing.assert_array_equal(np.asarray(take(jnp.asarray(x), tuple(index))), x[index])


def test_take_builds_no_gather():
    """The point of `take`: slices and a concatenate, no gather in the program."""
    text = jax.jit(lambda v: take(v, (0, 0, 1, 1, 2, 3, 4, 7))).lower(jnp.zeros(8)).as_text()
    assert "gather" not in text and "slice" in text


def test_wrap_and_interp_agree_with_numpy():
    x = np.linspace(-20.0, 20.0, 4001)
    np.testing.assert_allclose(np.asarray(wrap(jnp.asarray(x))), np.mod(x, 2 * np.pi), atol=1e-12)
    xp, fp = np.array([0.0, 1.0, 2.5, 4.0]), np.array([1.0, -2.0, 0.5, 3.0])
    np.testing.assert_allclose(np.asarray(interp(jnp.asarray(x), jnp.asarray(xp), jnp.asarray(fp))),
                               np.interp(x, xp, fp), atol=1e-12)


@pytest.mark.parametrize("dtype, tol", [(np.float32, 3e-7), (np.float64, 2e-15)])
def test_log_agrees_with_numpy_over_the_normal_range(dtype, tol):
    """Relative error against float64 NumPy (absolute where |log x| < 1) over 1e-30..1e30
    and densely over the mantissa's reduction boundary (sqrt 2): float32 rounds e ln 2 to
    about 1e-7 relative."""
    x = np.concatenate([np.geomspace(1e-30, 1e30, 100_001), np.linspace(0.5, 2.0, 20_001)]).astype(dtype)
    got = np.asarray(jax.jit(log)(jnp.asarray(x)), np.float64)
    ref = np.log(x.astype(np.float64))
    assert np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1.0)) < tol


@pytest.mark.parametrize("dtype, tol", [(np.float32, 5e-6), (np.float64, 1e-9)])
def test_erfinv_inverts_the_standard_librarys_erf(dtype, tol):
    """erf(erfinv(x)) = x (math.erf, float64) on the noise's uniform grid (odd multiples of
    2^-23 in (-1, 1), every 97th), tails included; the error in x relative to the smaller
    of |x| and 1 - |x| (erf flattens at the ends). Measured: float32 2.4e-6 (XLA's own
    float32 erf_inv 8.6e-5 on the same grid)."""
    import math
    k = np.arange(-(2 ** 23) + 1, 2 ** 23, 2 * 97, dtype=np.int64)
    x = np.concatenate([k, [-(2 ** 23) + 1, 2 ** 23 - 1]]) * 2.0 ** -23
    y = np.asarray(jax.jit(erfinv)(jnp.asarray(x.astype(dtype))), np.float64)
    back = np.asarray([math.erf(v) for v in y])
    x = x.astype(dtype).astype(np.float64)
    assert np.all(np.isfinite(y)) and np.all(np.sign(y) == np.sign(x))
    err = np.abs(back - x) / np.maximum(np.minimum(np.abs(x), 1.0 - np.abs(x)), 1e-30)
    assert np.max(err) < tol, np.max(err)
