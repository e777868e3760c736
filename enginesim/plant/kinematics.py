"""Crank-slider kinematics, per cylinder (paper sec. "Torque computation")."""
from __future__ import annotations

import jax.numpy as jnp

from .fastmath import sincos
from .params import PlantParams


def piston(params: PlantParams, phi):
    """Piston travel, volume and lever arm at local crank angle phi (rad after TDC).

    Returns (x, V, g), each shaped like phi: x travel from TDC (m), V cylinder volume (m3),
    g = r (sin phi + lambda sin 2phi / (2 sqrt(1 - lambda^2 sin^2 phi))) (m), the paper's
    torque lever arm; dV/dphi = A_piston * g.
    """
    return piston_sc(params, jnp.sin(phi), jnp.cos(phi))


def piston_sc(params: PlantParams, s, c, xp=jnp):
    """`piston` from the sine and cosine of the local crank angle (`xp`: jnp, or numpy with
    params' geometry as floats, `warmstart`)."""
    r, lam = params.crank_radius, params.rod_ratio
    root = xp.sqrt(1.0 - (lam * s) ** 2)
    x = r * (1.0 - c) + r / lam * (1.0 - root)
    vol = params.clearance_volume + params.piston_area * x
    g = r * (s + lam * s * c / root)
    return x, vol, g


def pistons_at(params: PlantParams, crank):
    """`piston` of every cylinder at shaft angle crank (scalar, rad): the sine and cosine of
    the shaft angle turned by each cylinder's TDC offset, so one sin/cos pair per engine
    serves all C cylinders (the step's costliest functions, at both ends of every step)."""
    s, c = sincos(crank)
    st, ct = sincos(params.tdc_angle)
    return piston_sc(params, s * ct - c * st, c * ct + s * st)
