"""The demo: a bundled engine at a fixed fuel input, run until it settles on the propeller
curve, and its steady state (no controller involved)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from . import plant
from .plant.params import BAR, RPM
from .spec import EngineSpec


@dataclass(frozen=True)
class SteadyState:
    engine: str
    dt_s: float
    batch: int
    fuel_g_per_cycle: float
    speed_rpm: float
    speed_ripple_rpm: float      # max - min over the last revolution samples
    indicated_power_kw: float
    brake_power_kw: float
    pmax_bar: tuple[float, ...]
    pmax_deg: tuple[float, ...]
    imep_bar: tuple[float, ...]
    indicated_efficiency: float
    bsfc_g_per_kwh: float
    torque_ind_knm: float        # cycle mean, from IMEP
    torque_fric_knm: float
    torque_load_knm: float
    scav_p_bar: float
    compile_s: float
    run_s: float
    steps: int

    @property
    def torque_balance_error(self) -> float:
        """(M_ind - M_fric - M_load) / M_ind at the mean speed."""
        return (self.torque_ind_knm - self.torque_fric_knm - self.torque_load_knm) / self.torque_ind_knm

    @property
    def scenario_steps_per_s(self) -> float:
        return self.steps * self.batch / self.run_s

    def report(self) -> str:
        f = lambda xs, fmt: " ".join(format(x, fmt) for x in xs)
        return "\n".join([
            f"engine {self.engine}: fixed fuel {self.fuel_g_per_cycle:.1f} g/cylinder/cycle, "
            f"propeller load, dt {self.dt_s * 1e3:g} ms, no controller",
            f"  speed            {self.speed_rpm:8.2f} rpm (ripple {self.speed_ripple_rpm:.2f} rpm)",
            f"  indicated power  {self.indicated_power_kw:8.0f} kW   brake power {self.brake_power_kw:8.0f} kW",
            f"  pmax             {f(self.pmax_bar, '6.1f')} bar",
            f"  pmax angle       {f(self.pmax_deg, '6.1f')} deg after TDC",
            f"  IMEP             {f(self.imep_bar, '6.2f')} bar",
            f"  indicated efficiency {100 * self.indicated_efficiency:5.1f} %   "
            f"BSFC {self.bsfc_g_per_kwh:5.1f} g/kWh   scavenge air {self.scav_p_bar:.2f} bar",
            f"  torque: induced {self.torque_ind_knm:7.1f} kNm = friction {self.torque_fric_knm:6.1f}"
            f" + propeller {self.torque_load_knm:7.1f} kNm  (balance error {100 * self.torque_balance_error:+.2f} %)",
            f"  compile {self.compile_s:.2f} s, run {self.run_s:.2f} s for {self.steps} steps x {self.batch} "
            f"scenarios = {self.scenario_steps_per_s:,.0f} scenario-steps/s "
            f"({self.steps * self.dt_s * self.batch / self.run_s:,.0f}x real time)",
        ])


def steady_state(spec: EngineSpec, *, seconds: float = 40.0, dt_s: float = 1e-3,
                 fuel_kg: float | None = None, batch: int = 1, dtype=jnp.float32) -> SteadyState:
    """Run the engine warm from rated speed at a fixed fuel mass per cycle (default: the
    rated fuel for the engine file's estimated BSFC) and report the last completed cycle."""
    fuel = spec.rated_fuel_kg_per_cycle if fuel_kg is None else fuel_kg
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    state = plant.init_state(params, speed_rpm=spec.engine.rated_speed_rpm)
    inputs = plant.nominal_inputs(spec, fuel_kg=fuel, dtype=dtype)
    if batch > 1:
        state = plant.stack([state] * batch)
        inputs = plant.stack([inputs] * batch)
    every = max(1, int(round(0.01 / dt_s)))
    n_rec = int(round(seconds / dt_s)) // every
    fn = plant.run_chunk_batch if batch > 1 else plant.run_chunk
    t0 = time.perf_counter()
    compiled = fn.lower(params, state, inputs, n_records=n_rec, every=every).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    final, rec = compiled(params, state, inputs)
    jax.block_until_ready(final)
    run_s = time.perf_counter() - t0
    if batch > 1:
        final = jax.tree.map(lambda x: x[0], final)
        rec = jax.tree.map(lambda x: x[0], rec)
    c = final.cycle
    rev_samples = int(math.ceil(2 * math.pi / max(float(final.omega), 1e-6) / (every * dt_s)))
    omegas = np.asarray(rec.omega, dtype=np.float64)[-rev_samples:]
    omega = float(omegas.mean())
    speeds = omegas / RPM
    imep = np.asarray(c.last_imep, dtype=np.float64)
    vs = float(params.swept_volume)
    # Cycle-mean induced torque from IMEP: the p_scav term integrates to zero over a cycle.
    m_ind = imep.sum() * vs / (2 * math.pi)
    m_load = float(params.prop_k) * float(np.mean(omegas ** 2))
    p_ind = m_ind * omega
    fuel_energy = float(np.sum(c.last_fuel)) * float(params.lhv)
    p_brake = m_load * omega
    fuel_rate = float(np.sum(c.last_fuel)) * omega / (2 * math.pi)
    p_scav = float(jnp.interp(final.load, params.rec_load, params.rec_p_scav))
    return SteadyState(
        engine=spec.name, dt_s=dt_s, batch=batch, fuel_g_per_cycle=fuel * 1e3,
        speed_rpm=float(speeds.mean()), speed_ripple_rpm=float(np.ptp(speeds)),
        indicated_power_kw=p_ind / 1e3, brake_power_kw=p_brake / 1e3,
        pmax_bar=tuple(np.asarray(c.last_pmax, dtype=float) / BAR),
        pmax_deg=tuple(np.degrees(np.asarray(c.last_pmax_angle, dtype=float))),
        imep_bar=tuple(imep / BAR),
        indicated_efficiency=float(imep.sum() * vs / fuel_energy),
        bsfc_g_per_kwh=fuel_rate * 3.6e9 / p_brake,
        torque_ind_knm=m_ind / 1e3, torque_fric_knm=float(params.fric_torque) / 1e3,
        torque_load_knm=m_load / 1e3, scav_p_bar=p_scav / BAR,
        compile_s=compile_s, run_s=run_s, steps=n_rec * every,
    )
