"""Engine invariants to assert on any simulation results: each check returns a list of
violations (one line each, naming the scenario), empty when the invariant holds.

    res = es.simulate(spec, scenarios)
    assert not invariants.all_checks(spec, res)

The bounds are derived from the engine file and the reference ECS's settings, not tuned
to pass: see each function for its derivation.
"""
from __future__ import annotations

import math

import numpy as np

from ..sim import faults as flt
from ..ecs.reference import ECSSettings
from ..spec import EngineSpec

P_CYL_MAX_BAR = 300.0     # 1.5 x the class's ~200 bar firing-pressure limit: above it the model broke
OVERSPEED_FRAC = 1.15     # the reference ECS's trip, x rated speed (ecs/reference.py)
TORQUE_LIMIT = 1.1        # the governor's highest fuel command, x rated fuel


def finite_and_ok(spec: EngineSpec, res) -> list[str]:
    """Every scenario finished (status ok: the plant's health check kept gas mass and
    temperature positive and the rails non-negative at every step, and the physical
    envelope held: cylinder gas at most 3500 K and twice the pmax limit, the steps' mass
    and energy balances within their tolerances) and every recorded signal is finite."""
    out = [f"{r.scenario}: status {r.status} at {r.failed_t_s} s ({r.failed_stage}: {r.failed_detail})"
           for r in res.scenarios().itertuples() if r.status != "ok"]
    ts = res.timeseries()
    num = ts.select_dtypes("number").drop(columns=["t_s"])
    bad = ~np.isfinite(num.to_numpy(np.float64))
    for i in np.unique(np.nonzero(bad)[0])[:1]:
        cols = num.columns[bad[i]].tolist()
        out.append(f"{ts.scenario.iloc[i]}: non-finite {', '.join(cols[:4])} at {ts.t_s.iloc[i]:.2f} s")
    return out


def pressures_physical(spec: EngineSpec, res) -> list[str]:
    """Cylinder pressures in (0, P_CYL_MAX_BAR]; receivers above 0.5 bar (vacuum in a
    turbocharged receiver is unphysical); the main rail at or above 0."""
    ts = res.timeseries()
    out = []
    pcyl = ts.filter(regex=r"^p_cyl_bar_\d+$").to_numpy()
    checks = [("p_cyl_bar_*", pcyl, 0.0, P_CYL_MAX_BAR, True)]
    checks += [(c, ts[c].to_numpy()[:, None], 0.5, math.inf, False) for c in ("scav_p_bar", "exh_rec_p_bar")]
    checks.append(("rail_p_bar", ts["rail_p_bar"].to_numpy()[:, None], 0.0, math.inf, False))
    for name, x, lo, hi, open_lo in checks:
        low = (x <= lo) if open_lo else (x < lo)
        bad = np.flatnonzero(np.any(low | (x > hi), axis=1))
        if len(bad):
            i = bad[0]
            out.append(f"{ts.scenario.iloc[i]}: {name} outside ({lo}, {hi}] at {ts.t_s.iloc[i]:.2f} s: "
                       f"{np.nanmin(x[i]):.4g}..{np.nanmax(x[i]):.4g}")
    return out


def overspeed_reaction_rpm(spec: EngineSpec) -> float:
    """How far above the trip the speed may go. The trip cuts fuel at the next ECS period,
    but the injections already under way complete and burn: at most two cylinder firings
    (one in progress, one starting within the period) at the torque limit's fuel, with no
    load at all (propeller out of the water). Each gives the crank its indicated work
    W = TORQUE_LIMIT x rated power / (cylinders x revolutions per s), so
    J w_max^2 / 2 = J w_trip^2 / 2 + 2 W."""
    rated = spec.engine.rated_speed_rpm
    w_cyl = TORQUE_LIMIT * spec.engine.rated_power_kw * 1e3 / (spec.n_cyl * rated / 60.0)
    omega = OVERSPEED_FRAC * rated * 2 * math.pi / 60
    omega_max = math.sqrt(omega ** 2 + 2 * 2 * w_cyl / spec.mechanics.inertia_kg_m2)
    return (omega_max - omega) * 60 / (2 * math.pi)


def _masks_speed(sc) -> bool:
    """A speed pickup fault that can read low (stuck, offset, drift, noise) hides true speed
    from the ECS's mean of the pickups; loss of one pickup does not (the other is used)."""
    return any(isinstance(f, flt.SensorFault) and f.sensor.startswith("speed_") and f.mode != "loss"
               for f in sc.faults)


def no_overspeed(spec: EngineSpec, res, scenarios) -> list[str]:
    """speed_rpm <= OVERSPEED_FRAC x rated + overspeed_reaction_rpm, in every scenario
    whose speed pickups the ECS can trust (see _masks_speed)."""
    limit = OVERSPEED_FRAC * spec.engine.rated_speed_rpm + overspeed_reaction_rpm(spec)
    ts = res.timeseries()
    peak = ts.groupby("scenario", sort=False).speed_rpm.max()
    return [f"{sc.name}: speed {peak[sc.name]:.2f} rpm above the trip's {limit:.2f} rpm"
            for sc in scenarios if not _masks_speed(sc) and peak.get(sc.name, 0.0) > limit]


def rail_relief_band_bar(spec: EngineSpec) -> float:
    """How far above the relief setting the main rail may go: the relief valve passes
    gain x (p - set), so with every pump delivering its geometric maximum at 1.2 x rated
    speed and no injection at all, p - set = Q_max / gain."""
    pu = spec.fuel_pumps
    v_stroke_l = math.pi / 4 * (pu.plunger_diameter_mm * 1e-3) ** 2 * pu.effective_stroke_mm * 1e-3 * 1e3
    rev_s = 1.2 * spec.engine.rated_speed_rpm / 60
    q_l_s = pu.count * pu.plungers * v_stroke_l * pu.strokes_per_rev * rev_s * max(1.0, 1.2 * pu.speed_coefficient)
    return q_l_s / spec.fuel_rail.relief_gain_l_per_s_bar


def rail_below_relief(spec: EngineSpec, res) -> list[str]:
    """rail_p_bar <= relief setting + rail_relief_band_bar (plus 1 % for sensor-free
    recording: the plant's value is recorded, not a sensor)."""
    limit = spec.fuel_rail.relief_set_bar + rail_relief_band_bar(spec) + 0.01 * spec.fuel_rail.relief_set_bar
    peak = res.timeseries().groupby("scenario", sort=False).rail_p_bar.max()
    return [f"{name}: rail {p:.1f} bar above relief + band {limit:.1f} bar" for name, p in peak.items() if p > limit]


# ------------------------------------------------------------------------------ alarms

def expected_alarms(spec: EngineSpec, sc, settings: ECSSettings = ECSSettings(), period_s: float = 0.01):
    """[(fault, alarm code, deadline s after onset)] for the faults the reference ECS
    must detect: a CCM silent for longer than the detection delay (ccm_K_lost); a lost
    redundant sensor (speed pickup, rail, pilot rail: *_lost, next period); an offset
    between the two speed pickups or rail sensors beyond the disagreement tolerance
    (1.5x, so noise cannot hide it) lasting longer than the debounce (*_disagree). Faults
    that end before the scenario has run a period after the deadline are not expected."""
    rated = spec.engine.rated_speed_rpm
    lost = {"speed": "speed_pickup_lost", "rail_p": "rail_sensor_lost", "pilot_rail_p": "pilot_rail_sensor_lost"}
    tol = {"speed": settings.speed_tol_frac * rated, "rail_p": settings.rail_tol_bar,
           "pilot_rail_p": settings.rail_tol_bar}
    dis = {"speed": "speed_pickup_disagree", "rail_p": "rail_sensor_disagree",
           "pilot_rail_p": "pilot_rail_sensor_disagree"}
    out = []
    for f in sc.faults:
        if isinstance(f, flt.CCMDropout):
            out.append((f, f"ccm_{f.ccm}_lost", settings.detect_s + 2 * period_s))
        elif isinstance(f, flt.SensorFault) and f.sensor.rsplit("_", 1)[0] in lost:
            group = f.sensor.rsplit("_", 1)[0]
            if f.mode == "loss":
                out.append((f, lost[group], 2 * period_s))
            elif f.mode == "offset" and abs(f.value) > 1.5 * tol[group]:
                out.append((f, dis[group], settings.disagree_s + 2 * period_s))
    return [(f, code, d) for f, code, d in out
            if f.t_off_s - f.t_on_s > d + period_s and f.t_on_s + d + period_s < sc.duration_s]


def alarms_raised(spec: EngineSpec, res, scenarios, settings: ECSSettings = ECSSettings(),
                  period_s: float = 0.01) -> list[str]:
    """Every expected alarm (`expected_alarms`) is on within its deadline after onset
    (on already at onset counts: another fault may have raised it). Events carry the
    time of the record they fall in, so the deadline gains one record period."""
    ev = res.events()
    q = 1.0 / res.run["record_hz"]
    out = []
    for sc in scenarios:
        e = ev[(ev.scenario == sc.name) & (ev.source == "ecs")]
        for f, code, deadline in expected_alarms(spec, sc, settings, period_s):
            on = e[(e.code == code) & (e.state == "on") & (e.t_s <= f.t_on_s + deadline + q + 1e-6)]
            off_before = e[(e.code == code) & (e.state == "off") & (e.t_s <= f.t_on_s + 1e-6)]
            last_on = on.t_s.max() if len(on) else -math.inf
            last_off = off_before.t_s.max() if len(off_before) else -math.inf
            if not len(on) or (last_on < f.t_on_s - 1e-6 and last_off >= last_on):
                out.append(f"{sc.name}: no {code} within {deadline:.2f} s of {type(f).__name__} at {f.t_on_s} s")
    return out


# ------------------------------------------------------------------------------ recovery

def recovered(spec: EngineSpec, res, scenarios, within_s: float, band_frac: float = 0.01) -> list[str]:
    """Per scenario: the mean speed per revolution is within band_frac x rated of the last
    ordered setpoint from `within_s` after the last fault ends to the end."""
    rated = spec.engine.rated_speed_rpm
    cyc = res.cycles()
    out = []
    for sc in scenarios:
        end = max((f.t_off_s for f in sc.faults), default=0.0)
        setpoint = [c.speed_setpoint_rpm for c in sc.commands if c.speed_setpoint_rpm is not None][-1]
        c = cyc[cyc.scenario == sc.name].sort_values("t_s")
        t = c.t_s.to_numpy()
        speed = 60.0 / np.diff(t, prepend=np.nan)
        late = (t >= end + within_s) & np.isfinite(speed)
        if not late.any():
            out.append(f"{sc.name}: no revolution after {end + within_s:.1f} s to judge the recovery")
            continue
        dev = np.abs(speed[late] - setpoint)
        if dev.max() > band_frac * rated:
            i = int(np.argmax(dev))
            out.append(f"{sc.name}: speed {speed[late][i]:.2f} rpm at {t[late][i]:.1f} s, "
                       f"{within_s} s after the fault, not within {band_frac * rated:.2f} of {setpoint}")
    return out


def all_checks(spec: EngineSpec, res, scenarios=None, settings: ECSSettings = ECSSettings(),
               period_s: float = 0.01) -> list[str]:
    """The scenario-independent invariants plus the alarm check."""
    scenarios = tuple(scenarios or res.batch.scenarios)
    out = finite_and_ok(spec, res)
    if out:   # the other checks read signals that a failed scenario does not have
        return out
    return (pressures_physical(spec, res) + no_overspeed(spec, res, scenarios) + rail_below_relief(spec, res)
            + alarms_raised(spec, res, scenarios, settings, period_s))
