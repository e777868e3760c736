"""PlantParams: the engine as a pytree of SI arrays, built once from an EngineSpec.

Only `n_cyl` is structure (static); every other field is an array leaf, so params of two
engines with the same cylinder count share one compiled program.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..spec import EngineSpec

BAR = 1e5
RPM = math.pi / 30.0       # rad/s per rpm
DEG = math.pi / 180.0
T0_C = 273.15


@pytree_dataclass(static=("n_cyl",))
class PlantParams:
    """All lengths m, areas m2, volumes m3, pressures Pa, temperatures K, angles rad.

    Shapes: scalars unless noted; C = n_cyl, K = receiver table length.
    """
    n_cyl: int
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
    # start air
    sa_cda: jnp.ndarray             # effective area (m2)
    sa_p: jnp.ndarray
    sa_t: jnp.ndarray
    # gas (constant properties, paper sec. "Simplified Thermodynamics")
    kappa: jnp.ndarray
    gas_r: jnp.ndarray
    cv: jnp.ndarray
    cp: jnp.ndarray
    pr_crit: jnp.ndarray            # critical pressure ratio
    pr_lin: jnp.ndarray             # start of the linearised region near 1
    psi_lin: jnp.ndarray            # flow function at pr_lin
    # combustion
    lhv: jnp.ndarray                # J/kg
    hr_tau: jnp.ndarray             # s, PT1 of the heat release
    # mechanics
    inertia: jnp.ndarray            # kg m2
    fric_torque: jnp.ndarray        # N m, running
    fric_torque_stand: jnp.ndarray  # N m, sticking limit at standstill
    prop_k: jnp.ndarray             # N m / (rad/s)^2
    rated_power: jnp.ndarray        # W
    # receivers against lagged load fraction
    rec_load: jnp.ndarray           # (K,)
    rec_p_scav: jnp.ndarray         # (K,)
    rec_t_scav: jnp.ndarray         # (K,)
    rec_p_exh: jnp.ndarray          # (K,)
    rec_t_exh: jnp.ndarray          # (K,)
    rec_tau: jnp.ndarray            # s


def flow_function(pr, kappa):
    """Subcritical nozzle flow function psi(pr) = sqrt(2k/(k-1) (pr^(2/k) - pr^((k+1)/k)))."""
    return np.sqrt(2 * kappa / (kappa - 1) * (pr ** (2 / kappa) - pr ** ((kappa + 1) / kappa)))


def piston_travel(spec: EngineSpec, phi_rad: float) -> float:
    """Piston travel from TDC (m) at a crank angle, for building params in NumPy."""
    g = spec.geometry
    r = g.stroke_mm / 2e3
    lam = r / (g.conrod_mm / 1e3)
    s = math.sin(phi_rad)
    return r * (1 - math.cos(phi_rad)) + r / lam * (1 - math.sqrt(1 - (lam * s) ** 2))


def make_params(spec: EngineSpec, *, dt_s: float = 1e-3, dtype=jnp.float32) -> PlantParams:
    """SI params for one engine. dtype float32 (default) or float64."""
    dtype = jnp.dtype(dtype)
    g, sp, ev, sa, gas = spec.geometry, spec.scavenge_ports, spec.exhaust_valve, spec.start_air, spec.gas
    comb, mech, rec = spec.combustion, spec.mechanics, spec.receivers
    bore = g.bore_mm / 1e3
    r = g.stroke_mm / 2e3
    area = math.pi / 4 * bore ** 2
    vs = area * 2 * r
    k = gas.kappa
    r_gas = gas.gas_constant_j_per_kg_k
    cv = r_gas / (k - 1)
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
        sa_cda=sa.flow_coefficient * math.pi / 4 * (sa.valve_diameter_mm / 1e3) ** 2,
        sa_p=sa.supply_pressure_bar * BAR, sa_t=sa.supply_temperature_c + T0_C,
        kappa=k, gas_r=r_gas, cv=cv, cp=cv + r_gas,
        pr_crit=(2 / (k + 1)) ** (k / (k - 1)), pr_lin=gas.linear_flow_pressure_ratio,
        psi_lin=flow_function(gas.linear_flow_pressure_ratio, k),
        lhv=comb.lhv_diesel_mj_per_kg * 1e6, hr_tau=comb.heat_release_lag_ms / 1e3,
        inertia=mech.inertia_kg_m2, fric_torque=fric(mech.friction_mep_bar),
        fric_torque_stand=fric(mech.friction_mep_standstill_bar), prop_k=prop_k,
        rated_power=spec.engine.rated_power_kw * 1e3,
        rec_load=np.asarray(rec.load_pct) / 100.0,
        rec_p_scav=np.asarray(rec.scavenge_p_bar) * BAR,
        rec_t_scav=np.asarray(rec.scavenge_t_c) + T0_C,
        rec_p_exh=np.asarray(rec.exhaust_p_bar) * BAR,
        rec_t_exh=np.asarray(rec.exhaust_t_c) + T0_C,
        rec_tau=rec.response_time_s,
    )
    return PlantParams(n_cyl=g.cylinders,
                       **{k_: jnp.asarray(np.asarray(v, dtype=np.float64), dtype=dtype)
                          for k_, v in values.items()})
