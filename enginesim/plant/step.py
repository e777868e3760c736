"""The plant step: one pure function advancing every cylinder and the crank by dt.

A linear pipeline of the stages of DESIGN.md; each stage is a pure function in its own
module, vectorised over the cylinder axis.
"""
from __future__ import annotations

import jax.numpy as jnp

from .actuation import actuate
from .cylinders import Boundary, advance, port_area, valve_area
from .evaluation import update_cycle
from .inputs import PlantInputs
from .kinematics import piston
from .mechanics import advance_speed, induced_torque
from .params import PlantParams
from .receivers import boundary, lag_load
from .state import PlantState

TWO_PI = 2.0 * jnp.pi


def step(params: PlantParams, state: PlantState, inputs: PlantInputs) -> PlantState:
    dt = params.dt_s
    # The crank is taken to turn at the current speed through the step; the cylinders see
    # volume and port area at both ends of it, and the torque they give back is averaged
    # over the same two ends, so gas work and shaft work agree.
    dphi = state.omega * dt
    local0 = state.crank - params.tdc_angle
    local1 = local0 + dphi

    # 1. actuation
    act = actuate(params, inputs, local0, dphi, state.ev_lift)

    # heat release: rectangular fuel rate (from actuation) through a PT1, times LHV
    # (paper sec. "Fuel Injection"); exact discretisation of the PT1.
    a = 1.0 - jnp.exp(-dt / params.hr_tau)
    heat1 = state.heat_rate + a * (act.fuel_kg * params.lhv / dt - state.heat_rate)

    # 3. cylinders
    p_scav, t_scav, p_exh, t_exh = boundary(params, state.load)
    p_b = jnp.stack([p_scav, p_exh, params.sa_p])
    t_b = jnp.stack([t_scav, t_exh, params.sa_t])
    x0, v0, g0 = piston(params, local0)
    x1, v1, g1 = piston(params, local1)
    sa_cda = params.sa_cda * act.sa_open
    areas = lambda x, lift: jnp.stack([port_area(params, x), valve_area(params, lift), sa_cda], -1)
    b0 = Boundary(v0, params.piston_area * g0 * state.omega, areas(x0, act.lift0), state.heat_rate)
    b1 = Boundary(v1, params.piston_area * g1 * state.omega, areas(x1, act.lift1), heat1)
    mass1, temp1, p0, p1 = advance(params, state.mass, state.temp, b0, b1, p_b, t_b)

    # 4. mechanics
    m_ind = 0.5 * (induced_torque(params, p0, p_scav, g0) + induced_torque(params, p1, p_scav, g1))
    omega1, _, _ = advance_speed(params, state.omega, m_ind, inputs)
    crank = state.crank + dphi
    fwd, back = crank >= TWO_PI, crank < 0.0
    crank = jnp.where(fwd, crank - TWO_PI, jnp.where(back, crank + TWO_PI, crank))
    rev = state.rev + fwd.astype(state.rev.dtype) - back.astype(state.rev.dtype)
    load1 = lag_load(params, state.load, m_ind * state.omega)

    # 7. evaluation
    cycle = update_cycle(params, state.cycle, p0, p1, v0, v1, local0, dphi, act.fuel_kg)

    return PlantState(step=state.step + 1, rev=rev, crank=crank, omega=omega1, mass=mass1,
                      temp=temp1, ev_lift=act.lift1, heat_rate=heat1, load=load1, cycle=cycle)
