"""Stage 3, cylinders: single-zone first law for an open system, all cylinders at once
(paper sec. "Simplified Thermodynamics"). Second-order (Heun) step in time."""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .gasflow import mass_flow
from .params import PlantParams


def port_area(params: PlantParams, x):
    """Effective scavenge port area (m2) at piston travel x: uncovered height x width x Cd."""
    return params.port_cd_width * jnp.maximum(x - params.port_x_open, 0.0)


def valve_area(params: PlantParams, lift):
    """Effective exhaust valve area (m2): curtain area, limited by the seat area."""
    d = params.ev_diameter
    return params.ev_cd * jnp.minimum(jnp.pi * d * lift, jnp.pi / 4.0 * d * d)


class Boundary(NamedTuple):
    """What the cylinders see at one instant: vol, dvdt (m3, m3/s), heat (W), all (C,);
    cda, per restriction a (C,) effective area: scavenge port, exhaust valve, start-air
    valve and, on dual-fuel engines, the gas admission valve."""
    vol: jnp.ndarray
    dvdt: jnp.ndarray
    cda: tuple
    heat: jnp.ndarray


class Reservoirs(NamedTuple):
    """The reservoirs behind the R restrictions, per restriction: p, t, gas constant r and
    `one_way` (a Python bool: a non-return valve, no backflow into the reservoir)."""
    p: tuple
    t: tuple
    r: tuple
    one_way: tuple


def _terms(params: PlantParams, mass, temp, p, per_pa, cdas, res: Reservoirs):
    """dm/dt (kg/s), the enthalpy term (W) and the flows (list of (C,)) of the restrictions
    cdas with their reservoirs res, > 0 inflow."""
    dm, enthalpy, flows = 0.0, 0.0, []
    for cda, p_r, t_r, r_r, one_way in zip(cdas, res.p, res.t, res.r, res.one_way):
        mdot = mass_flow(params, cda, p_r, t_r, p, temp, r_r)
        if one_way:
            mdot = jnp.maximum(mdot, 0.0)
        m_eq = jnp.abs(p_r - p) * per_pa
        mdot = jnp.clip(mdot, -m_eq, m_eq)
        t_up = jnp.where(mdot > 0.0, t_r, temp)
        enthalpy = enthalpy + mdot * (params.cp * t_up - params.cv * temp)
        dm = dm + mdot
        flows.append(mdot)
    return dm, enthalpy, flows


def always(terms, zeros):
    """The `gate` that computes the valves' terms in every step."""
    return terms()


def rates(params: PlantParams, mass, temp, b: Boundary, res: Reservoirs, gate=always):
    """dm/dt, dT/dt (C,), pressure (C,) and the restriction flows (R-tuple of (C,)), > 0
    inflow. The restrictions are separate (C,) arrays, not a (C, R) one: batched, a
    (B, C, R) array has R = 3 or 4 as its minor dimension, which XLA's CPU loops vectorise
    poorly (measured 3x the time per element of the same work on (B, C) arrays).

    The scavenge ports and the exhaust valve (the first two) flow in every step; the
    terms of the others (start air, gas admission) come from `gate(terms, zeros)`, which
    may return `zeros` where it knows their areas are all zero: their terms are exact zeros
    then (0 x a finite flow function), added to the same sums, so skipping them changes
    no bit of the result.

    dT/dt = (Q - p dV/dt + sum_k mdot_k (h_k - u)) / (m c_v), with h_k the upstream enthalpy
    (reservoir for inflow, cylinder for outflow) and mdot_k > 0 into the cylinder; this is
    the paper's equation with the in- and outflow terms written per restriction.
    """
    p = mass * params.gas_r * temp / b.vol
    # no restriction moves more in one step than would bring the cylinder to its
    # reservoir's pressure (at the cylinder's V and T): with a large open valve at a small
    # volume (an exhaust valve stuck open near TDC) the flow's time constant falls below
    # dt and an explicit step overshoots, chatters and drives the pressure negative
    per_pa = b.vol / (params.gas_r * temp) / params.dt_s
    dm, enthalpy, flows = _terms(params, mass, temp, p, per_pa, b.cda[:2], Reservoirs(*(x[:2] for x in res)))
    if len(b.cda) > 2:
        rest = Reservoirs(*(x[2:] for x in res))
        zero = jnp.zeros_like(p)
        x_dm, x_enthalpy, x_flows = gate(lambda: _terms(params, mass, temp, p, per_pa, b.cda[2:], rest),
                                         (zero, zero, [zero] * (len(b.cda) - 2)))
        dm, enthalpy, flows = dm + x_dm, enthalpy + x_enthalpy, flows + list(x_flows)
    dtemp = (b.heat - p * b.dvdt + enthalpy) / (mass * params.cv)
    return dm, dtemp, p, flows


def advance(params: PlantParams, mass, temp, start: Boundary, end: Boundary, res: Reservoirs, gate=always):
    """Heun step over dt between the boundaries at the two ends of the step (volume and
    valve areas are known functions of time over the step). Second order because explicit
    Euler at 1 ms moves pmax and IMEP by more than 2 % against 0.1 ms. `gate`: see `rates`.
    Returns mass, temperature at the end, the pressures at both ends (C,) and the mean
    restriction flows over the step (R-tuple of (C,))."""
    dt = params.dt_s
    dm0, dT0, p0, f0 = rates(params, mass, temp, start, res, gate)
    dm1, dT1, _, f1 = rates(params, mass + dt * dm0, temp + dt * dT0, end, res, gate)
    m1 = mass + 0.5 * dt * (dm0 + dm1)
    t1 = temp + 0.5 * dt * (dT0 + dT1)
    p1 = m1 * params.gas_r * t1 / end.vol
    return m1, t1, p0, p1, tuple(0.5 * (a + b) for a, b in zip(f0, f1))
