"""Stage 2c, wall heat: the heat the cylinder charge loses to the cover, the piston crown and
the liner, by Woschni's correlation (docs/physics.md "Wall heat", the form and constants of
docs/engine-data.md). The paper's plant has none (sec. "Simplified Thermodynamics"); without
it the model is too efficient away from rated load.

    h = f 0.012 p^0.8 T^-0.53 D^-0.2 w^0.8          (W/(m2 K); p Pa, T K, D m, w m/s)
    w = C1 c_m + C2 (V_d T_r / (p_r V_r)) (p - p_mot)

C1 6.18 while the cylinder exchanges gas, 2.28 while it is sealed; the combustion term only
while sealed, p_mot the motored pressure by polytropic compression from the state where the
cylinder last sealed (r). The wall area is head and piston (pi D^2 / 4 each) and the liner
uncovered above the piston, 4 (V - V_c) / D."""
from __future__ import annotations

import math

import jax.numpy as jnp

from .._pytree import pytree_dataclass

COEFFICIENT = 0.012       # Woschni's constant in SI units (docs/engine-data.md)
C1_EXCHANGE = 6.18
C1_SEALED = 2.28
C2_SEALED = 3.24e-3       # m/(s K)
POLYTROPIC = 1.33         # estimate: the motored compression's exponent (air, with wall heat)
W_FLOOR = 1e-3            # m/s: the gas speed's floor (a stopped engine), keeps its logarithm finite


@pytree_dataclass
class WallParams:
    """coef = f x 0.012 x D^-0.2 (SI); the wall's areas: ends (m2, head + piston), the
    liner's per m3 of volume above the clearance (1/m, 4 / D); the area-weighted wall
    temperature of the ends (K) and the liner's (K); c_m per rad/s of crank speed (m:
    stroke / pi); the swept and clearance volumes (m3)."""
    coef: object
    ends: object
    liner_per_vol: object
    t_ends: object
    t_liner: object
    cm_per_omega: object
    swept: object
    clearance: object


def wall_params(spec, f) -> WallParams:
    """From the engine file's [wall_heat] and geometry; `f` the params' array constructor."""
    wh, g = spec.wall_heat, spec.geometry
    bore, stroke = g.bore_mm / 1e3, g.stroke_mm / 1e3
    end = math.pi / 4 * bore ** 2
    swept = end * stroke
    t_ends = 0.5 * (wh.head_temperature_c + wh.piston_temperature_c) + 273.15
    return WallParams(coef=f(wh.calibration_factor * COEFFICIENT * bore ** -0.2), ends=f(2.0 * end),
                      liner_per_vol=f(4.0 / bore), t_ends=f(t_ends), t_liner=f(wh.liner_temperature_c + 273.15),
                      cm_per_omega=f(stroke / math.pi), swept=f(swept), clearance=f(swept / (g.compression_ratio - 1)))


def reference(wp: WallParams, p, vol, temp):
    """The combustion term's reference (C, 2) at a sealing: log of the polytropic constant
    p V^n, and V_d T / (p V) (K/Pa), from the pressure (Pa), volume (m3) and temperature (K)."""
    return jnp.stack([jnp.log(p) + POLYTROPIC * jnp.log(vol), wp.swept * temp / (p * vol)], axis=-1)


def update_reference(wp: WallParams, ref, sealing, p, vol, temp):
    """ref (C, 2) replaced by the state at the step's end where a cylinder sealed in it."""
    return jnp.where(sealing[..., None], reference(wp, p, vol, temp), ref)


def loss(wp: WallParams, p, temp, vol, omega, sealed, ref, heat_capacity, dt):
    """Heat flow to the walls (W, (C,), > 0 lost) at the step's start: pressure (Pa),
    temperature (K), volume (m3), sealed (bool) and the reference (C, 2), all per cylinder;
    omega the crank speed (rad/s); heat_capacity m c_v of the charge (J/K). Locally
    implicit in the charge's temperature, h A (T - T_w) / (1 + h A dt / (m c_v)): a nearly
    empty cylinder (a valve stuck open) cannot be cooled past its wall in one step."""
    p_mot = jnp.exp(ref[..., 0] - POLYTROPIC * jnp.log(vol))
    combustion = jnp.where(sealed, C2_SEALED * ref[..., 1] * jnp.maximum(p - p_mot, 0.0), 0.0)
    w = jnp.where(sealed, C1_SEALED, C1_EXCHANGE) * wp.cm_per_omega * jnp.abs(omega) + combustion
    h = wp.coef * jnp.exp(0.8 * jnp.log(p * jnp.maximum(w, W_FLOOR)) - 0.53 * jnp.log(temp))
    a_liner = wp.liner_per_vol * jnp.maximum(vol - wp.clearance, 0.0)
    ha = h * (wp.ends + a_liner)
    q = h * (wp.ends * (temp - wp.t_ends) + a_liner * (temp - wp.t_liner))
    return q / (1.0 + ha * dt / heat_capacity)
