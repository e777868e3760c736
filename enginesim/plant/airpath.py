"""Stage 3b, the air path (docs/physics.md "Air path"): the exhaust receiver, filled by the
cylinders' outflow with the enthalpy it carries and emptied through the turbine; the
turbocharger's rotor between turbine and compressor power; the compressor's delivery
through the charge air cooler, and the auxiliary blowers', into the scavenge receiver,
which the scavenge ports empty. Scalars per scenario, explicit in time: the receivers'
and the rotor's time constants (0.5 s and more) are far above dt.

Filling and emptying (a receiver of volume V, perfectly mixed, no heat loss):
    dm/dt = sum mdot_in - sum mdot_out,   d(m u(T))/dt = sum mdot_in h_in - sum mdot_out h(T),
the turbine a nozzle of its effective area to the back pressure, with the isentropic
enthalpy drop times its efficiency as power; the compressor's speed lines and efficiency
in `AirPathParams`; the rotor J w dw/dt = P_turbine - P_compressor. The maps are estimates
(no public maps of the class's turbochargers), calibrated in the engine file.
"""
from __future__ import annotations

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from .cylinders import AIR, mix
from .gasflow import mass_flow
from .params import RPM, AirPathParams, PlantParams
from .thermo import Powers, species_cv, species_h, species_u

OMEGA_FLOOR = 0.02      # share of the rated rotor speed below which the rotor's torque is held (P / w)


@pytree_dataclass
class AirState:
    """The air path's state, scalars: receiver pressures (Pa) and temperatures (K), the
    rotor's speed (rad/s) and the auxiliary blowers' switch (1.0 on, 0.0 off)."""
    p_scav: object
    t_scav: object
    p_exh: object
    t_exh: object
    tc_omega: object
    blower: object


def compressor(ap: AirPathParams, th, omega, p_scav):
    """(flow kg/s, power W, outlet temperature K) of the compressor at rotor speed omega
    (rad/s) delivering to p_scav (Pa) from ambient. The flow from the speed line through the
    pressure ratio, none below it (surge and reverse flow are not modelled)."""
    n = jnp.maximum(omega / ap.omega_rated, OMEGA_FLOOR)
    pr = p_scav / ap.p_amb
    phi = 1.0 + (1.0 - (pr - 1.0) / ((ap.pr_rated - 1.0) * n * n)) / ap.slope
    phi = jnp.clip(phi, 0.0, 1.0 + 1.0 / ap.slope)
    flow = ap.m_rated * n * phi * (omega / ap.omega_rated >= OMEGA_FLOOR)
    eta = jnp.maximum(ap.eta_c * (1.0 - ap.eta_drop * (phi - 1.0) ** 2 - ap.eta_speed_drop * (1.0 - n) ** 2),
                      0.2 * ap.eta_c)
    kappa = 1.0 + th.r[0] / species_cv(th, 0, ap.t_amb, jnp)
    rise = jnp.maximum(pr, 1.0) ** ((kappa - 1.0) / kappa) - 1.0
    t_out = ap.t_amb * (1.0 + rise / eta)
    power = flow * (species_h(th, 0, t_out, jnp) - species_h(th, 0, ap.t_amb, jnp))
    return flow, power, t_out


def turbine(params: PlantParams, ap: AirPathParams, th, y_exh, p_exh, t_exh):
    """(flow kg/s, power W) of the turbine: nozzle flow of its effective area from the
    exhaust receiver (composition y_exh, SPECIES-tuple) to the back pressure, and the
    isentropic enthalpy drop times its efficiency."""
    r = mix(y_exh, [th.r[i] for i in range(4)])
    cv = mix(y_exh, [species_cv(th, i, t_exh, jnp) for i in range(4)])
    kappa = (cv + r) / cv
    flow = jnp.maximum(mass_flow(params, ap.turbine_cda, p_exh, t_exh, ap.p_back, t_exh, r), 0.0)
    drop = 1.0 - jnp.minimum(ap.p_back / p_exh, 1.0) ** ((kappa - 1.0) / kappa)
    return flow, ap.eta_t * flow * (cv + r) * t_exh * drop


def blowers(ap: AirPathParams, on, p_scav):
    """(the switch after the step, flow kg/s): on below blower_on, off above blower_off,
    as it was between; the fan curve's flow against the rise over ambient."""
    on1 = jnp.where(p_scav < ap.blower_on, 1.0, jnp.where(p_scav > ap.blower_off, 0.0, on))
    rise = jnp.clip(1.0 - (p_scav - ap.p_amb) / ap.blower_rise, 0.0, 1.0)
    return on1, on1 * ap.blower_flow * jnp.sqrt(rise)


def _u_cv(th, y, t):
    """(u J/kg, c_v J/(kg K)) of gas of composition y (SPECIES-tuple) at t (K)."""
    pw = Powers(t, jnp)
    return (mix(y, [species_u(th, i, pw, jnp) for i in range(4)]),
            mix(y, [species_cv(th, i, pw, jnp) for i in range(4)]))


def _receiver(th, y, v, p, t, dm, dh, dt):
    """(p, t) of a receiver of volume v holding gas of composition y (SPECIES-tuple of
    scalars) after the step, from its net inflow dm (kg/s) and net enthalpy inflow dh (W):
    m1 = m + dm dt, m1 u(T1) = m u(T) + dh dt, T1 by two Newton steps from T."""
    r = mix(y, [th.r[i] for i in range(4)])
    u, cv = _u_cv(th, y, t)
    m = p * v / (r * t)
    m1 = jnp.maximum(m + dm * dt, 1e-3 * m)
    target = m * u + dh * dt
    t1 = t + (target - m1 * u) / (m1 * cv)
    # one Newton correction with c_v at t1: the energy then holds to third order in the step
    u1, cv1 = _u_cv(th, y, t1)
    t1 = t1 + (target - m1 * u1) / (m1 * cv1)
    return m1 * r * t1 / v, t1


def advance(params: PlantParams, ap: AirPathParams, s: AirState, y_exh, port, exhaust, dt):
    """The air path after one step. port: (flow, enthalpy flow) summed over the cylinders'
    scavenge ports, exhaust: over their exhaust valves and safety valves, both > 0 into the
    cylinders (kg/s, W, the step's means as the cylinders' own balance uses them). Returns
    (AirState, dict of the step's flows (kg/s) and powers (W): the step keeps only the
    state; tests and analyses read the dict)."""
    th = params.thermo
    m_c, p_c, t_c = compressor(ap, th, s.tc_omega, s.p_scav)
    on1, m_b = blowers(ap, s.blower, s.p_scav)
    t_cool = t_c - ap.cooler_eff * (t_c - ap.t_water)
    m_t, p_t = turbine(params, ap, th, y_exh, s.p_exh, s.t_exh)
    h_exh = mix(y_exh, [species_h(th, i, s.t_exh, jnp) for i in range(4)])
    h_cool = species_h(th, 0, jnp.maximum(t_cool, ap.t_water), jnp)
    # below ambient (the cylinders drawing on a standing rotor) air comes in through the
    # compressor's free passage: an estimate, the turbine's effective area
    m_in = jnp.maximum(mass_flow(params, ap.turbine_cda, ap.p_amb, ap.t_amb, s.p_scav, s.t_scav), 0.0)
    h_amb = species_h(th, 0, ap.t_amb, jnp)
    p_s1, t_s1 = _receiver(th, AIR, ap.v_scav, s.p_scav, s.t_scav, m_c + m_b + m_in - port[0],
                           (m_c + m_b) * h_cool + m_in * h_amb - port[1], dt)
    p_e1, t_e1 = _receiver(th, y_exh, ap.v_exh, s.p_exh, s.t_exh, -exhaust[0] - m_t, -exhaust[1] - m_t * h_exh, dt)
    omega = jnp.maximum(s.tc_omega, OMEGA_FLOOR * ap.omega_rated)
    w1 = jnp.maximum(s.tc_omega + dt * (p_t - p_c) / (ap.inertia * omega), 0.0)
    return (AirState(p_scav=p_s1, t_scav=t_s1, p_exh=p_e1, t_exh=t_e1, tc_omega=w1, blower=on1),
            dict(compressor=m_c, blower=m_b, turbine=m_t, p_turbine=p_t, p_compressor=p_c))
