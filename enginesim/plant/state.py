"""PlantState: everything the plant integrates, one pytree per scenario."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from .airpath import AirState
from .combustion import WiebeState, wiebe_resume
from .feedback import channel_groups
from .fuel import IDLE
from .gas import P_AMBIENT
from .kinematics import piston
from .params import RPM, PlantParams
from .receivers import boundary
from .thermo import charge_gas_constant
from .warmstart import host_thermo, remembered_charge, steady_fuel, steady_load
from .wallheat import reference
from ..jaxmode import entry

N_SOURCES = 3   # heat sources: main diesel, pilot diesel, gas


@pytree_dataclass
class CycleEval:
    """Per cylinder and cycle (BDC to BDC of that cylinder), from the sensed cylinder
    pressure as the ECS's signal processor sees it. Shapes (C,), (C, 3) per heat source
    (main, pilot, gas). Running accumulators, and the `last_*` values of the last completed
    cycle, held until the next completes."""
    p_prev: jnp.ndarray        # Pa, sensed pressure at the previous step
    work: jnp.ndarray          # J, integral of p dV
    pmax: jnp.ndarray          # Pa
    pmax_angle: jnp.ndarray    # rad after the cylinder's TDC, in (-pi, pi]
    fuel: jnp.ndarray          # (C, 3) kg injected (gas: admitted)
    heat: jnp.ndarray          # (C, 3) J released
    burned: jnp.ndarray        # kg of fuel burned
    air: jnp.ndarray           # kg of fresh air in the cylinder when it last closed
    e_in: jnp.ndarray          # J, heat released + enthalpy in
    e_out: jnp.ndarray         # J, work (true p dV) + enthalpy out + heat to the walls
    wall: jnp.ndarray          # J, heat to the walls (`wallheat`)
    m_flow: jnp.ndarray        # kg, net inflow through every restriction + fuel injected
    m_start: jnp.ndarray       # kg in the cylinder at the cycle's start
    exh_mt: jnp.ndarray        # kg K, exhaust-valve outflow x temperature
    exh_m: jnp.ndarray         # kg through the exhaust valve
    last_imep: jnp.ndarray
    last_pmax: jnp.ndarray
    last_pmax_angle: jnp.ndarray
    last_fuel: jnp.ndarray     # (C, 3)
    last_heat: jnp.ndarray     # (C, 3)
    last_burned: jnp.ndarray
    last_air: jnp.ndarray
    last_e_in: jnp.ndarray
    last_e_out: jnp.ndarray
    last_wall: jnp.ndarray
    last_mass_err: jnp.ndarray # the cycle's mass balance: (end - start - m_flow) / start
    last_exh_t: jnp.ndarray    # K, mass-mean temperature of the exhaust gas
    cycles: jnp.ndarray        # int32, completed cycles; -1 until the first BDC
    last_step: jnp.ndarray     # int32, the step count where the last completed cycle ended


@pytree_dataclass
class PlantState:
    """Shapes: scalars unless noted. C cylinders, I/Q injectors, N_fb feedback channels,
    S sensors, N_act actuator channels, D the dead-time ring.

    Time is the integer `step` (t = step * dt) and the crank angle is kept in [0, 2 pi) with
    the revolution count apart, so float32 keeps its resolution over a 600 s horizon.
    """
    step: jnp.ndarray          # int32
    rev: jnp.ndarray           # int32, completed revolutions
    crank: jnp.ndarray         # rad in [0, 2 pi), cylinder 1 TDC at 0
    omega: jnp.ndarray         # rad/s
    mass: jnp.ndarray          # (C,) kg of gas in each cylinder
    temp: jnp.ndarray          # (C,) K
    burned: jnp.ndarray        # (C,) kg of it burned gas (fresh air: mass - burned - diesel - fuel_gas)
    diesel: jnp.ndarray        # (C,) kg of it unburnt diesel
    fuel_gas: jnp.ndarray      # (C,) kg of it unburnt fuel gas (ignited or not)
    exh_comp: jnp.ndarray      # (3,) mass fractions of burned gas, diesel and fuel gas in the exhaust receiver
    envelope: jnp.ndarray      # (4,) the worst of the envelope's ratios so far (health: all <= 1), `envelope.ratio`
    ev_lift: jnp.ndarray       # (C,) m
    heat_rate: jnp.ndarray     # (C, 3) W, PT1 states of the heat release law per source (the demand)
    wiebe: WiebeState | None   # the diesel's Wiebe burns (combustion.WiebeState); None: the paper's law
    heat_w: jnp.ndarray        # (C,) W, heat released in the last step (what burned of the demand)
    wall_ref: jnp.ndarray      # (C, 2) the wall heat's reference where each cylinder last sealed (`wallheat.reference`)
    load: jnp.ndarray          # lagged indicated power / rated power
    air: AirState | None       # the dynamic air path's receivers and rotor; None: the load tables
    rail_p: jnp.ndarray        # Pa, main rail
    pilot_p: jnp.ndarray       # Pa, pilot rail (feed pressure on diesel engines)
    relief: jnp.ndarray        # (2,) relief flow of main and pilot rail, m3/s (> 0: open)
    inj_elapsed: jnp.ndarray   # (C, I) s of command time into the running pulse
    pil_elapsed: jnp.ndarray   # (C, Q)
    gas_p: jnp.ndarray         # Pa, GVU outlet
    gas_quality: jnp.ndarray   # 1 fuel gas, 0 inert purge gas
    gav_pos: jnp.ndarray       # (C,) 0..1
    gas_burn_total: jnp.ndarray  # (C,) kg: the gas burn's shape (gas.burn_demand)
    gas_burn_left: jnp.ndarray
    gas_burn_start: jnp.ndarray  # (C,) rad, local angle at ignition
    fb_ring: jnp.ndarray       # (D, N_fb) raw feedback values, for the dead times
    fb_out: jnp.ndarray        # (N_fb,) feedback signals after lag and rate limit
    sensed: jnp.ndarray        # (S,) what the ECS reads, engineering units
    valid: jnp.ndarray         # (S,) 1.0 = reading inside the 4-20 mA band
    held: jnp.ndarray          # (S,) last reading before a stuck fault
    noise: jnp.ndarray         # (S,) this step's standard normal sensor noise (step.prime)
    fault_seg: jnp.ndarray     # int32, this step's segment of the fault table (step.prime)
    diag: jnp.ndarray          # (N_act,) actuator diagnostics: 0 ok, 1 open, 2 short circuit
    cycle: CycleEval


@entry
def init_state(params: PlantParams, *, crank_deg: float = 0.0, speed_rpm: float = 0.0,
               gas: bool = False, load_scale: float = 1.0) -> PlantState:
    """Cylinders filled with scavenge air at the receiver state for the starting load; rails
    at their feed pressure from standstill, at their nominal pressure when running.
    A running start (speed_rpm > 0) is the steady running on the propeller law at that
    speed, scaled by `load_scale` (`warmstart`): the receivers at that point's indicated
    load, the sealed cylinders with the charge of its steady cycle where they stand. `gas`
    starts with the GVU at its nominal pressure and fuel gas in the line."""
    return init_states(params, [(crank_deg, speed_rpm, load_scale)], gas=gas)[0]


@entry
def init_states(params: PlantParams, initials, *, gas: bool = False) -> list[PlantState]:
    """`init_state` of each (crank_deg, speed_rpm, load_scale) in `initials`, the running
    starts' sealed charges computed together (one pass for any number of them)."""
    dt = params.dt_s.dtype
    points = []
    for crank_deg, speed_rpm, load_scale in initials:
        running = speed_rpm > 0
        load = np.asarray(steady_load(params, speed_rpm * RPM, load_scale) if running else 0.0, dt)
        crank = np.asarray(math.radians(crank_deg % 360.0), dt)
        fuel = steady_fuel(params, speed_rpm * RPM, load_scale) if running else 0.0
        points.append((crank, np.asarray(speed_rpm * RPM, dt), load, _boundary(params, load), fuel))
    run = [i for i, (_, speed_rpm, _) in enumerate(initials) if speed_rpm > 0]
    charges = {}
    if run:
        local = np.stack([np.asarray(jnp.mod(points[i][0] - params.tdc_angle, 2.0 * math.pi)) for i in run])
        p_trap = np.asarray([[float(points[i][3][0])] for i in run])
        t_trap = np.asarray([[float(points[i][3][1])] for i in run])
        charge = remembered_charge(params, local, p_trap, t_trap, np.asarray([[points[i][4]] for i in run]))
        # numpy: eager ops cost 0.1 ms each
        r = charge_gas_constant(host_thermo(params), charge[0], charge[2], charge[3], 0.0)
        charges = {i: tuple(x[j] for x in charge + (r,)) + (points[i][4],) for j, i in enumerate(run)}
    fixed = _fixed_leaves(params, gas)
    return [_init_state(params, crank, omega, load, bound, charges.get(i), fixed)
            for i, (crank, omega, load, bound, _) in enumerate(points)]


# one compiled dispatch per initial condition instead of an eager op each (~0.1 ms apiece):
# the same program for every condition, so a condition's bits do not depend on its batch
_boundary = jax.jit(boundary)


def _fixed_leaves(params: PlantParams, gas: bool) -> dict:
    """The leaves no initial condition changes, built once for all of them (an eager op
    costs about 0.1 ms; per condition these were most of a batch's set-up). Keyed by field,
    with "run"/"stand" variants where a running start differs."""
    dt = params.dt_s.dtype
    c = params.n_cyl
    n_fb = len(channel_groups(c))
    n_s = len(params.sensor_names)
    pr = params.pilot_rail
    zero_s = jnp.zeros((n_s,), dt)
    return dict(
        zeros=jnp.zeros((c,), dt), zeros3=jnp.zeros((c, N_SOURCES), dt), count=jnp.asarray(0, jnp.int32),
        wiebe=None if params.wiebe is None else WiebeState(*(jnp.zeros((c, 2), dt),) * 4),
        rail_run=jnp.asarray(params.rail.nominal_p, dt), rail_stand=jnp.asarray(params.rail.feed_p, dt),
        pilot_run=jnp.asarray(pr.nominal_p if pr is not None else 0.0, dt),
        pilot_stand=jnp.asarray(pr.feed_p if pr is not None else 0.0, dt),
        relief=jnp.zeros((2,), dt),
        inj_elapsed=jnp.full((c, params.n_inj), IDLE, dt), pil_elapsed=jnp.full((c, params.n_pilot), IDLE, dt),
        gas_p=jnp.asarray(params.gas.nominal_p if gas and params.gas is not None else P_AMBIENT, dt),
        gas_quality=jnp.asarray(1.0 if gas else 0.0, dt),
        exh_run=jnp.asarray([0.5, 0.0, 0.0], dt), exh_stand=jnp.asarray([0.0, 0.0, 0.0], dt),
        envelope=jnp.zeros((4,), dt), fb_ring=jnp.zeros((params.ring, n_fb), dt), fb_out=jnp.zeros((n_fb,), dt),
        sensed=zero_s, valid=jnp.ones((n_s,), dt), diag=jnp.zeros((params.n_act,), dt),
        cycles=jnp.full((c,), -1, jnp.int32), last_step=jnp.zeros((c,), jnp.int32))


def _init_state(params: PlantParams, crank, omega, load, bound, charge, k: dict) -> PlantState:
    """One initial state; charge: the sealed cylinders' `warmstart.sealed_charge` of a
    running start, the charge's gas constant and the cycle's fuel per cylinder, or None;
    k: `_fixed_leaves`."""
    dt = params.dt_s.dtype
    running = charge is not None
    sealed = None if not running else tuple(np.asarray(x, dt) for x in charge[:5])
    v = _condition_leaves(params, crank, bound, sealed)
    wiebe = k["wiebe"]
    if running and params.wiebe is not None:
        # the Wiebe burn, at the angle where it has released the rest of the sealed charge's fuel
        rest = np.where(np.asarray(v["shut"]), np.asarray(charge[3], np.float64), 0.0)
        w = wiebe_resume(params.wiebe, np.full(rest.shape, charge[5]), rest, float(omega))
        wiebe = WiebeState(*(jnp.stack([jnp.asarray(x, dt), k["zeros"]], axis=1) for x in w))
    zeros, zeros3 = k["zeros"], k["zeros3"]
    mode = "run" if running else "stand"
    mass = v["mass"]
    return PlantState(
        step=k["count"], rev=k["count"], crank=jnp.asarray(crank), omega=jnp.asarray(omega),
        mass=mass, temp=v["temp"], ev_lift=zeros, heat_rate=v["heat_rate"], wiebe=wiebe, heat_w=zeros,
        wall_ref=v["wall_ref"], load=jnp.asarray(load), air=_air_state(params, bound, running),
        rail_p=k["rail_" + mode], pilot_p=k["pilot_" + mode], relief=k["relief"],
        inj_elapsed=k["inj_elapsed"], pil_elapsed=k["pil_elapsed"], gas_p=k["gas_p"], gas_quality=k["gas_quality"],
        gav_pos=zeros, burned=v["burned"], diesel=v["diesel"], fuel_gas=zeros, exh_comp=k["exh_" + mode],
        envelope=k["envelope"], gas_burn_total=zeros, gas_burn_left=zeros, gas_burn_start=zeros,
        fb_ring=k["fb_ring"], fb_out=k["fb_out"], sensed=k["sensed"], valid=k["valid"], held=k["sensed"],
        noise=k["sensed"], fault_seg=k["count"], diag=k["diag"],
        cycle=CycleEval(p_prev=v["p_prev"],
                        work=zeros, pmax=zeros, pmax_angle=zeros,
                        fuel=zeros3, heat=zeros3, burned=zeros, air=v["air"], e_in=zeros, e_out=zeros,
                        m_flow=zeros, m_start=mass, wall=zeros,
                        exh_mt=zeros, exh_m=zeros, last_imep=zeros,
                        last_pmax=zeros, last_pmax_angle=zeros, last_fuel=zeros3, last_heat=zeros3,
                        last_burned=zeros, last_air=zeros, last_e_in=zeros, last_e_out=zeros, last_wall=zeros,
                        last_mass_err=zeros, last_exh_t=v["last_exh_t"], cycles=k["cycles"],
                        last_step=k["last_step"]),
    )


def _air_state(params: PlantParams, bound, running: bool) -> AirState | None:
    """The air path's first state: a running start's from the load tables at its steady
    point (`bound`, the receivers' `boundary` there), a standing engine's at ambient with
    the rotor at rest; None without an air path."""
    ap = params.air
    if ap is None:
        return None
    dt = params.dt_s.dtype
    if running:
        p_s, t_s, p_e, t_e, tc_rpm = (np.asarray(x, dt) for x in bound)
        w = np.asarray(tc_rpm * RPM, dt)
    else:
        p_s = p_e = np.asarray(ap.p_amb, dt)
        t_s = t_e = np.asarray(ap.t_amb, dt)
        w = np.asarray(0.0, dt)
    on = np.asarray(1.0 if p_s < np.asarray(ap.blower_off) else 0.0, dt)
    return AirState(*(jnp.asarray(x) for x in (p_s, t_s, p_e, t_e, w, on)))


@jax.jit
def _condition_leaves(params: PlantParams, crank, bound, sealed) -> dict:
    """The leaves of an initial state that its condition sets, as one compiled program
    (`_boundary`'s reason): crank (rad), bound the receivers' `boundary` there, sealed the
    sealed cylinders' (mass, temperature, burned, diesel, gas constant) of a running start
    in the state's dtype, or None (standstill)."""
    dt = params.dt_s.dtype
    c = params.n_cyl
    p_scav, t_scav, p_exh, t_exh, _ = bound
    local = jnp.mod(crank - params.tdc_angle, 2.0 * math.pi)
    _, vol, _ = piston(params, local)
    mass = p_scav * vol / (params.gas_r * t_scav)
    temp = jnp.full((c,), t_scav, dt)
    zeros = jnp.zeros((c,), dt)
    burned = zeros
    diesel = zeros
    heat_rate = jnp.zeros((c, N_SOURCES), dt)
    shut = jnp.zeros((c,), bool)
    if sealed is not None:
        # the cylinders between exhaust valve closing and opening hold their steady cycle's
        # charge: filled at the receiver state where they stand, the cylinders in compression
        # would reach too little temperature to ignite, and those past their injection
        # would give no work in the first revolution (a speed dip of about 1 %)
        _, v_trap, _ = piston(params, params.trap_angle)
        shut = (local >= params.trap_angle) | (local < params.ev_open_angle)
        m_s, t_s, b_s, d_s, r_s = sealed
        mass = jnp.where(shut, m_s, mass)
        temp = jnp.where(shut, t_s, temp)
        burned = jnp.where(shut, b_s, burned)
        # the fuel still to burn, with the main heat release's PT1 state that releases it
        # all: its sum over the decaying steps is h0 dt (2 - alpha) / (2 alpha)
        diesel = jnp.where(shut, d_s, 0.0)
        a = params.hr_alpha[0]
        heat_rate = heat_rate.at[:, 0].set(diesel * params.lhvs[0] * 2.0 * a / ((2.0 - a) * params.dt_s))
        v_ref = jnp.where(shut, v_trap, vol)
        r = jnp.where(shut, r_s, params.gas_r)
    else:
        v_ref = vol
        r = params.gas_r
    # the wall heat's motored pressure: from the air as filled, or as trapped at closing
    wall_ref = reference(params.wall, p_scav, v_ref, t_scav)
    return dict(mass=mass, temp=temp, burned=burned, diesel=diesel, heat_rate=heat_rate, wall_ref=wall_ref,
                shut=shut, p_prev=mass * r * temp / vol, air=mass - burned - diesel,
                last_exh_t=jnp.full((c,), t_exh, dt))
