"""Compressible restriction flow against hand computation; window timing against brute force."""
import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from enginesim import plant
from enginesim.plant.actuation import window_overlap
from enginesim.plant.gasflow import mass_flow

K, R = 1.32, 287.0  # the bundled engines' gas


def hand_flow(cda, p_up, t_up, p_dn):
    pr = max(p_dn / p_up, (2 / (K + 1)) ** (K / (K - 1)))
    psi = math.sqrt(2 * K / (K - 1) * (pr ** (2 / K) - pr ** ((K + 1) / K)))
    return cda * p_up / math.sqrt(R * t_up) * psi


@pytest.mark.parametrize("pr", [0.1, 0.3, 0.54, 0.7, 0.9, 0.96])
def test_critical_and_subcritical_flow_match_hand_computation(params64, pr):
    p_up, t_up, cda = 30e5, 300.0, 2e-3
    got = float(mass_flow(params64, cda, p_up, t_up, pr * p_up, 800.0))
    assert got == pytest.approx(hand_flow(cda, p_up, t_up, pr * p_up), rel=1e-9)


def test_critical_flow_is_choked(params64):
    a = float(mass_flow(params64, 1e-3, 10e5, 300.0, 1e5, 300.0))
    b = float(mass_flow(params64, 1e-3, 10e5, 300.0, 3e5, 300.0))
    assert a == pytest.approx(b, rel=1e-12)   # both below the critical ratio 0.54


def test_flow_reverses_with_the_pressure_difference(params64):
    fwd = float(mass_flow(params64, 1e-2, 4e5, 320.0, 2e5, 900.0))
    back = float(mass_flow(params64, 1e-2, 2e5, 900.0, 4e5, 320.0))
    assert fwd > 0 and back == pytest.approx(-fwd, rel=1e-12)


def test_flow_is_smooth_through_equal_pressures(params64):
    """Zero at equal pressure, finite slope, continuous at the start of the linear region."""
    p = 3e5
    dps = np.array([-1e3, -1.0, 0.0, 1.0, 1e3])
    m = np.asarray(mass_flow(params64, 0.1, p + dps, 320.0, p, 320.0))
    assert m[2] == 0.0
    slope_small = (m[3] - m[1]) / 2.0
    slope_larger = (m[4] - m[0]) / 2e3
    assert np.isfinite(slope_small) and slope_small == pytest.approx(slope_larger, rel=1e-6)
    pr_lin = float(params64.pr_lin)
    below = float(mass_flow(params64, 0.1, p, 320.0, p * (pr_lin - 1e-9), 320.0))
    above = float(mass_flow(params64, 0.1, p, 320.0, p * (pr_lin + 1e-9), 320.0))
    assert below == pytest.approx(above, rel=1e-6)


def brute_overlap(start, end, a0, a1, n=20000):
    a = np.linspace(a0, a1, n, endpoint=False) + (a1 - a0) / (2 * n)
    inside = np.mod(a - start, 2 * np.pi) < np.mod(end - start, 2 * np.pi)
    return inside.mean() * (a1 - a0)


@given(start=st.floats(-7, 7), width=st.floats(0, 6.2), a0=st.floats(-20, 20), span=st.floats(0.0, 3.0))
def test_window_overlap_matches_brute_force(start, width, a0, span):
    got = float(window_overlap(jnp.float64(start), jnp.float64(start + width),
                               jnp.float64(a0), jnp.float64(a0 + span)))
    assert got == pytest.approx(brute_overlap(start, start + width, a0, a0 + span), abs=5e-4 * max(span, 1e-3) + 1e-9)


@pytest.mark.parametrize("dtype, rel", [("float32", 1e-6), ("float64", 1e-11)])
def test_flow_function_polynomial_matches_the_closed_form(x62, dtype, rel):
    """psi = sqrt(1 - pr) x polynomial (what the step evaluates) against the paper's closed
    form in float64 over the whole subcritical range. float32: the whole flow expression is
    within 1e-6 (measured 6.2e-7; the closed form evaluated in float32 is off by 2.8e-6), at
    the pressure ratio the step sees (the float32 quotient: near pr_lin = 0.995 its rounding
    alone moves sqrt(1 - pr) by up to 6e-6, which no evaluation of psi can undo)."""
    from enginesim.plant.params import flow_function
    params = plant.make_params(x62, dtype=dtype)
    pr = np.linspace(float(params.pr_crit), float(params.pr_lin), 997)
    p_up, t = 20e5, 600.0
    p_dn = np.asarray(pr * p_up, dtype)
    got = np.asarray(mass_flow(params, np.asarray(1e-3, dtype), np.asarray(p_up, dtype), np.asarray(t, dtype),
                               p_dn, np.asarray(t, dtype)))
    seen = (p_dn / np.asarray(p_up, dtype)).astype(float)
    want = 1e-3 * p_up / np.sqrt(float(params.gas_r) * t) * flow_function(seen, float(params.kappa))
    np.testing.assert_allclose(got, want, rtol=rel)
