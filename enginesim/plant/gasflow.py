"""Compressible flow through a restriction (paper sec. "Simplified Thermodynamics", fig. 4)."""
from __future__ import annotations

import jax.numpy as jnp

from .params import PlantParams


def mass_flow(params: PlantParams, cda, p_a, t_a, p_b, t_b, gas_r=None):
    """Mass flow (kg/s) from side a to side b through effective area cda (m2); negative
    when b is upstream. Broadcasts over its arguments. `gas_r` is the upstream gas's gas
    constant (default: the cylinder gas of the paper's single-gas model).

    Critical flow below the critical pressure ratio, subcritical nozzle flow above it, and
    above `pr_lin` a straight line to zero at equal pressures: the true flow function has an
    infinite slope there, which makes an explicit 1 ms step chatter.
    """
    k = params.kappa
    forward = p_a >= p_b
    p_up = jnp.where(forward, p_a, p_b)
    p_dn = jnp.where(forward, p_b, p_a)
    t_up = jnp.where(forward, t_a, t_b)
    pr = p_dn / p_up
    prc = jnp.clip(pr, params.pr_crit, params.pr_lin)
    lpr = jnp.log(prc)
    psi_sub = jnp.sqrt(jnp.maximum(
        2.0 * k / (k - 1.0) * (jnp.exp(2.0 / k * lpr) - jnp.exp((k + 1.0) / k * lpr)), 0.0))
    psi_near = params.psi_lin * (1.0 - pr) / (1.0 - params.pr_lin)
    psi = jnp.where(pr > params.pr_lin, psi_near, psi_sub)
    r = params.gas_r if gas_r is None else gas_r
    mdot = cda * p_up * jnp.sqrt(1.0 / (r * t_up)) * psi
    return jnp.where(forward, mdot, -mdot)
