"""Stage 7, evaluation: per cylinder and cycle (BDC to BDC) pmax, its angle and IMEP from
the sensed cylinder pressure, as the ECS's signal processor reports them once per cycle;
injected fuel, released heat and exhaust temperature from the plant."""
from __future__ import annotations

import jax.numpy as jnp

from .fastmath import wrap
from .params import PlantParams
from .state import CycleEval


def update_cycle(params: PlantParams, ce: CycleEval, p1, v0, v1, local0, dphi, fuel, heat,
                 exh_out, exh_t, local1=None, *, burned, air, e_in, e_out, wall, m_flow, mass1, step1,
                 settle=lambda tree: tree) -> CycleEval:
    """Accumulate one step; latch and restart when a cylinder passes its BDC.
    p1, v0, v1, local0, exh_out (kg this step), exh_t: (C,); fuel (kg injected or admitted),
    heat (J released): (C, 3); burned kg, air (the fresh air where the cylinder closed in
    this step, else negative), e_in and e_out (J: heat + enthalpy in, work + enthalpy out),
    wall (J: heat to the walls, in e_out too), m_flow (kg: net inflow and fuel injected in
    the step) and mass1 (kg after it) (C,); step1 the state's step count after the step
    (the cycle's end, to the step: the time a tachometer's revolution is taken from).
    local1: each cylinder's angle after the step as the next step's local0 will be
    computed (from the wrapped crank the state keeps), so that a BDC crossing is found in
    exactly one step: taken as local0 + dphi, it could round to just before BDC in one
    step and just after it in the next, and count the cycle twice (a lost revolution row,
    found in the nightly run on one machine and not on another).
    settle: the step's `gate.settler`; the BDC crossings go through it, computed once
    for the 28 results that read them, not inside each (docs/performance.md)."""
    work = ce.work + 0.5 * (ce.p_prev + p1) * (v1 - v0)            # trapezoidal p dV
    angle = wrap(local0 + dphi + jnp.pi) - jnp.pi
    higher = p1 > ce.pmax
    pmax = jnp.where(higher, p1, ce.pmax)
    pmax_angle = jnp.where(higher, angle, ce.pmax_angle)
    fuel_acc, heat_acc = ce.fuel + fuel, ce.heat + heat
    exh_m, exh_mt = ce.exh_m + exh_out, ce.exh_mt + exh_out * exh_t
    burned_acc, e_in_acc, e_out_acc = ce.burned + burned, ce.e_in + e_in, ce.e_out + e_out
    wall_acc = ce.wall + wall
    air_acc = jnp.where(air >= 0.0, air, ce.air)
    m_flow_acc = ce.m_flow + m_flow
    rel0 = wrap(local0 - jnp.pi)
    rel1 = wrap((local0 + dphi if local1 is None else local1) - jnp.pi)
    done = (dphi > 0.0) & (rel1 < rel0)
    # The first BDC after the start only starts counting: that cycle began mid-way.
    latch = done & (ce.cycles >= 0)
    done, latch = settle((done, latch))
    reset, keep = done[:, None], latch[:, None]
    z = jnp.zeros_like(work)
    return CycleEval(
        p_prev=p1, work=jnp.where(done, z, work), pmax=jnp.where(done, z, pmax),
        pmax_angle=jnp.where(done, z, pmax_angle), fuel=jnp.where(reset, 0.0, fuel_acc),
        heat=jnp.where(reset, 0.0, heat_acc), burned=jnp.where(done, z, burned_acc), air=air_acc,
        e_in=jnp.where(done, z, e_in_acc), e_out=jnp.where(done, z, e_out_acc), wall=jnp.where(done, z, wall_acc),
        m_flow=jnp.where(done, z, m_flow_acc), m_start=jnp.where(done, mass1, ce.m_start), exh_mt=jnp.where(done, z, exh_mt), exh_m=jnp.where(done, z, exh_m),
        last_imep=jnp.where(latch, work / params.swept_volume, ce.last_imep),
        last_pmax=jnp.where(latch, pmax, ce.last_pmax),
        last_pmax_angle=jnp.where(latch, pmax_angle, ce.last_pmax_angle),
        last_fuel=jnp.where(keep, fuel_acc, ce.last_fuel), last_heat=jnp.where(keep, heat_acc, ce.last_heat),
        last_burned=jnp.where(latch, burned_acc, ce.last_burned), last_air=jnp.where(latch, air_acc, ce.last_air),
        last_e_in=jnp.where(latch, e_in_acc, ce.last_e_in), last_e_out=jnp.where(latch, e_out_acc, ce.last_e_out),
        last_wall=jnp.where(latch, wall_acc, ce.last_wall),
        last_mass_err=jnp.where(latch, (mass1 - ce.m_start - m_flow_acc) / ce.m_start, ce.last_mass_err),
        last_exh_t=jnp.where(latch & (exh_m > 1e-6), exh_mt / jnp.maximum(exh_m, 1e-12), ce.last_exh_t),
        cycles=ce.cycles + done.astype(ce.cycles.dtype),
        last_step=jnp.where(latch, step1, ce.last_step),
    )
