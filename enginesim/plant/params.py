"""PlantParams: the engine as a pytree of SI arrays, built once from an EngineSpec.

Structure is static (counts, the feedback ring length, the actuator channel layout, the
sensor names, and whether the engine has a pilot rail and gas admission); everything else
is an array leaf. Engines with the same structure share one compiled program.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..spec import SIGNALS_CYLINDER, SIGNALS_ENGINE, EngineSpec
from .thermo import Thermo, thermo_params
from .wallheat import WallParams, wall_params
from ..jaxmode import entry

BAR = 1e5
RPM = math.pi / 30.0       # rad/s per rpm
DEG = math.pi / 180.0
T0_C = 273.15


@pytree_dataclass
class RailParams:
    """One common rail with its pumps (main: gear-driven; pilot: one electric pump)."""
    k_over_v: jnp.ndarray           # bulk modulus / rail volume, Pa/m3
    feed_p: jnp.ndarray
    relief_set: jnp.ndarray
    relief_gain: jnp.ndarray        # m3/(s Pa)
    nominal_p: jnp.ndarray
    density: jnp.ndarray            # kg/m3
    pump_vmax: jnp.ndarray          # (P,) m3/s at rated pump speed
    speed_coef: jnp.ndarray
    fcv_a: jnp.ndarray
    fcv_b: jnp.ndarray
    fcv_unit: jnp.ndarray           # % per unit of the fitted FCV law's argument


@pytree_dataclass
class InjectorParams:
    """Injector map (paper fig. 5): points (response, ballistic, open) at two pressures."""
    p_lo: jnp.ndarray
    p_hi: jnp.ndarray
    t_lo: jnp.ndarray               # (3,) s
    v_lo: jnp.ndarray               # (3,) m3
    t_hi: jnp.ndarray
    v_hi: jnp.ndarray


@pytree_dataclass
class GasParams:
    gas_r: jnp.ndarray
    supply_t: jnp.ndarray
    max_p: jnp.ndarray
    nominal_p: jnp.ndarray
    ramp: jnp.ndarray               # Pa/s
    vent: jnp.ndarray               # Pa/s
    flush_alpha: jnp.ndarray        # per step, first-order flush of inert gas
    cda: jnp.ndarray                # m2 at full opening
    open_rate: jnp.ndarray          # 1/s (position 0..1)
    close_rate: jnp.ndarray
    burn_angle: jnp.ndarray         # rad


@pytree_dataclass
class WiebeParams:
    """The diesel's Wiebe heat release (main and pilot): x = 1 - exp(-a u^m1), u the crank
    angle since the injection's start, less the ignition delay at the current speed, over
    the duration."""
    a: jnp.ndarray
    m1: jnp.ndarray                 # form factor + 1
    duration: jnp.ndarray           # rad
    delay: jnp.ndarray              # s


@pytree_dataclass
class AirPathParams:
    """The dynamic air path (`airpath`), SI scalars; spec.AirPath says what each is."""
    p_amb: object          # Pa
    t_amb: object          # K
    v_scav: object         # m3
    v_exh: object          # m3
    pr_rated: object       # compressor pressure ratio at rated speed and flow
    m_rated: object        # kg/s
    slope: object
    eta_c: object
    eta_drop: object
    eta_speed_drop: object
    omega_rated: object    # rad/s
    inertia: object        # kg m2
    turbine_cda: object    # m2
    eta_t: object
    p_back: object         # Pa
    cooler_eff: object
    t_water: object        # K
    blower_on: object      # Pa
    blower_off: object     # Pa
    blower_flow: object    # kg/s
    blower_rise: object    # Pa


@pytree_dataclass
class CombustionParams:
    """Per fuel (diesel, gas), (2,) each: ignition temperature (K) and stoichiometric air
    (kg per kg fuel); the premixed gas's rich flammability limit (lambda); the safety
    valve and the envelope's pressure limit (Pa)."""
    ignition_t: jnp.ndarray
    afr: jnp.ndarray
    gas_rich_lambda: jnp.ndarray
    pmax_limit: jnp.ndarray
    sv_cda: jnp.ndarray             # m2 fully open
    sv_open: jnp.ndarray            # Pa: starts to lift
    sv_span: jnp.ndarray            # Pa: from starting to lift to fully open


@pytree_dataclass(static=("n_cyl", "n_inj", "n_pilot", "n_pumps", "n_ccm", "n_act", "ring", "act_layout",
                          "sensor_names", "cylinder_ccm", "pump_ccm", "servo_ccm", "sensor_src", "p_cyl_sensor"))
class PlantParams:
    """All lengths m, areas m2, volumes m3, pressures Pa, temperatures K, angles rad.

    Shapes: scalars unless noted; C = n_cyl, I = n_inj, Q = n_pilot, P = n_pumps,
    K = receiver table length, S = sensors. Static: the counts, the feedback ring-buffer
    length, the actuator channel layout and the sensor names.
    """
    n_cyl: int
    n_inj: int
    n_pilot: int                    # 0 for diesel engines
    n_pumps: int
    n_ccm: int
    n_act: int                      # actuator channels
    ring: int                       # dead-time buffer length in steps
    act_layout: tuple               # ((group, offset, count), ...) actuator channels
    sensor_names: tuple
    dt_s: jnp.ndarray
    # crank-slider geometry
    crank_radius: jnp.ndarray
    rod_ratio: jnp.ndarray          # lambda = r / l
    piston_area: jnp.ndarray
    clearance_volume: jnp.ndarray
    swept_volume: jnp.ndarray
    tdc_angle: jnp.ndarray          # (C,) crank angle of each cylinder's TDC
    # scavenge ports: open when piston travel x from TDC exceeds port_x_open
    port_x_open: jnp.ndarray
    port_cd_width: jnp.ndarray      # flow coefficient x total port width (m)
    # exhaust valve
    ev_diameter: jnp.ndarray
    ev_max_lift: jnp.ndarray
    ev_cd: jnp.ndarray
    ev_open_rate: jnp.ndarray       # m/s
    ev_close_rate: jnp.ndarray      # m/s
    ev_open_angle: jnp.ndarray      # rad after TDC, nominal command (a running start's state)
    trap_angle: jnp.ndarray         # rad after TDC: nominal closing, the valve seated (a running start's state)
    soi_angle: jnp.ndarray          # rad after TDC: nominal start of main injection (a running start's state)
    rated_fuel: jnp.ndarray         # kg per cylinder and cycle at rating (a running start's state)
    # start air
    sa_cda: jnp.ndarray             # effective area (m2)
    sa_p: jnp.ndarray
    sa_t: jnp.ndarray
    # air (the reservoirs' gas) and the flow function's kappa (paper sec. "Simplified
    # Thermodynamics"); the charge's properties are in `thermo`
    kappa: jnp.ndarray
    gas_r: jnp.ndarray
    thermo: Thermo
    comb: CombustionParams
    wall: WallParams                # Woschni's wall heat (`wallheat`)
    exh_volume: jnp.ndarray         # m3, exhaust receiver (mixing of the outflow's composition)
    pr_crit: jnp.ndarray            # critical pressure ratio
    pr_lin: jnp.ndarray             # start of the linearised region near 1
    psi_lin: jnp.ndarray            # flow function at pr_lin
    psi_poly: jnp.ndarray           # (D+1,) psi(pr) / sqrt(1 - pr) as a polynomial in u, see flow_polynomial
    pr_mid: jnp.ndarray             # u = (pr - pr_mid) * pr_scale maps [pr_crit, pr_lin] to [-1, 1]
    pr_scale: jnp.ndarray
    # mechanics
    inertia: jnp.ndarray            # kg m2
    fric_torque: jnp.ndarray        # N m, running: the constant part a of FMEP
    fric_torque_lin: jnp.ndarray    # N m per rad/s: b
    fric_torque_quad: jnp.ndarray   # N m per (rad/s)^2: c
    fric_torque_stand: jnp.ndarray  # N m, sticking limit at standstill
    prop_k: jnp.ndarray             # N m / (rad/s)^2
    rated_power: jnp.ndarray        # W
    # receivers against lagged load fraction
    rec_load: jnp.ndarray           # (K,)
    rec_p_scav: jnp.ndarray         # (K,)
    rec_t_scav: jnp.ndarray         # (K,)
    rec_p_exh: jnp.ndarray          # (K,)
    rec_t_exh: jnp.ndarray          # (K,)
    rec_alpha: jnp.ndarray          # per step, first-order lag of the load (turbocharger)
    # fuel systems
    rail: RailParams
    inj: InjectorParams
    pilot_rail: RailParams | None
    pilot_inj: InjectorParams | None
    gas: GasParams | None
    hr_alpha: jnp.ndarray           # (3,) per step, PT1 of main, pilot, gas heat release
    wiebe: WiebeParams | None       # the diesel's Wiebe law; None: the paper's (its structure picks the program)
    air: AirPathParams | None       # the dynamic air path; None: the receivers' load tables
    lhvs: jnp.ndarray               # (3,) J/kg
    rated_omega: jnp.ndarray
    # control modules (0-based)
    cylinder_ccm: tuple             # (C,) 0-based CCM of each cylinder (static: see fastmath.take)
    pump_ccm: tuple                 # (P,)
    servo_ccm: tuple                # (n,)
    # feedback
    lube_peak: jnp.ndarray          # bar
    servo_bar: jnp.ndarray
    tc_table: jnp.ndarray           # (K,) rpm
    # sensors
    sensor_src: tuple               # (S,) index into the signal bank
    sensor_min: jnp.ndarray         # (S,) reading at 0 mA (loop saturation, a lost sensor)
    sensor_max: jnp.ndarray         # (S,) reading at 24 mA
    valid_lo: jnp.ndarray           # (S,) readings outside 3.8-20.5 mA are flagged invalid
    valid_hi: jnp.ndarray
    p_cyl_sensor: tuple             # (C,) sensor index of each cylinder pressure


def flow_function(pr, kappa):
    """Subcritical nozzle flow function psi(pr) = sqrt(2k/(k-1) (pr^(2/k) - pr^((k+1)/k)))."""
    return np.sqrt(2 * kappa / (kappa - 1) * (pr ** (2 / kappa) - pr ** ((kappa + 1) / kappa)))


def flow_polynomial(kappa, pr_lo, pr_hi, degree):
    """Power-series coefficients (lowest first) in u = (pr - mid) * scale of
    psi(pr) / sqrt(1 - pr) on [pr_lo, pr_hi], a Chebyshev fit: the quotient is smooth
    there, so psi = sqrt(1 - pr) * poly(u) costs one square root instead of a logarithm, two
    exponentials and a square root. Relative error 1.2e-7 at degree 6, 5e-13 at 12 (x62df)."""
    from numpy.polynomial import chebyshev
    mid, scale = 0.5 * (pr_lo + pr_hi), 2.0 / (pr_hi - pr_lo)
    pr = np.linspace(pr_lo, pr_hi, 4001)
    fit = chebyshev.chebfit((pr - mid) * scale, flow_function(pr, kappa) / np.sqrt(1.0 - pr), degree)
    return chebyshev.cheb2poly(fit), mid, scale


def piston_travel(spec: EngineSpec, phi_rad: float) -> float:
    """Piston travel from TDC (m) at a crank angle, for building params in NumPy."""
    g = spec.geometry
    r = g.stroke_mm / 2e3
    lam = r / (g.conrod_mm / 1e3)
    s = math.sin(phi_rad)
    return r * (1 - math.cos(phi_rad)) + r / lam * (1 - math.sqrt(1 - (lam * s) ** 2))


@entry
def make_params(spec: EngineSpec, *, dt_s: float = 1e-3, dtype=jnp.float32) -> PlantParams:
    """SI params for one engine. dtype float32 (default) or float64. Equal arguments give
    the same (immutable) params, kept for the 8 most recent: built anew, they were a tenth
    of a warm call's set-up (docs/performance.md)."""
    return _params(spec, float(dt_s), jnp.dtype(dtype))


@functools.lru_cache(maxsize=8)
def _params(spec: EngineSpec, dt_s: float, dtype) -> PlantParams:
    dtype = jnp.dtype(dtype)
    g, sp, ev, sa, gas = spec.geometry, spec.scavenge_ports, spec.exhaust_valve, spec.start_air, spec.gas
    mech, rec = spec.mechanics, spec.receivers
    bore = g.bore_mm / 1e3
    r = g.stroke_mm / 2e3
    area = math.pi / 4 * bore ** 2
    vs = area * 2 * r
    k = gas.kappa
    r_gas = gas.gas_constant_j_per_kg_k
    pr_crit = (2 / (k + 1)) ** (k / (k - 1))
    # the flow-function polynomial to the dtype's resolution
    poly, pr_mid, pr_scale = flow_polynomial(k, pr_crit, gas.linear_flow_pressure_ratio,
                                             6 if dtype == jnp.float32 else 12)
    lift = ev.max_lift_mm / 1e3
    # Friction torque from a mean effective pressure (paper sec. "Torque computation"):
    # M = p_fric N d^2 r / 4, which is the two-stroke work p V_s N per 2 pi.
    fric = lambda pmep: pmep * BAR * g.cylinders * bore ** 2 * r / 4
    # Propeller law P = k n^3 with n in rpm, so M = k (30/pi)^3 omega^2 in SI.
    prop_k = spec.propeller_k_w_per_rpm3 * (30.0 / math.pi) ** 3
    values = dict(
        dt_s=dt_s,
        crank_radius=r, rod_ratio=r / (g.conrod_mm / 1e3), piston_area=area,
        clearance_volume=vs / (g.compression_ratio - 1), swept_volume=vs,
        tdc_angle=np.asarray(g.firing_angles_deg) * DEG,
        port_x_open=piston_travel(spec, sp.open_deg * DEG),
        port_cd_width=sp.flow_coefficient * sp.effective_width_mm / 1e3,
        ev_diameter=ev.diameter_mm / 1e3, ev_max_lift=lift, ev_cd=ev.flow_coefficient,
        ev_open_rate=lift / (ev.opening_time_ms / 1e3), ev_close_rate=lift / (ev.closing_time_ms / 1e3),
        ev_open_angle=ev.open_deg * DEG,
        trap_angle=(ev.close_deg + ev.closing_time_ms * 6e-3 * spec.engine.rated_speed_rpm) * DEG,
        soi_angle=spec.combustion.injection_start_deg * DEG, rated_fuel=spec.rated_fuel_kg_per_cycle,
        sa_cda=sa.flow_coefficient * math.pi / 4 * (sa.valve_diameter_mm / 1e3) ** 2,
        sa_p=sa.supply_pressure_bar * BAR, sa_t=sa.supply_temperature_c + T0_C,
        kappa=k, gas_r=r_gas,
        pr_crit=pr_crit, pr_lin=gas.linear_flow_pressure_ratio,
        psi_lin=flow_function(gas.linear_flow_pressure_ratio, k),
        psi_poly=poly, pr_mid=pr_mid, pr_scale=pr_scale,
        inertia=mech.inertia_kg_m2, fric_torque=fric(mech.friction_mep_bar),
        fric_torque_lin=fric(mech.friction_mep_linear_bar_per_rpm) / RPM,
        fric_torque_quad=fric(mech.friction_mep_quadratic_bar_per_rpm2) / RPM ** 2,
        fric_torque_stand=fric(mech.friction_mep_standstill_bar), prop_k=prop_k,
        rated_power=spec.engine.rated_power_kw * 1e3,
        rec_load=np.asarray(rec.load_pct) / 100.0,
        rec_p_scav=np.asarray(rec.scavenge_p_bar) * BAR,
        rec_t_scav=np.asarray(rec.scavenge_t_c) + T0_C,
        rec_p_exh=np.asarray(rec.exhaust_p_bar) * BAR,
        rec_t_exh=np.asarray(rec.exhaust_t_c) + T0_C,
        rec_alpha=1.0 - math.exp(-dt_s / rec.response_time_s),
        exh_volume=rec.exhaust_volume_m3,
    )
    # numpy leaves, put on the device in one transfer at the end: a jnp.asarray per leaf (139)
    # was a dispatch each, 24 ms of every call's set-up
    f = lambda v: np.asarray(np.asarray(v, dtype=np.float64), dtype=dtype)
    fp = spec.fuel_pumps
    displacement = math.pi / 4 * (fp.plunger_diameter_mm / 1e3) ** 2 * fp.effective_stroke_mm / 1e3
    main_vmax = fp.plungers * fp.strokes_per_rev * displacement * spec.engine.rated_speed_rpm / 60.0
    rail = _rail(spec.fuel_rail, [main_vmax] * fp.count, fp, f)
    pil = spec.pilot
    gas = spec.gas_admission
    layout = actuator_layout(spec)
    offset = layout[-1][1] + layout[-1][2]
    bank = signal_bank_index(spec)
    channels = spec.sensor_channels()
    src = [bank[sen.signal] + (i or 0) for sen, i in channels]
    pcyl = [k for k, (sen, _) in enumerate(channels) if sen.signal == "p_cyl_bar"][:g.cylinders]
    lo = np.array([sen.lo for sen, _ in channels])
    span = np.array([sen.hi for sen, _ in channels]) - lo
    fb = spec.feedback
    cm = spec.combustion
    return jax.device_put(PlantParams(
        n_cyl=g.cylinders, n_inj=spec.injectors.per_cylinder,
        n_pilot=pil.injectors.per_cylinder if pil else 0, n_pumps=fp.count, n_ccm=spec.ccm.count,
        n_act=offset,
        ring=int(math.ceil(fb.max_dead_time_ms / 1e3 / dt_s)) + 1, act_layout=tuple(layout),
        sensor_names=spec.sensor_names,
        **{k_: f(v) for k_, v in values.items()},
        thermo=thermo_params(gas.gas_constant_j_per_kg_k if gas else 518.3, f),
        comb=_combustion(spec, f),
        wall=wall_params(spec, f),
        rail=rail, inj=_injector(spec.injectors, f),
        pilot_rail=_rail(pil.rail, [pil.pump.vmax_l_per_min / 6e4], pil.pump, f) if pil else None,
        pilot_inj=_injector(pil.injectors, f) if pil else None,
        gas=GasParams(
            gas_r=f(gas.gas_constant_j_per_kg_k),
            supply_t=f(gas.supply_temperature_c + T0_C), max_p=f(gas.max_supply_p_bar * BAR),
            nominal_p=f(gas.nominal_p_bar * BAR), ramp=f(gas.ramp_bar_per_s * BAR),
            vent=f(gas.vent_bar_per_s * BAR), flush_alpha=f(1.0 - math.exp(-dt_s / gas.purge_flush_s)),
            cda=f(gas.flow_coefficient * math.pi / 4 * (gas.valve_diameter_mm / 1e3) ** 2),
            open_rate=f(1e3 / gas.opening_time_ms), close_rate=f(1e3 / gas.closing_time_ms),
            burn_angle=f(gas.burn_duration_deg * DEG)) if gas else None,
        hr_alpha=f(1.0 - np.exp(-dt_s / (np.array([cm.heat_release_lag_ms, pil.heat_release_lag_ms if pil else 1.0,
                                                   gas.heat_release_lag_ms if gas else 1.0]) / 1e3))),
        wiebe=_wiebe(cm, f),
        air=_air_path(spec, f),
        lhvs=f([cm.lhv_diesel_mj_per_kg * 1e6, cm.lhv_diesel_mj_per_kg * 1e6,
                (gas.lhv_mj_per_kg if gas else 0.0) * 1e6]),
        rated_omega=f(spec.engine.rated_speed_rpm * RPM),
        cylinder_ccm=tuple(int(k) - 1 for k in spec.ccm.cylinder_ccm),
        pump_ccm=tuple(int(k) - 1 for k in spec.ccm.fuel_pump_fcv_ccm),
        servo_ccm=tuple(int(k) - 1 for k in spec.ccm.servo_oil_control_ccm),
        lube_peak=f(fb.lube_peak_bar),
        servo_bar=f(fb.servo_oil_bar), tc_table=f(fb.tc_speed_rpm),
        sensor_src=tuple(int(i) for i in src), sensor_min=f(lo - 0.25 * span), sensor_max=f(lo + 1.25 * span),
        valid_lo=f(lo - 0.0125 * span), valid_hi=f(lo + 1.03125 * span), p_cyl_sensor=tuple(int(i) for i in pcyl),
    ))


def _wiebe(cm, f) -> WiebeParams | None:
    if cm.heat_release_law != "wiebe":
        return None
    w = cm.wiebe
    return WiebeParams(a=f(w.shape_a), m1=f(w.form_m + 1.0), duration=f(w.duration_deg * DEG),
                       delay=f(w.ignition_delay_ms / 1e3))


def _air_path(spec: EngineSpec, f) -> AirPathParams | None:
    """The engine's air path in SI (`f` the params' array constructor), or None where its
    file has none or has it disabled (the plant reads the load tables)."""
    a = spec.air_path
    if a is None or not a.enabled:
        return None
    return AirPathParams(
        p_amb=f(a.ambient_p_bar * BAR), t_amb=f(a.ambient_t_c + T0_C), v_scav=f(a.scavenge_volume_m3),
        v_exh=f(spec.receivers.exhaust_volume_m3), pr_rated=f(a.compressor_pressure_ratio),
        m_rated=f(a.compressor_flow_kg_s), slope=f(a.compressor_slope), eta_c=f(a.compressor_efficiency),
        eta_drop=f(a.compressor_efficiency_drop), eta_speed_drop=f(a.compressor_efficiency_speed_drop),
        omega_rated=f(a.rotor_rated_rpm * RPM),
        inertia=f(a.rotor_inertia_kg_m2), turbine_cda=f(a.turbine_area_cm2 * 1e-4), eta_t=f(a.turbine_efficiency),
        p_back=f(a.turbine_back_p_bar * BAR), cooler_eff=f(a.cooler_effectiveness),
        t_water=f(a.cooling_water_t_c + T0_C), blower_on=f(a.blower_on_bar * BAR),
        blower_off=f(a.blower_off_bar * BAR), blower_flow=f(a.blower_flow_kg_s), blower_rise=f(a.blower_rise_bar * BAR))


def _combustion(spec: EngineSpec, f) -> CombustionParams:
    cm, ga, sv = spec.combustion, spec.gas_admission, spec.safety_valve
    return CombustionParams(
        ignition_t=f([cm.ignition_temperature_c + T0_C, (ga.ignition_temperature_c if ga else cm.ignition_temperature_c)
                      + T0_C]),
        afr=f([cm.stoichiometric_air_fuel_ratio, ga.stoichiometric_air_fuel_ratio if ga else 17.2]),
        gas_rich_lambda=f(ga.rich_limit_lambda if ga else 0.6),
        pmax_limit=f(cm.pmax_limit_bar * BAR),
        sv_cda=f(sv.flow_coefficient * math.pi / 4 * (sv.diameter_mm / 1e3) ** 2),
        sv_open=f(sv.opening_pressure_bar * BAR),
        sv_span=f((sv.full_open_pressure_bar - sv.opening_pressure_bar) * BAR))


def _rail(r, vmax, pump, f) -> RailParams:
    return RailParams(
        k_over_v=f(r.bulk_modulus_bar * BAR / (r.volume_l / 1e3)), feed_p=f(r.feed_p_bar * BAR),
        relief_set=f(r.relief_set_bar * BAR), relief_gain=f(r.relief_gain_l_per_s_bar / 1e3 / BAR),
        nominal_p=f(r.nominal_p_bar * BAR), density=f(r.fuel_density_kg_per_m3),
        pump_vmax=f(vmax), speed_coef=f(pump.speed_coefficient), fcv_a=f(pump.fcv_coefficients[0]),
        fcv_b=f(pump.fcv_coefficients[1]), fcv_unit=f(pump.fcv_pct_per_unit))


def _injector(m, f) -> InjectorParams:
    return InjectorParams(p_lo=f(m.low_p_bar * BAR), p_hi=f(m.high_p_bar * BAR),
                          t_lo=f(np.asarray(m.low_duration_ms) / 1e3), v_lo=f(np.asarray(m.low_volume_cm3) / 1e6),
                          t_hi=f(np.asarray(m.high_duration_ms) / 1e3), v_hi=f(np.asarray(m.high_volume_cm3) / 1e6))


def actuator_layout(spec: EngineSpec) -> tuple[tuple[str, int, int], ...]:
    """Actuator channels (group, first channel, count): per-cylinder groups are ordered by
    cylinder, injectors cylinder-major (channel = offset + (cyl-1) * per_cylinder + (k-1))."""
    c, pil = spec.n_cyl, spec.pilot
    groups = [("injector", c * spec.injectors.per_cylinder),
              ("pilot", c * (pil.injectors.per_cylinder if pil else 0)),
              ("exhaust_valve", c), ("gas_valve", c if spec.gas_admission else 0),
              ("start_air", c), ("lube", c), ("fcv", spec.fuel_pumps.count), ("pilot_fcv", 1 if pil else 0)]
    out, offset = [], 0
    for group, count in groups:
        out.append((group, offset, count))
        offset += count
    return tuple(out)


def signal_bank_index(spec: EngineSpec) -> dict[str, int]:
    """Where each signal starts in the plant's signal bank: engine signals, then one block
    of n_cyl entries per cylinder signal (docs/design.md signal names)."""
    idx = {name: i for i, name in enumerate(SIGNALS_ENGINE)}
    for k, name in enumerate(SIGNALS_CYLINDER):
        idx[name] = len(SIGNALS_ENGINE) + k * spec.n_cyl
    return idx
