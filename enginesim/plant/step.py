"""The plant step: one pure function advancing every cylinder, both rails and the crank
by dt. A linear pipeline of the stages of docs/design.md, vectorised over the cylinder
axis: `step` calls one function per stage (`fuel_systems`, `heat_release`,
`wall_heat`, `cylinder_gas`, `air_path`, `crank_motion`, `feedback_signals`, `sensor_readings`,
`cycle_evaluation`), each taking the parameters, the state and what the stages before it
gave, and wiring the physics of its own module."""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from . import airpath, combustion, envelope, fuel, gas, wallheat
from .actuation import actuate
from .combustion import closed
from .cylinders import (Boundary, Charge, advance, port_area, receiver_mix, reservoirs, safety_valve_area,
                        species_step, valve_area)
from .evaluation import update_cycle
from .fault_table import FaultRow, sensor_columns
from .gate import EVERY, Gate
from .fastmath import TWO_PI, take
from .feedback import channel_slices, feedback_step
from .inputs import PlantInputs
from .kinematics import pistons_at
from .mechanics import advance_speed, induced_torque
from .params import BAR, PlantParams
from .thermo import cylinder_pressure, mixture
from .receivers import lag_load, state_boundary
from .scenario_arrays import ScenarioParams
from .sensors import sense, with_noise
from .state import PlantState


def _time(params: PlantParams, state: PlantState):
    return state.step.astype(params.dt_s.dtype) * params.dt_s


def prime(params: PlantParams, scen: ScenarioParams, state: PlantState) -> PlantState:
    """The state with what its step looks up set for its step: the sensor noise draws
    (`sensors.with_noise`) and the fault table's segment. The step reads both from its
    state and sets the next step's on the new one; the time loops call this once at their
    start, so a state from `init_state`, or one carried between chunks, steps the same."""
    state = with_noise(params, scen, state)
    return dataclasses.replace(state, fault_seg=scen.table.segment(_time(params, state)))


def _segments(seg, gate):
    """(which, first) over the batch: which 0 where every scenario is in segment 0 (no
    fault has started yet), 1 where all are in one segment, `first`, else 2."""
    first, last = gate.bounds(seg)
    return jnp.where(last == 0, 0, jnp.where(first == last, 1, 2)), first


def _faults(table, seg, gate, lo=0, hi=None):
    """Columns lo:hi of the fault row of segment seg. Where every scenario of the batch is
    in the same segment (a sweep's faults share their times), the batch reads it as one
    slice of the tables, not a gather per scenario. The same row whichever way it is found;
    why it pays: docs/performance.md."""
    # (the columns sliced from the row, in the branch: sliced from the table first, the
    # branches' common operand, the slice was a copy of the table every step)
    pick = lambda s: lax.dynamic_index_in_dim(table.rows, s, 0, keepdims=False)[lo:hi]
    if not gate.batched:
        return FaultRow(pick(seg), table.layout, lo)
    which, first = _segments(seg, gate)
    return FaultRow(lax.cond(which == 1, lambda: pick(first), lambda: pick(seg)), table.layout, lo)


def with_fault_row(table, seg, gate, stage, lo=0, hi=None):
    """stage(row) for columns lo:hi of the step's fault row (`_faults`). Where no scenario
    of the batch has a fault yet (most steps of most runs), stage sees a constant zero row
    (the table's row of segment 0, `fault_table.fault_table`), whose terms XLA folds away
    (docs/performance.md): `gate.shortcut`, so stage must give the same bits from a zero
    row either way (actuation and the sensors do)."""
    zero = FaultRow(jnp.zeros(table.rows.shape[-1:], table.rows.dtype)[lo:hi], table.layout, lo)
    return gate.shortcut(_segments(seg, gate)[0] == 0, lambda: stage(zero),
                         lambda: stage(_faults(table, seg, gate, lo, hi)))


class Fuel(NamedTuple):
    """Stage 2's results for one scenario: the injectors' elapsed times (C, N), the fuel
    injected in the step per cylinder from each rail and the gas burn's demand (C,) kg,
    the rails' and the GVU's new pressures (Pa), their relief flags, the gas quality and
    the gas burn's shape."""
    inj_e: jnp.ndarray
    pil_e: jnp.ndarray
    main_kg: jnp.ndarray
    pilot_kg: jnp.ndarray
    gas_kg: jnp.ndarray
    rail_p: jnp.ndarray
    pilot_p: jnp.ndarray
    relief: jnp.ndarray
    p_relief: jnp.ndarray
    gas_p: jnp.ndarray
    quality: jnp.ndarray
    gas_burn: tuple          # (total, left, start), gas.burn_demand's


class Burn(NamedTuple):
    """Stage 2b's results: the heat release law's new rate (C, 3) W, the pistons at both
    ends of the step (position, volume, dV/dphi), the fuel injected (C,) kg, the species'
    masses at the start (air, burned, diesel, gas), whether the cylinder is closed at both
    ends, what burns (`combustion.burn`) and its heat (C,) W."""
    heat1: jnp.ndarray
    pistons: tuple           # ((x0, v0, g0), (x1, v1, g1))
    injected: jnp.ndarray
    masses0: tuple
    sealed: tuple            # (sealed0, sealed1)
    kg: object
    heat_w: jnp.ndarray
    wiebe: object            # combustion.WiebeState after the step, or None (the paper's law)


class Cylinders(NamedTuple):
    """Stage 3's results: the receivers' boundary (Pa, K, rpm), the flow reservoirs, the
    composition at the start, the new mass (kg) and temperature (K), pressure at both ends
    (Pa), the flows (kg/s, per restriction), enthalpy flow and work (W), the new species and
    exhaust receiver composition, the envelope's worst ratio, the gas admitted (kg) and
    each restriction's enthalpy flow (W)."""
    p_scav: jnp.ndarray
    p_exh: jnp.ndarray
    tc_rpm: jnp.ndarray
    res: object
    y0: tuple
    mass1: jnp.ndarray
    temp1: jnp.ndarray
    p0: jnp.ndarray
    p1: jnp.ndarray
    flows: tuple
    h_flow: jnp.ndarray
    work: jnp.ndarray
    species1: tuple          # (burned, diesel, gas) kg
    exh_comp: jnp.ndarray
    masses1: tuple
    worst: jnp.ndarray
    admitted: jnp.ndarray
    h_flows: tuple


class Crank(NamedTuple):
    """Stage 4's results: the new speed (rad/s), crank angle (rad, 0 to 2 pi), revolution
    count and the receivers' lagged load."""
    omega1: jnp.ndarray
    crank: jnp.ndarray
    rev: jnp.ndarray
    load1: jnp.ndarray


def step(params: PlantParams, scen: ScenarioParams, state: PlantState, inputs: PlantInputs,
         gate: Gate | None = None) -> PlantState:
    """One step of dt for one scenario: the paper's pipeline, one stage after the other.
    `gate`: the executor's batch gate (`plant.gate`), so that work no scenario of the batch
    needs in this step is skipped for all of them; default `EVERY`, all computed. The
    results are the same bits either way."""
    gate = EVERY if gate is None else gate
    t = _time(params, state)
    settle = gate.settler(state.step)
    # The crank is taken to turn at the current speed through the step; the cylinders see
    # volume and valve areas at both ends of it, and the torque they give back is averaged
    # over the same two ends, so gas work and shaft work agree.
    dphi = state.omega * params.dt_s
    local0 = state.crank - params.tdc_angle

    act = actuation(params, scen, state, inputs, local0, dphi, gate)                       # 1. actuation
    fs = fuel_systems(params, state, inputs, act, local0, dphi, gate)                    # 2. fuel systems
    burn = heat_release(params, state, act, fs, dphi, settle)                            # 2b. combustion
    wall = wall_heat(params, state, burn, settle)                                        # 2c. wall heat
    cyl = cylinder_gas(params, state, act, fs, burn, wall, gate, settle)                 # 3. cylinders
    air = air_path(params, state, cyl)                                                   # 3b. air path
    mech = crank_motion(params, state, inputs, act, burn, cyl, dphi)                     # 4. mechanics
    ring, fb = feedback_signals(params, scen, state, inputs, act, cyl, gate)             # 5. feedback
    sensed, valid, held = sensor_readings(params, scen, state, t, fs, cyl, mech, fb, gate)  # 6. sensors
    cycle = cycle_evaluation(params, state, sensed, fs, burn, wall, cyl, mech, local0, dphi, settle)  # 7. evaluation

    # the next step's look-ups, set on the new state
    burned1, diesel1, gas1 = cyl.species1
    return prime(params, scen, PlantState(
        step=state.step + 1, rev=mech.rev, crank=mech.crank, omega=mech.omega1, mass=cyl.mass1, temp=cyl.temp1,
        burned=burned1, diesel=diesel1, fuel_gas=gas1, exh_comp=cyl.exh_comp, heat_w=burn.heat_w,
        wall_ref=wallheat.update_reference(params.wall, state.wall_ref, burn.sealed[1] & ~burn.sealed[0], cyl.p1,
                                           burn.pistons[1][1], cyl.temp1),
        envelope=jnp.maximum(state.envelope, cyl.worst), air=air,
        ev_lift=act.lift1, heat_rate=burn.heat1, wiebe=burn.wiebe, load=mech.load1, rail_p=fs.rail_p, pilot_p=fs.pilot_p,
        relief=jnp.stack([fs.relief, fs.p_relief]),
        inj_elapsed=fs.inj_e, pil_elapsed=fs.pil_e, gas_p=fs.gas_p, gas_quality=fs.quality, gav_pos=act.gav1,
        gas_burn_total=fs.gas_burn[0], gas_burn_left=fs.gas_burn[1], gas_burn_start=fs.gas_burn[2],
        fb_ring=ring, fb_out=fb, sensed=sensed, valid=valid, held=held, diag=act.diag, cycle=cycle,
        noise=state.noise, fault_seg=state.fault_seg))


def actuation(params: PlantParams, scen: ScenarioParams, state: PlantState, inputs: PlantInputs, local0, dphi,
              gate):
    """1. Actuation (`actuation.actuate`) with the step's fault row. Where no scenario of
    the batch has a fault yet, actuate sees a constant zero row, whose terms XLA folds away
    (docs/performance.md); the same bits as from the looked-up zeros."""
    run = lambda row: actuate(params, inputs, row, local0, dphi, state.ev_lift, state.gav_pos)
    return with_fault_row(scen.table, state.fault_seg, gate, run, 0, sensor_columns(scen.table.layout))


def fuel_systems(params: PlantParams, state: PlantState, inputs: PlantInputs, act, local0, dphi, gate) -> Fuel:
    """2. Fuel systems: injectors at the current rail pressure, pumps, rails; the GVU's
    supply and the burn's shape from ignition by the pilot (or main) injection."""
    dt = params.dt_s

    def injectors(ip, p_rail, elapsed, soi, dur, ok, stuck, stuck_value):
        """(elapsed after the step (C, N), volume injected per cylinder (C,)). The volume of
        a rail no scenario injects from in this step (no command, no injector stuck open:
        in diesel mode the pilot, in gas mode the main rail) is skipped: exact zeros."""
        run = lambda: fuel.injector_step(ip, p_rail, elapsed, soi, dur, local0[:, None], dphi, dt, ok,
                                         stuck, stuck_value)
        fires = gate.any((dur > 0.0) | (stuck & (stuck_value > 0.5)))
        # XLA recomputes the injector curves inside every reduction that reads them (and
        # folds a sum of sums into one reduction), so only this one reads the volumes
        vol = lax.cond(fires, lambda: jnp.sum(run()[1], axis=1), lambda: jnp.zeros_like(local0))
        return run()[0], vol

    inj_e, inj_v = injectors(params.inj, state.rail_p, state.inj_elapsed, inputs.inj_soi, inputs.inj_dur,
                             act.inj_ok, act.inj_stuck, act.inj_stuck_value)
    n_rel = state.omega / params.rated_omega
    v_in = jnp.sum(fuel.pump_flow(params.rail, n_rel, act.fcv_pct))
    main_kg = inj_v * params.rail.density
    rail_p, relief = fuel.rail_step(params.rail, state.rail_p, v_in, jnp.sum(main_kg) / (params.rail.density * dt), dt)
    if params.pilot_rail is not None:
        pil_e, pil_v = injectors(params.pilot_inj, state.pilot_p, state.pil_elapsed, inputs.pil_soi,
                                 inputs.pil_dur, act.pil_ok, act.pil_stuck, act.pil_stuck_value)
        pv_in = jnp.sum(fuel.pump_flow(params.pilot_rail, 1.0, act.pilot_fcv_pct))   # electric pump
        pilot_kg = pil_v * params.pilot_rail.density
        pilot_p, p_relief = fuel.rail_step(params.pilot_rail, state.pilot_p, pv_in,
                                           jnp.sum(pilot_kg) / (params.pilot_rail.density * dt), dt)
    else:
        pil_e, pilot_p, p_relief = state.pil_elapsed, state.pilot_p, jnp.zeros_like(relief)
        pilot_kg = jnp.zeros_like(main_kg)

    if params.gas is not None:
        gp = params.gas
        gas_p, quality = gas.gvu_step(gp, state.gas_p, state.gas_quality, inputs.gas_enable,
                                      inputs.gas_p_set, act.gas_tripped, dt)
        ignite = (pilot_kg > 0.0) | (main_kg > 0.0)
        b_total, b_left, b_start, gas_kg = gas.burn_demand(
            gp, state.fuel_gas, state.gas_burn_total, state.gas_burn_left, state.gas_burn_start,
            ignite, local0, dphi)
    else:
        gas_p, quality = state.gas_p, state.gas_quality
        b_total, b_left, b_start = state.gas_burn_total, state.gas_burn_left, state.gas_burn_start
        gas_kg = jnp.zeros_like(main_kg)
    return Fuel(inj_e, pil_e, main_kg, pilot_kg, gas_kg, rail_p, pilot_p, relief, p_relief, gas_p, quality,
                (b_total, b_left, b_start))


def heat_release(params: PlantParams, state: PlantState, act, fs: Fuel, dphi, settle) -> Burn:
    """2b. The heat release law, rectangular rate through a PT1 per source (sec. "Fuel
    Injection"), or for the diesel the engine file's Wiebe law (`combustion.wiebe_demand`),
    gives the demand; what burns of it: `combustion.burn`."""
    dt = params.dt_s
    fuel_kg = jnp.stack([fs.main_kg, fs.pilot_kg, fs.gas_kg], axis=1)                    # (C, 3)
    heat1 = state.heat_rate + params.hr_alpha * (fuel_kg * params.lhvs / dt - state.heat_rate)
    # (an engine without gas has no gas LHV: its demand stays zero)
    demand = 0.5 * (state.heat_rate + heat1) * dt / jnp.where(params.lhvs > 0.0, params.lhvs, 1.0)
    wiebe1 = state.wiebe
    if params.wiebe is not None:       # the engine file's Wiebe law for the diesel (main, pilot)
        d_w, wiebe1 = combustion.wiebe_demand(params.wiebe, state.wiebe, fuel_kg[:, :2], state.omega, dphi)
        demand = jnp.concatenate([d_w, demand[:, 2:]], axis=1)
        heat1 = jnp.concatenate([d_w * params.lhvs[:2] / dt, heat1[:, 2:]], axis=1)
    (x0, v0, g0), (x1, v1, g1) = settle((pistons_at(params, state.crank), pistons_at(params, state.crank + dphi)))
    injected = fs.main_kg + fs.pilot_kg
    masses0 = (jnp.maximum(state.mass - state.burned - state.diesel - state.fuel_gas, 0.0),
               state.burned, state.diesel, state.fuel_gas)
    sealed0, sealed1 = closed(params, x0, act.lift0), closed(params, x1, act.lift1)
    burn_kg = settle(combustion.burn(params, demand, masses0[0], state.diesel + injected, state.fuel_gas,
                                     state.temp, sealed0))
    heat_w = ((burn_kg.main + burn_kg.pilot) * params.lhvs[0] + burn_kg.gas * params.lhvs[2]) / dt
    return Burn(heat1, ((x0, v0, g0), (x1, v1, g1)), injected, masses0, (sealed0, sealed1), burn_kg, heat_w,
                wiebe1)


def wall_heat(params: PlantParams, state: PlantState, burn: Burn, settle):
    """2c. Heat to the walls (C,) W by Woschni's correlation, at the step's start
    (`wallheat.loss`), held over the step as the heat release is."""
    (_, v0, _), _ = burn.pistons
    _, cv = mixture(params.thermo, burn.masses0, state.temp, jnp)
    p0 = cylinder_pressure(params.thermo, state, v0)
    return settle(wallheat.loss(params.wall, p0, state.temp, v0, state.omega, burn.sealed[0], state.wall_ref,
                                state.mass * cv, params.dt_s))


def cylinder_gas(params: PlantParams, state: PlantState, act, fs: Fuel, burn: Burn, wall, gate,
                 settle) -> Cylinders:
    """3. The cylinders over the step between the receivers' boundary: the first law with
    the composition, every flow carrying its upstream's (`cylinders.advance`,
    `cylinders.species_step`), the heat released less the heat to the walls, and the
    envelope's worst ratio (`envelope.ratio`)."""
    dt = params.dt_s
    (x0, v0, g0), (x1, v1, g1) = burn.pistons
    burn_kg, injected, masses0 = burn.kg, burn.injected, burn.masses0
    p_scav, t_scav, p_exh, t_exh, tc_rpm = state_boundary(params, state)
    th = params.thermo
    masses_b = combustion.converted(params, masses0, injected, burn_kg)
    y0 = tuple(m / (state.mass + injected) for m in masses_b)
    r_mix = sum(y * th.r[i] for i, y in enumerate(y0))
    charge = Charge(y=y0, r=r_mix, inject=injected / dt, burn=((burn_kg.main + burn_kg.pilot) / dt, burn_kg.gas / dt))
    sa_cda = params.sa_cda * act.sa_open
    # the cover's safety valve lifts with the pressure at the step's start
    sv_cda = safety_valve_area(params, state, v0)
    res = reservoirs(params, state.exh_comp, p_scav, t_scav, p_exh, t_exh,
                     (fs.gas_p, fs.quality) if params.gas is not None else None)

    def areas(x, lift, gav):
        cols = (port_area(params, x), valve_area(params, lift), sa_cda, sv_cda)
        return cols + (params.gas.cda * gav,) if params.gas is not None else cols

    heat = burn.heat_w - wall
    b0 = Boundary(v0, params.piston_area * g0 * state.omega, areas(x0, act.lift0, act.gav0), heat)
    b1 = Boundary(v1, params.piston_area * g1 * state.omega, areas(x1, act.lift1, act.gav1), heat)
    # the start-air, safety and gas admission valves are shut in most steps of most runs:
    # where they are in every scenario, the cylinders skip their (zero) flows (`rates`)
    shut = ~gate.any((sa_cda > 0.0) | (sv_cda > 0.0) | (act.gav0 > 0.0) | (act.gav1 > 0.0))
    valves = lambda terms, zeros: lax.cond(shut, lambda: zeros, terms)
    mass1, temp1, p0, p1, flows, h_flow, work, h_flows = settle(advance(params, state.mass, state.temp, charge, b0,
                                                                        b1, res, valves))
    (burned1, diesel1, gas1), mass_err = species_step(params, mass1, masses_b, charge, flows, res)
    out_exh = (jnp.maximum(-flows[1], 0.0) + jnp.maximum(-flows[3], 0.0)) * dt
    exh_comp = receiver_mix(params, state.exh_comp, p_exh, t_exh, out_exh, y0)
    masses1 = (mass1 - burned1 - diesel1 - gas1, burned1, diesel1, gas1)
    worst = envelope.ratio(params, masses0, state.temp, masses1, temp1, p1, burn.heat_w * dt, wall * dt, h_flow * dt,
                           work * dt, injected, mass_err)
    admitted = flows[4] * fs.quality * dt if params.gas is not None else jnp.zeros_like(fs.main_kg)
    return Cylinders(p_scav, p_exh, tc_rpm, res, y0, mass1, temp1, p0, p1, flows, h_flow, work,
                     (burned1, diesel1, gas1), exh_comp, masses1, worst, admitted, h_flows)


def air_path(params: PlantParams, state: PlantState, cyl: Cylinders):
    """3b. The air path over the step (`airpath.advance`): the receivers filled and emptied
    by the cylinders' flows of the step, the turbine, compressor, cooler and blowers.
    None where the engine reads the load tables."""
    if params.air is None:
        return None
    y_exh = cyl.res.y[1]            # the exhaust receiver's composition, as the cylinders saw it
    f, h = cyl.flows, cyl.h_flows
    port = (jnp.sum(f[0]), jnp.sum(h[0]))
    exhaust = (jnp.sum(f[1] + f[3]), jnp.sum(h[1] + h[3]))
    return airpath.advance(params, params.air, state.air, y_exh, port, exhaust, params.dt_s)[0]


def crank_motion(params: PlantParams, state: PlantState, inputs: PlantInputs, act, burn: Burn, cyl: Cylinders,
                 dphi) -> Crank:
    """4. Mechanics: the paper's induced torque averaged over the step's two ends, friction,
    propeller and inertia (`mechanics.advance_speed`), the angle wrapped to one revolution,
    and the receivers' lagged load."""
    (_, _, g0), (_, _, g1) = burn.pistons
    m_ind = 0.5 * (induced_torque(params, cyl.p0, cyl.p_scav, g0) + induced_torque(params, cyl.p1, cyl.p_scav, g1))
    omega1 = advance_speed(params, state.omega, m_ind, inputs, act.load_mult)
    crank = state.crank + dphi
    fwd, back = crank >= TWO_PI, crank < 0.0
    crank = jnp.where(fwd, crank - TWO_PI, jnp.where(back, crank + TWO_PI, crank))
    rev = state.rev + fwd.astype(state.rev.dtype) - back.astype(state.rev.dtype)
    load1 = lag_load(params, state.load, m_ind * state.omega)
    return Crank(omega1, crank, rev, load1)


def feedback_signals(params: PlantParams, scen: ScenarioParams, state: PlantState, inputs: PlantInputs, act,
                     cyl: Cylinders, gate):
    """5. Feedback: the raw values (channel order: feedback.LAYOUT), then dead time, lag and
    rate limit. Returns (the new ring, the channels' outputs)."""
    servo_alive = jnp.any(take(act.ccm_alive, params.servo_ccm))
    raw = jnp.concatenate([
        act.lift1 / params.ev_max_lift * 100.0, act.gav1 * 100.0, act.lube * params.lube_peak,
        jnp.stack([jnp.where(servo_alive, inputs.servo_p_set / BAR, params.servo_bar), cyl.p_scav / BAR,
                   cyl.p_exh / BAR, cyl.tc_rpm]),
        state.cycle.last_exh_t - 273.15])
    return feedback_step(params, scen, state.fb_ring, state.fb_out, state.step, raw, gate)


def sensor_readings(params: PlantParams, scen: ScenarioParams, state: PlantState, t, fs: Fuel, cyl: Cylinders,
                    crank: Crank, fb, gate):
    """6. The sensors read the signal bank (order: spec.SIGNALS_ENGINE, then
    SIGNALS_CYLINDER), with their faults. Returns (sensed, valid, held)."""
    f = {name: fb[sl] for name, sl in channel_slices(params.n_cyl).items()}
    bank = jnp.concatenate([
        jnp.stack([crank.omega1 * (30.0 / jnp.pi), crank.crank * (180.0 / jnp.pi), fs.rail_p / BAR, fs.pilot_p / BAR,
                   fs.gas_p / BAR]),
        f["scav"], f["exh_rec"], f["tc_speed"], f["servo_oil"],
        cyl.p1 / BAR, f["ev_pos"], f["gav_pos"], f["lube"], f["exh_temp"]])
    return with_fault_row(scen.table, state.fault_seg, gate,
                          lambda f: sense(params, scen, f, t, state.noise, bank, state.held),
                          sensor_columns(scen.table.layout))


def cycle_evaluation(params: PlantParams, state: PlantState, sensed, fs: Fuel, burn: Burn, wall, cyl: Cylinders,
                     crank: Crank, local0, dphi, settle):
    """7. Evaluation per cylinder and cycle (`evaluation.update_cycle`): from the sensed
    cylinder pressure pmax, its angle and IMEP; from the plant the fuel, heat, wall heat,
    trapped air and the balances."""
    dt = params.dt_s
    (_, v0, _), (_, v1, _) = burn.pistons
    burn_kg, flows = burn.kg, cyl.flows
    sealed0, sealed1 = burn.sealed
    p_meas = take(sensed, params.p_cyl_sensor) * BAR
    released = jnp.stack([burn_kg.main * params.lhvs[0], burn_kg.pilot * params.lhvs[1],
                          burn_kg.gas * params.lhvs[2]], axis=1)
    h_in = sum(jnp.maximum(f, 0.0) * h for f, h in zip(flows, cyl.res.h)) * dt
    return update_cycle(params, state.cycle, p_meas, v0, v1, local0, dphi,
                        jnp.stack([fs.main_kg, fs.pilot_kg, cyl.admitted], axis=1), released,
                        jnp.maximum(-flows[1], 0.0) * dt, state.temp, local1=crank.crank - params.tdc_angle,
                        burned=burn_kg.main + burn_kg.pilot + burn_kg.gas,
                        air=jnp.where(sealed1 & ~sealed0, cyl.masses1[0], -1.0),
                        e_in=burn.heat_w * dt + h_in, e_out=cyl.work * dt + h_in - cyl.h_flow * dt + wall * dt,
                        wall=wall * dt,
                        m_flow=sum(flows) * dt + burn.injected, mass1=cyl.mass1, step1=state.step + 1, settle=settle)
