"""The reference ECS: start sequence with failure detection and retry, speed governor with
limiters and slowdown, rail pressure control hosted on one CCM with a backup, fuel command
to injection duration through the injector map at the measured rail pressure, injection
and exhaust valve timing from load with per-cylinder offsets, cylinder balancing, CCM
dropout handling (cut-out, slowdown), overspeed and lost-pickup shutdowns, sensor
redundancy, diesel/gas transfer on dual-fuel engines, and a named alarm vector.

Written per scenario in pure JAX and vmapped over the batch, so it can be fused into the
plant scan; each piece is its own small function in this package. `status(state)` gives
the mode, alarms, fuel mode and gas share for a recorder to turn into events.

Decisions (all settings are estimates for the class; `ECSSettings` can change them):
- alarms are levels: sensor disagreement after a debounce, sensor loss, CCM loss and the
  cut-out of its cylinders while the module is silent (after the detection delay), the
  rail take-over while the backup runs the controller, the slowdown while requested;
  overspeed and pickup-loss shutdowns latch until the shutdown is reset by a stop order;
  start_retry from the first failed attempt to the end of the start; start_failed from
  the last failed attempt until a new start order; gas_trip from the trip until the
  operator orders diesel (the acknowledgement).
- two speed pickups that disagree beyond the tolerance: the one the crank-angle pickups'
  speed (their angle's rate over the period) agrees with governs; where neither does,
  their mean (the disagreement alarm is raised either way).
- the governor and the torque limiter act on the speed an ECS measures: the mean over the
  last firing interval (360 deg / cylinders) from the crank-angle pickups, in a window
  that slides with each ECS period, so the fuel does not follow the firing ripple;
  `ECSSettings.speed_window_deg` widens it (360: a revolution, which also filters the
  once-per-revolution dip after a cut-out, but lags too much for the low-speed start:
  docs/controllers.md). Where that mean is not known (both crank-angle pickups failed
  within the window, or it took longer than at the air-cut speed, 22 % of rated: a start)
  or lies more than 10 % of rated speed from the speed pickups' reading (a stuck
  crank-angle pickup halves it), the pickups' reading of the period. Overspeed and the
  sequence use the pickups'.
- a new start order after a failed start: the start order is withdrawn (start false or
  stop) and given again; a trip back to diesel likewise needs diesel, then gas, ordered.
"""
from __future__ import annotations

import dataclasses
import math
from functools import partial
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..jaxmode import entry
from ..plant import fuel
from ..plant.inputs import PlantInputs, nominal_inputs
from ..plant.params import BAR, DEG, PlantParams
from ..spec import EngineSpec
from . import dualfuel, timing
from .alarms import alarm_names, latch
from .balancing import balance
from .ccm import ccm_watch, cut_out
from .governor import governor, slowdown_setpoint, torque_limit
from .rail import rail_owner, rail_pi, rail_setpoint_bar
from .sensing import angle_speed, interval_speed, pick, redundancy_alarms, vote
from .sequence import (AIR, FIRING, MODE_NAMES, RUNNING, SHUTDOWN, START_WAIT, STOPPED, UNKNOWN,
                       Sequence, StartLimits, advance_sequence, retrying)

__all__ = ["ECSParams", "ECSSettings", "ECSState", "MODE_NAMES", "ReferenceECS", "UNKNOWN", "STOPPED",
           "AIR", "FIRING", "RUNNING", "SHUTDOWN", "START_WAIT"]


@dataclass(frozen=True)
class ECSSettings:
    """What a test or campaign may change in the reference ECS (plain numbers, hashable).
    Every default is an estimate for the engine class, not a published value."""
    slowdown_frac: float = 0.65        # slowdown speed / rated speed
    detect_s: float = 0.5              # a silent CCM counts as lost after this
    rail_takeover_s: float | None = None   # the rail backup takes over after this (None:
                                           # detect_s; inf: never, the fuzzer's planted bug)
    speed_tol_frac: float = 0.02       # speed pickups disagree beyond this x rated speed
    rail_tol_bar: float = 30.0         # rail sensors (main and pilot) disagree beyond this
    disagree_s: float = 0.5            # ... for this long
    air_limit_s: float = 8.0           # on start air without reaching firing speed: failed
    fire_limit_s: float = 10.0         # fuel released without reaching the air-cut speed
    retry_wait_s: float = 5.0          # between start attempts, air and fuel cut
    max_attempts: int = 3
    transfer_s: float = 40.0           # diesel -> gas (and back) ramp time
    min_gas_load: float = 0.15         # gas below this fuel command (fraction of rated): no
    pilot_frac: float = 0.01           # pilot fuel / rated fuel, while gas is admitted
    gas_ready_margin_bar: float = 0.5  # transfer begins with the supply this close to its setpoint
    gas_trip_margin_bar: float = 1.0   # trip back to diesel with the supply this far below it
    pilot_min_frac: float = 0.5        # pilot rail usable above this x its nominal pressure
    max_gav_deg: float = 40.0          # longest gas valve window
    speed_window_deg: float = 0.0      # the governor's speed: the mean over this much crank
                                       # angle (0: one firing interval, 360 / cylinders)


@pytree_dataclass
class GasParams:
    """Dual-fuel settings (scalars, and sensor indices)."""
    rate: jnp.ndarray                # transfer ramp per second
    min_load: jnp.ndarray
    pilot_kg: jnp.ndarray            # per cylinder and cycle
    p_set_bar: jnp.ndarray           # GVU setpoint (the engine file's nominal)
    ready_bar: jnp.ndarray
    trip_bar: jnp.ndarray
    nominal_window_deg: jnp.ndarray  # the file's window: rated energy at the setpoint
    max_window_deg: jnp.ndarray
    pilot_set_bar: jnp.ndarray
    pilot_min_bar: jnp.ndarray
    pilot_kp: jnp.ndarray            # the pilot rail's PI (a small rail: faster than the main)
    pilot_ki: jnp.ndarray
    gas_idx: jnp.ndarray             # int32 sensor index of the supply pressure
    pilot_idx: jnp.ndarray           # (2,) pilot rail sensors


@pytree_dataclass
class ECSParams:
    """Settings of the reference ECS for one engine (estimates for the class)."""
    rated_rpm: jnp.ndarray
    rated_fuel_kg: jnp.ndarray
    start: StartLimits
    overspeed_rpm: jnp.ndarray       # fuel cut (shutdown)
    slowdown_rpm: jnp.ndarray
    start_fuel_limit: jnp.ndarray    # fraction of rated fuel while starting
    gov_kp: jnp.ndarray
    gov_ki: jnp.ndarray
    rail_kp: jnp.ndarray
    rail_ki: jnp.ndarray
    rail_host: jnp.ndarray           # CCM (0-based) hosting the rail pressure controller
    rail_backup: jnp.ndarray         # its backup
    takeover_s: jnp.ndarray          # detection delay of a silent CCM
    rail_takeover_s: jnp.ndarray     # ... before the rail backup takes over
    cylinder_ccm: jnp.ndarray        # (C,) 0-based module of each cylinder
    speed_idx: jnp.ndarray           # (2,) sensor indices of the speed pickups
    crank_idx: jnp.ndarray           # (2,) the crank-angle pickups (a third speed opinion)
    crank_vote: jnp.ndarray          # 1.0: the engine has crank-angle pickups (a float: host
                                     # mode packs the parameters by dtype)
    window_deg: jnp.ndarray          # the governor speed's window (ECSSettings.speed_window_deg)
    window_tol_rpm: jnp.ndarray      # ... used where within this of the speed pickups' reading
    rail_idx: jnp.ndarray            # (2,) rail pressure sensors
    speed_tol_rpm: jnp.ndarray
    rail_tol_bar: jnp.ndarray
    disagree_s: jnp.ndarray
    gas: GasParams | None            # dual-fuel engines only
    template: PlantInputs            # the engine file's nominal command frame


@pytree_dataclass
class ECSState:
    seq: Sequence                    # mode, time in mode, start attempts
    setpoint_rpm: jnp.ndarray        # NaN until known
    start: jnp.ndarray               # latched remote commands (NaN = never received)
    stop: jnp.ndarray
    fuel_mode_cmd: jnp.ndarray       # 0 diesel, 1 gas
    soi_offsets: jnp.ndarray         # (C,) deg, manual (remote control)
    balancing: jnp.ndarray           # latched balancing on/off command
    soi_balance: jnp.ndarray         # (C,) deg, learnt by cylinder balancing
    cycles_seen: jnp.ndarray         # int32, last revolution the balancing used
    gov_integ: jnp.ndarray
    rail_integ: jnp.ndarray
    rail_owner: jnp.ndarray          # int32: 0 host CCM, 1 backup CCM
    rail_host_dead_s: jnp.ndarray
    fcv_pct: jnp.ndarray             # last FCV command, held while no controller runs
    pilot_integ: jnp.ndarray
    ccm_dead_s: jnp.ndarray          # (K,) s since each module was last heard
    disagree_s: jnp.ndarray          # (3,) debounce timers: speed, rail, pilot rail
    transfer: jnp.ndarray            # diesel/gas ramp, 0 diesel .. 1 gas
    gas_blocked: jnp.ndarray         # bool: tripped back to diesel, until diesel is ordered
    fuel_mode: jnp.ndarray           # int32, dualfuel.FUEL_MODE_NAMES
    gas_share: jnp.ndarray           # fraction of the commanded energy that is gas
    tripped: jnp.ndarray             # (2,) bool, shutdown causes: overspeed, all pickups lost
    alarms: jnp.ndarray              # (A,) bool, ReferenceECS.alarm_names
    fuel_cmd: jnp.ndarray            # fraction of rated fuel per cycle
    speed_rpm: jnp.ndarray           # the ECS's speed measurement
    rail_set_bar: jnp.ndarray
    crank_deg: jnp.ndarray           # (2,) the crank-angle pickups' last readings
    crank_ok: jnp.ndarray            # (2,) bool: ... and whether they were valid
    interval_ring: jnp.ndarray       # (K,) deg turned in each of the last K periods, latest
                                     # first (NaN: no valid pickup): `sensing.interval_speed`


def window_deg(spec: EngineSpec, settings: ECSSettings) -> float:
    """The crank angle the governor's speed is the mean over (ECSSettings.speed_window_deg)."""
    return settings.speed_window_deg or 360.0 / spec.n_cyl


def interval_periods(spec: EngineSpec, settings: ECSSettings, period_s: float) -> int:
    """ECS periods the governor's speed looks back over: its window at the start's air-cut
    speed, 22 % of rated (estimate), and one more."""
    return int(math.ceil(window_deg(spec, settings) / (6.0 * 0.22 * spec.engine.rated_speed_rpm) / period_s)) + 1


def _sensor_indices(spec: EngineSpec, signal: str, required: bool = True) -> np.ndarray | None:
    names = spec.sensor_names
    idx = [names.index(s.name) for s, i in spec.sensor_channels() if s.signal == signal and i is None]
    if not idx:
        if not required:
            return None
        raise ValueError(f"the reference ECS needs a {signal} sensor in engine {spec.name}")
    return np.asarray((idx * 2)[:2], np.int32)


def _gas_params(spec: EngineSpec, st: ECSSettings, f) -> GasParams:
    ga, pil = spec.gas_admission, spec.pilot
    return GasParams(
        rate=f(1.0 / st.transfer_s), min_load=f(st.min_gas_load),
        pilot_kg=f(st.pilot_frac * spec.rated_fuel_kg_per_cycle), p_set_bar=f(ga.nominal_p_bar),
        ready_bar=f(ga.nominal_p_bar - st.gas_ready_margin_bar), trip_bar=f(ga.nominal_p_bar - st.gas_trip_margin_bar),
        nominal_window_deg=f(ga.close_deg - ga.open_deg), max_window_deg=f(st.max_gav_deg),
        pilot_set_bar=f(pil.rail.nominal_p_bar), pilot_min_bar=f(st.pilot_min_frac * pil.rail.nominal_p_bar),
        pilot_kp=f(0.5), pilot_ki=f(1.0),
        gas_idx=jnp.asarray(_sensor_indices(spec, "gas_p_bar")[0]),
        pilot_idx=jnp.asarray(_sensor_indices(spec, "pilot_rail_p_bar")))


class ReferenceECS:
    """The reference ECS as a Controller: `init(engine, batch)`, `step(state, sensors, t_s)`
    with a leading batch axis; `period_s` is the ECS period the step integrates over.
    `settings` (or keyword overrides of its fields) change the estimates."""

    mode_names = MODE_NAMES
    fuel_mode_names = dualfuel.FUEL_MODE_NAMES
    fusable = True                  # pure JAX: fused into the plant scan where the mode allows

    @entry
    def __init__(self, spec: EngineSpec, params: PlantParams, period_s: float = 0.01,
                 settings: ECSSettings | None = None, **overrides):
        self.spec, self.plant_params, self.period_s = spec, params, period_s
        self._cached_key = None
        st = self.settings = dataclasses.replace(settings or ECSSettings(), **overrides)
        self.alarm_names = alarm_names(spec)
        dt = params.dt_s.dtype
        f = lambda v: jnp.asarray(v, dt)
        rated = spec.engine.rated_speed_rpm
        crank = _sensor_indices(spec, "crank_deg", required=False)
        self.params = ECSParams(
            rated_rpm=f(rated), rated_fuel_kg=f(spec.rated_fuel_kg_per_cycle),
            start=StartLimits(firing_rpm=f(0.10 * rated), air_cut_rpm=f(0.22 * rated), min_inject_bar=f(300.0),
                              air_limit_s=f(st.air_limit_s), fire_limit_s=f(st.fire_limit_s),
                              retry_wait_s=f(st.retry_wait_s), max_attempts=jnp.asarray(st.max_attempts, jnp.int32)),
            overspeed_rpm=f(1.15 * rated), slowdown_rpm=f(st.slowdown_frac * rated),
            start_fuel_limit=f(0.45), gov_kp=f(4.0), gov_ki=f(1.0), rail_kp=f(0.3), rail_ki=f(1.5),
            rail_host=jnp.asarray(spec.ccm.fuel_pressure_control_ccm[0] - 1, jnp.int32),
            rail_backup=jnp.asarray(spec.ccm.fuel_pressure_control_ccm[-1] - 1, jnp.int32),
            takeover_s=f(st.detect_s),
            rail_takeover_s=f(st.detect_s if st.rail_takeover_s is None else st.rail_takeover_s),
            cylinder_ccm=jnp.asarray(np.asarray(spec.ccm.cylinder_ccm) - 1, jnp.int32),
            speed_idx=jnp.asarray(_sensor_indices(spec, "speed_rpm")),
            crank_idx=jnp.asarray(np.zeros(2, np.int32) if crank is None else crank),
            crank_vote=f(crank is not None), window_deg=f(window_deg(spec, st)),
            rail_idx=jnp.asarray(_sensor_indices(spec, "rail_p_bar")),
            # estimate: above the firing ripple the pickups read after a cut-out (9 rpm peak
            # to peak at 61 rpm), well below a stuck crank-angle pickup's halving of the speed
            window_tol_rpm=f(0.1 * rated),
            speed_tol_rpm=f(st.speed_tol_frac * rated), rail_tol_bar=f(st.rail_tol_bar),
            disagree_s=f(st.disagree_s),
            gas=_gas_params(spec, st, f) if spec.dual_fuel else None,
            template=nominal_inputs(spec, dtype=dt))

    # Equal settings hash equal, so repeated simulate() calls reuse the compiled program
    # (the controller is a static argument of the fused chunk and of host mode's call);
    # the key is made once: the engine's digest takes a millisecond, and host mode's
    # jitted call hashes its static arguments every ECS period.
    def _key(self):
        if self._cached_key is None:
            p = self.plant_params
            self._cached_key = (self.spec.digest(), float(p.dt_s), str(p.dt_s.dtype), self.period_s, self.settings)
        return self._cached_key

    def __eq__(self, other):
        return isinstance(other, ReferenceECS) and (self is other or self._key() == other._key())

    def __hash__(self):
        return hash(self._key())

    def init(self, engine, batch_size: int) -> ECSState:
        dt = self.plant_params.dt_s.dtype
        b = batch_size
        z = jnp.zeros((b,), dt)
        nan = jnp.full((b,), jnp.nan, dt)
        zi = jnp.zeros((b,), jnp.int32)
        no = jnp.zeros((b,), bool)
        c = self.spec.n_cyl
        seq = Sequence(mode=jnp.full((b,), UNKNOWN, jnp.int32), t_mode=z, attempts=zi, armed=~no, failed=no)
        return ECSState(seq=seq, setpoint_rpm=nan, start=nan, stop=nan, fuel_mode_cmd=nan,
                        soi_offsets=jnp.zeros((b, c), dt), balancing=nan, soi_balance=jnp.zeros((b, c), dt),
                        cycles_seen=zi, gov_integ=z, rail_integ=z + 30.0, rail_owner=zi, rail_host_dead_s=z,
                        fcv_pct=z, pilot_integ=z + 5.0, ccm_dead_s=jnp.zeros((b, self.spec.ccm.count), dt),
                        disagree_s=jnp.zeros((b, 3), dt), transfer=z, gas_blocked=no, fuel_mode=zi,
                        gas_share=z, tripped=jnp.zeros((b, 2), bool), alarms=jnp.zeros((b, len(self.alarm_names)), bool), fuel_cmd=z,
                        speed_rpm=z, rail_set_bar=z + 600.0, crank_deg=jnp.zeros((b, 2), dt),
                        crank_ok=jnp.zeros((b, 2), bool),
                        interval_ring=jnp.full((b, interval_periods(self.spec, self.settings, self.period_s)), jnp.nan, dt))

    def step(self, state: ECSState, sensors: dict, t_s):
        """One ECS period for the batch (traced in fused mode, one jitted call otherwise)."""
        return _batched_step(self.plant_params, self.params, self.period_s, state, sensors)

    def status(self, state: ECSState) -> dict:
        """Batched: mode (B,) int32 (`mode_names`), alarms (B, A) bool (`alarm_names`),
        fuel_mode (B,) int32 (`fuel_mode_names`), gas_share (B,) fraction of the commanded
        fuel energy that is gas, fuel_cmd_pct (B,) the governor's fuel command (% of rated)."""
        return {"mode": state.seq.mode, "alarms": state.alarms, "fuel_mode": state.fuel_mode,
                "gas_share": state.gas_share, "fuel_cmd_pct": 100.0 * state.fuel_cmd}


def reference_ecs(engine: EngineSpec, *, dt_s: float, ecs_period_s: float, dtype: str = "float32", **settings):
    """The reference ECS as a controller factory (`controllers.REFERENCE_ENTRY`): the
    campaign's `[ecs]` table, or --controller-setting pairs, are its ECSSettings."""
    from ..plant.params import make_params
    known = {f.name: f for f in dataclasses.fields(ECSSettings)}
    for k, v in settings.items():
        if k not in known:
            raise TypeError(f"{k}: no setting of the reference ECS (known: {', '.join(known)})")
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f"{k}: expected a number, got {v!r}")
    return ReferenceECS(engine, make_params(engine, dt_s=dt_s, dtype=dtype), ecs_period_s,
                        settings=ECSSettings(**settings))


@partial(jax.jit, static_argnames=("period",))
def _batched_step(pp, ep, period, state, sensors):
    """Jitted, so that a call on arrays is one dispatch (inlined when fused)."""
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
    fuel_mode_cmd = keep(x["rcs_fuel_mode"], s.fuel_mode_cmd)
    balancing = keep(x["rcs_balancing"], s.balancing)
    soi_off = jnp.where(bus & ~jnp.isnan(x["rcs_soi_offsets_deg"]), x["rcs_soi_offsets_deg"], s.soi_offsets)

    # measurements and their redundancy
    values, valid = x["values"], x["valid"]
    speed, speed_ok, speed_spread = pick(values, valid, ep.speed_idx)
    # pickups that disagree: the one the crank-angle pickups' speed agrees with governs
    crank_rpm, crank_ok, crank_deg, crank_valid = angle_speed(values, valid, ep.crank_idx, s.crank_deg,
                                                              s.crank_ok, period)
    speed = vote(speed, speed_spread, values, ep.speed_idx, crank_rpm, crank_ok & (ep.crank_vote > 0.5),
                 ep.speed_tol_rpm)
    # the governor's speed: the last firing interval's mean from the crank-angle pickups
    # (the speed an ECS measures, free of the firing ripple); where it is not known or
    # disagrees with the pickups (a stuck crank-angle pickup), the pickups' of this period
    pickups_ok = crank_ok & (ep.crank_vote > 0.5)
    ring, interval_rpm, measured = interval_speed(s.interval_ring, jnp.where(pickups_ok, crank_rpm * 6.0 * period,
                                                                              jnp.nan), period, ep.window_deg)
    measured = measured & (jnp.abs(interval_rpm - speed) <= ep.window_tol_rpm)
    gov_speed = jnp.where(measured, interval_rpm, speed)
    rail_bar, rail_ok, rail_spread = pick(values, valid, ep.rail_idx)
    speed_dis, speed_lost, t_speed = redundancy_alarms(valid, ep.speed_idx, speed_spread, ep.speed_tol_rpm,
                                                       s.disagree_s[0], period, ep.disagree_s)
    rail_dis, rail_lost, t_rail = redundancy_alarms(valid, ep.rail_idx, rail_spread, ep.rail_tol_bar,
                                                    s.disagree_s[1], period, ep.disagree_s)
    lim = ep.start
    setpoint = jnp.where(jnp.isnan(setpoint) & (s.seq.mode == UNKNOWN) & (speed > lim.air_cut_rpm), speed, setpoint)

    # control modules: the lost ones' cylinders are cut out and a slowdown is requested
    ccm_dead_s, ccm_lost = ccm_watch(s.ccm_dead_s, x["ccm_alive"], period, ep.takeover_s)
    cut = cut_out(ccm_lost, ep.cylinder_ccm)
    slowdown = jnp.any(ccm_lost)

    # sequence
    start_req = (start > 0.5) & ~(stop > 0.5)
    overspeed = speed > ep.overspeed_rpm
    seq = advance_sequence(s.seq, lim, start_req, stop > 0.5, speed, rail_bar, overspeed, ~speed_ok, period)
    m = seq.mode

    # governor; a warm start begins from the propeller-law fuel at that speed
    rel = speed / ep.rated_rpm
    integ = jnp.where(s.seq.mode == UNKNOWN, jnp.clip(rel * rel, 0.0, 1.0), s.gov_integ)
    fueling = (m == FIRING) | (m == RUNNING)
    gov_rel = gov_speed / ep.rated_rpm
    limit = jnp.where(m == FIRING, ep.start_fuel_limit, jnp.minimum(torque_limit(gov_rel), 1.1))
    target_rpm = slowdown_setpoint(jnp.nan_to_num(setpoint, nan=0.0), slowdown, ep.slowdown_rpm)
    fuel_cmd, integ = governor(integ, gov_rel, target_rpm / ep.rated_rpm, limit, ep.gov_kp, ep.gov_ki, period)
    fuel_cmd = jnp.where(fueling, fuel_cmd, 0.0)
    integ = jnp.where(fueling, integ, jnp.where((m == AIR) | (m == START_WAIT), 0.5 * ep.start_fuel_limit, integ))

    # rail pressure
    rail_set = rail_setpoint_bar(fuel_cmd)
    # hosted on one CCM with a backup (the paper's CCM 2 case): while neither runs it, the
    # FCV command stays where it was; the backup starts from the held value (bumpless)
    alive = x["ccm_alive"]
    owner, dead_s, running = rail_owner(s.rail_owner, s.rail_host_dead_s, alive[ep.rail_host],
                                        alive[ep.rail_backup], period, ep.rail_takeover_s)
    integ0 = jnp.where(owner != s.rail_owner, s.fcv_pct - ep.rail_kp * (rail_set - rail_bar), s.rail_integ)
    fcv_new, integ_new = rail_pi(integ0, rail_bar, rail_set, ep.rail_kp, ep.rail_ki, period)
    fcv = jnp.where(running, fcv_new, s.fcv_pct)
    rail_integ = jnp.where(running, integ_new, s.rail_integ)

    # fuel: the governor's total, split between main injection, pilot and gas
    total_kg = fuel_cmd * ep.rated_fuel_kg
    if ep.gas is not None:
        main_kg, df, frame, df_alarms = _dual_fuel(pp, ep, s, x, fuel_mode_cmd, m, fuel_cmd, total_kg,
                                                    rel, cut, period)
    else:
        main_kg, df, frame, df_alarms = total_kg, _DualFuelState.of(s), {}, []

    # injection: fuel -> duration through the map at the measured rail pressure
    dur = jnp.where(rail_ok & ~cut, fuel.duration_for_mass(pp.inj, rail_bar * BAR, main_kg / pp.n_inj, pp.rail.density), 0.0)
    # cylinder balancing on the signal processor's per-revolution firing pressures
    soi_bal, seen = balance(s.soi_balance, s.cycles_seen, x["pmax_bar"], x["cycles"],
                            (balancing > 0.5) & (m == RUNNING))
    soi = timing.soi_shift_deg(fuel_cmd) + soi_off + soi_bal
    evo_shift, evc_shift = timing.exhaust_shift_deg(fuel_cmd)
    air = jnp.where(((m == AIR) | (m == FIRING)) & ~cut, 1.0, 0.0)
    tpl = ep.template
    commands = dataclasses.replace(
        tpl, inj_dur=jnp.broadcast_to(dur[:, None], tpl.inj_dur.shape),
        inj_soi=tpl.inj_soi + soi[:, None] * DEG,
        evo=tpl.evo + evo_shift * DEG, evc=tpl.evc + evc_shift * DEG,
        sa_enable=jnp.broadcast_to(air, tpl.sa_enable.shape).astype(tpl.sa_enable.dtype),
        fcv_pct=jnp.full_like(tpl.fcv_pct, fcv), **frame)

    # alarms, in the order of alarm_names; shutdown causes latch until the shutdown ends
    tripped = latch(s.tripped, jnp.stack([overspeed, ~speed_ok]) & (m == SHUTDOWN), m != SHUTDOWN)
    flags = [speed_dis, speed_lost, rail_dis, rail_lost, *ccm_lost, owner == 1, *cut, slowdown,
             tripped[0], tripped[1], retrying(seq), seq.failed, *df_alarms]
    state = ECSState(seq=seq, setpoint_rpm=setpoint, start=start, stop=stop, fuel_mode_cmd=fuel_mode_cmd,
                     soi_offsets=soi_off, balancing=balancing, soi_balance=soi_bal, cycles_seen=seen,
                     gov_integ=integ, rail_integ=rail_integ, rail_owner=owner, rail_host_dead_s=dead_s,
                     fcv_pct=fcv, pilot_integ=df.pilot_integ, ccm_dead_s=ccm_dead_s,
                     disagree_s=jnp.stack([t_speed, t_rail, df.t_pilot]), transfer=df.transfer,
                     gas_blocked=df.blocked, fuel_mode=df.fuel_mode, gas_share=df.gas_share, tripped=tripped,
                     alarms=jnp.stack([jnp.asarray(a, bool) for a in flags]), fuel_cmd=fuel_cmd,
                     speed_rpm=speed, rail_set_bar=rail_set, crank_deg=crank_deg, crank_ok=crank_valid,
                     interval_ring=ring)
    return state, commands


@pytree_dataclass
class _DualFuelState:
    transfer: jnp.ndarray
    blocked: jnp.ndarray
    fuel_mode: jnp.ndarray
    gas_share: jnp.ndarray
    pilot_integ: jnp.ndarray
    t_pilot: jnp.ndarray

    @staticmethod
    def of(s: ECSState):
        return _DualFuelState(s.transfer, s.gas_blocked, s.fuel_mode, s.gas_share, s.pilot_integ, s.disagree_s[2])


def _dual_fuel(pp: PlantParams, ep: ECSParams, s: ECSState, x: dict, fuel_mode_cmd, m, fuel_cmd, total_kg,
               speed_rel, cut, period):
    """Diesel/gas transfer for one scenario. Returns (main fuel kg, _DualFuelState,
    command fields for the gas side, alarms [pilot rail disagree, lost, gas trip])."""
    gp = ep.gas
    values, valid = x["values"], x["valid"]
    pilot_bar, pilot_ok, pilot_spread = pick(values, valid, gp.pilot_idx)
    pilot_dis, pilot_lost, t_pilot = redundancy_alarms(valid, gp.pilot_idx, pilot_spread, ep.rail_tol_bar,
                                                       s.disagree_s[2], period, ep.disagree_s)
    pilot_up = pilot_ok & (pilot_bar >= gp.pilot_min_bar)
    gas_bar, gas_valid = values[gp.gas_idx], valid[gp.gas_idx] > 0.5

    ordered = fuel_mode_cmd > 0.5
    fault = dualfuel.gas_fault(s.transfer, gas_bar, gas_valid, gp.trip_bar, pilot_up)
    blocked = (s.gas_blocked | fault) & ordered          # ordering diesel acknowledges a trip
    supply, want = dualfuel.gas_wanted(ordered, blocked, m == RUNNING, fuel_cmd, gp.min_load)
    ready = gas_valid & (gas_bar >= gp.ready_bar) & pilot_up
    transfer = dualfuel.transfer(s.transfer, want, ready, fault | (m != RUNNING), gp.rate, period)
    main_kg, pilot_kg, gas_kg = dualfuel.fuel_split(total_kg, transfer, gp.pilot_kg)
    share = jnp.where(total_kg > 0.0, gas_kg / jnp.maximum(total_kg, 1e-12), 0.0)

    # pilot rail: a PI on the electric pump's FCV, always on so the pilot is ready; with
    # both sensors lost the valve holds its last position instead of running open
    pfcv, pilot_integ = rail_pi(s.pilot_integ, pilot_bar, gp.pilot_set_bar, gp.pilot_kp, gp.pilot_ki, period)
    pfcv, pilot_integ = jnp.where(pilot_ok, pfcv, s.pilot_integ), jnp.where(pilot_ok, pilot_integ, s.pilot_integ)
    pdur = fuel.duration_for_mass(pp.pilot_inj, pilot_bar * BAR, pilot_kg / pp.n_pilot, pp.pilot_rail.density)
    pdur = jnp.where(pilot_ok & ~cut, pdur, 0.0)
    window = dualfuel.gav_window_deg(gas_kg, ep.rated_fuel_kg, gp.nominal_window_deg, gp.p_set_bar, gas_bar,
                                     speed_rel, gp.max_window_deg)
    gav = jnp.where(cut | (window <= 0.0), 0.0, 1.0)
    frame = {"pil_dur": jnp.broadcast_to(pdur[:, None], (pp.n_cyl, pp.n_pilot)).astype(total_kg.dtype),
             "gav_close": ep.template.gav_open + window * DEG, "gav_enable": gav.astype(total_kg.dtype),
             "gas_enable": jnp.where(supply | (transfer > 0.0), 1.0, 0.0).astype(total_kg.dtype),
             "pilot_fcv_pct": pfcv}
    df = _DualFuelState(transfer=transfer, blocked=blocked, fuel_mode=dualfuel.fuel_mode(transfer, want),
                        gas_share=share, pilot_integ=pilot_integ, t_pilot=t_pilot)
    return main_kg, df, frame, [pilot_dis, pilot_lost, blocked | fault]
