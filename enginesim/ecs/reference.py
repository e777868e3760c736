"""The reference ECS (first part): start sequence, speed governor with limiters, rail
pressure control hosted on one CCM with a backup, fuel command to injection duration through the injector map at the
measured rail pressure, injection timing with per-cylinder offsets, overspeed and
lost-pickup shutdowns, sensor redundancy for speed and rail pressure.

Written per scenario in pure JAX and vmapped over the batch, so it can be fused into the
plant scan. Cylinder balancing is in `balancing.py`. Not yet here (see issue 4): cylinder cut-out and
alarms on CCM loss, diesel/gas transfer, start retry, alarms and events.
"""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..plant import fuel
from ..plant.inputs import PlantInputs, nominal_inputs
from ..plant.params import BAR, DEG, PlantParams
from ..spec import EngineSpec
from .balancing import balance
from .governor import governor, torque_limit
from .rail import rail_owner, rail_pi, rail_setpoint_bar
from .sensing import pick

UNKNOWN, STOPPED, AIR, FIRING, RUNNING, SHUTDOWN = -1, 0, 1, 2, 3, 4
MODE_NAMES = {UNKNOWN: "unknown", STOPPED: "stopped", AIR: "starting_air", FIRING: "firing",
              RUNNING: "running", SHUTDOWN: "shutdown"}


@pytree_dataclass
class ECSParams:
    """Settings of the reference ECS for one engine (estimates for the class)."""
    rated_rpm: jnp.ndarray
    rated_fuel_kg: jnp.ndarray
    firing_rpm: jnp.ndarray          # fuel released above this speed on air
    air_cut_rpm: jnp.ndarray         # start air cut, governor takes over
    min_inject_bar: jnp.ndarray      # no injection below this rail pressure
    overspeed_rpm: jnp.ndarray       # fuel cut (shutdown)
    start_fuel_limit: jnp.ndarray    # fraction of rated fuel while starting
    gov_kp: jnp.ndarray
    gov_ki: jnp.ndarray
    rail_kp: jnp.ndarray
    rail_ki: jnp.ndarray
    rail_host: jnp.ndarray           # CCM (0-based) hosting the rail pressure controller
    rail_backup: jnp.ndarray         # its backup
    takeover_s: jnp.ndarray          # detection delay before the backup takes over
    speed_idx: jnp.ndarray           # (2,) sensor indices of the speed pickups
    rail_idx: jnp.ndarray            # (2,) rail pressure sensors
    template: PlantInputs            # the engine file's nominal command frame


@pytree_dataclass
class ECSState:
    mode: jnp.ndarray                # int32, see MODE_NAMES
    t_mode: jnp.ndarray              # s in the current mode
    setpoint_rpm: jnp.ndarray        # NaN until known
    start: jnp.ndarray               # latched remote commands (NaN = never received)
    stop: jnp.ndarray
    soi_offsets: jnp.ndarray         # (C,) deg, manual (remote control)
    balancing: jnp.ndarray           # latched balancing on/off command
    soi_balance: jnp.ndarray         # (C,) deg, learnt by cylinder balancing
    cycles_seen: jnp.ndarray         # int32, last revolution the balancing used
    gov_integ: jnp.ndarray
    rail_integ: jnp.ndarray
    rail_owner: jnp.ndarray          # int32: 0 host CCM, 1 backup CCM
    rail_host_dead_s: jnp.ndarray
    fcv_pct: jnp.ndarray             # last FCV command, held while no controller runs
    fuel_cmd: jnp.ndarray            # fraction of rated fuel per cycle
    speed_rpm: jnp.ndarray           # the ECS's speed measurement
    rail_set_bar: jnp.ndarray


def _sensor_indices(spec: EngineSpec, signal: str) -> np.ndarray:
    names = spec.sensor_names
    idx = [names.index(s.name) for s, i in spec.sensor_channels() if s.signal == signal and i is None]
    if not idx:
        raise ValueError(f"the reference ECS needs a {signal} sensor in engine {spec.name}")
    return np.asarray((idx * 2)[:2], np.int32)


class ReferenceECS:
    """The reference ECS as a Controller: `init(engine, batch)`, `step(state, sensors, t_s)`
    with a leading batch axis; `period_s` is the ECS period the step integrates over."""

    def __init__(self, spec: EngineSpec, params: PlantParams, period_s: float = 0.01):
        self.spec, self.plant_params, self.period_s = spec, params, period_s
        dt = params.dt_s.dtype
        f = lambda v: jnp.asarray(v, dt)
        rated = spec.engine.rated_speed_rpm
        self.params = ECSParams(
            rated_rpm=f(rated), rated_fuel_kg=f(spec.rated_fuel_kg_per_cycle),
            firing_rpm=f(0.10 * rated), air_cut_rpm=f(0.22 * rated), min_inject_bar=f(300.0), overspeed_rpm=f(1.15 * rated),
            start_fuel_limit=f(0.45), gov_kp=f(4.0), gov_ki=f(1.0), rail_kp=f(0.3), rail_ki=f(1.5),
            rail_host=jnp.asarray(spec.ccm.fuel_pressure_control_ccm[0] - 1, jnp.int32),
            rail_backup=jnp.asarray(spec.ccm.fuel_pressure_control_ccm[-1] - 1, jnp.int32),
            takeover_s=f(0.5),
            speed_idx=jnp.asarray(_sensor_indices(spec, "speed_rpm")),
            rail_idx=jnp.asarray(_sensor_indices(spec, "rail_p_bar")),
            template=nominal_inputs(spec, dtype=dt))

    # Equal settings hash equal, so repeated simulate() calls reuse the compiled program
    # (the controller is a static argument of the fused chunk).
    def _key(self):
        p = self.plant_params
        return (self.spec.digest(), float(p.dt_s), str(p.dt_s.dtype), self.period_s)

    def __eq__(self, other):
        return isinstance(other, ReferenceECS) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def init(self, engine, batch_size: int) -> ECSState:
        dt = self.plant_params.dt_s.dtype
        z = jnp.zeros((batch_size,), dt)
        nan = jnp.full((batch_size,), jnp.nan, dt)
        return ECSState(mode=jnp.full((batch_size,), UNKNOWN, jnp.int32), t_mode=z, setpoint_rpm=nan,
                        start=nan, stop=nan, soi_offsets=jnp.zeros((batch_size, self.spec.n_cyl), dt),
                        balancing=nan, soi_balance=jnp.zeros((batch_size, self.spec.n_cyl), dt),
                        cycles_seen=jnp.zeros((batch_size,), jnp.int32),
                        gov_integ=z, rail_integ=z + 30.0, rail_owner=jnp.zeros((batch_size,), jnp.int32),
                        rail_host_dead_s=z, fcv_pct=z, fuel_cmd=z, speed_rpm=z, rail_set_bar=z + 600.0)

    alarm_names = ()
    mode_names = MODE_NAMES

    def status(self, state):
        return {"mode": state.mode, "fuel_cmd_pct": 100.0 * state.fuel_cmd}

    def step(self, state: ECSState, sensors: dict, t_s):
        return _batched_step(self.plant_params, self.params, self.period_s, state, sensors)


@partial(jax.jit, static_argnames=("period",))
def _batched_step(pp, ep, period, state, sensors):
    """Jitted, so host mode's call on NumPy arrays is one dispatch (inlined when fused)."""
    return jax.vmap(lambda s, x: _step(pp, ep, period, s, x))(state, sensors)


def _latest(new, old):
    return jnp.where(jnp.isnan(new), old, new)


def _step(pp: PlantParams, ep: ECSParams, period, s: ECSState, x: dict):
    """One ECS period for one scenario. x: sensors dict (values, valid, rcs_*, bus_ok)."""
    # remote control: latch what arrives while the bus is up
    bus = x["bus_ok"] > 0.5
    keep = lambda new, old: jnp.where(bus, _latest(new, old), old)
    setpoint = keep(x["rcs_speed_setpoint_rpm"], s.setpoint_rpm)
    start, stop = keep(x["rcs_start"], s.start), keep(x["rcs_stop"], s.stop)
    balancing = keep(x["rcs_balancing"], s.balancing)
    soi_off = jnp.where(bus & ~jnp.isnan(x["rcs_soi_offsets_deg"]), x["rcs_soi_offsets_deg"], s.soi_offsets)

    speed, speed_ok, _ = pick(x["values"], x["valid"], ep.speed_idx)
    rail_bar, rail_ok, _ = pick(x["values"], x["valid"], ep.rail_idx)
    setpoint = jnp.where(jnp.isnan(setpoint) & (s.mode == UNKNOWN) & (speed > ep.air_cut_rpm), speed, setpoint)
    start_req = (start > 0.5) & ~(stop > 0.5)

    # sequence
    m = s.mode
    m = jnp.where(m == UNKNOWN, jnp.where(speed > ep.air_cut_rpm, RUNNING, STOPPED), m)
    m = jnp.where((m == STOPPED) & start_req, AIR, m)
    m = jnp.where((m == AIR) & (speed > ep.firing_rpm) & (rail_bar > ep.min_inject_bar), FIRING, m)
    m = jnp.where((m == FIRING) & (speed > ep.air_cut_rpm), RUNNING, m)
    m = jnp.where(((m == AIR) | (m == FIRING) | (m == RUNNING)) & (stop > 0.5), STOPPED, m)
    trip = (speed > ep.overspeed_rpm) | (~speed_ok & (m != STOPPED))
    m = jnp.where(trip, SHUTDOWN, m)
    m = jnp.where((m == SHUTDOWN) & (stop > 0.5) & ~trip, STOPPED, m)
    t_mode = jnp.where(m == s.mode, s.t_mode + period, 0.0)

    # governor; a warm start begins from the propeller-law fuel at that speed
    rel = speed / ep.rated_rpm
    integ = jnp.where(s.mode == UNKNOWN, jnp.clip(rel * rel, 0.0, 1.0), s.gov_integ)
    fueling = (m == FIRING) | (m == RUNNING)
    limit = jnp.where(m == FIRING, ep.start_fuel_limit, jnp.minimum(torque_limit(rel), 1.1))
    sp_rel = jnp.nan_to_num(setpoint, nan=0.0) / ep.rated_rpm
    fuel_cmd, integ = governor(integ, rel, sp_rel, limit, ep.gov_kp, ep.gov_ki, period)
    fuel_cmd = jnp.where(fueling, fuel_cmd, 0.0)
    integ = jnp.where(fueling, integ, jnp.where(m == AIR, 0.5 * ep.start_fuel_limit, integ))

    # rail pressure
    rail_set = rail_setpoint_bar(fuel_cmd)
    # hosted on one CCM with a backup (the paper's CCM 2 case): while neither runs it, the
    # FCV command stays where it was; the backup starts from the held value (bumpless)
    alive = x["ccm_alive"]
    owner, dead_s, running = rail_owner(s.rail_owner, s.rail_host_dead_s, alive[ep.rail_host],
                                        alive[ep.rail_backup], period, ep.takeover_s)
    integ0 = jnp.where(owner != s.rail_owner, s.fcv_pct - ep.rail_kp * (rail_set - rail_bar), s.rail_integ)
    fcv_new, integ_new = rail_pi(integ0, rail_bar, rail_set, ep.rail_kp, ep.rail_ki, period)
    fcv = jnp.where(running, fcv_new, s.fcv_pct)
    rail_integ = jnp.where(running, integ_new, s.rail_integ)

    # injection: fuel command -> duration through the map at the measured rail pressure
    n_inj = pp.n_inj
    t_pts, v_pts = fuel.map_points(pp.inj, rail_bar * BAR)
    vol = fuel_cmd * ep.rated_fuel_kg / pp.rail.density / n_inj
    dur = jnp.where(rail_ok, fuel.duration_for(t_pts, v_pts, vol), 0.0)
    # cylinder balancing on the signal processor's per-revolution firing pressures
    soi_bal, seen = balance(s.soi_balance, s.cycles_seen, x["pmax_bar"], x["cycles"],
                            (balancing > 0.5) & (m == RUNNING))
    tpl = ep.template
    commands = dataclasses.replace(
        tpl,
        inj_dur=jnp.full_like(tpl.inj_dur, dur),
        inj_soi=tpl.inj_soi + (soi_off + soi_bal)[:, None] * DEG,
        sa_enable=jnp.full_like(tpl.sa_enable, jnp.where((m == AIR) | (m == FIRING), 1.0, 0.0)),
        fcv_pct=jnp.full_like(tpl.fcv_pct, fcv))
    state = ECSState(mode=m, t_mode=t_mode, setpoint_rpm=setpoint, start=start, stop=stop,
                     soi_offsets=soi_off, balancing=balancing, soi_balance=soi_bal, cycles_seen=seen,
                     gov_integ=integ, rail_integ=rail_integ, rail_owner=owner,
                     rail_host_dead_s=dead_s, fcv_pct=fcv, fuel_cmd=fuel_cmd,
                     speed_rpm=speed, rail_set_bar=rail_set)
    return state, commands
