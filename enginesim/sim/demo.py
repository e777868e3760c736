"""The demo: a bundled engine at a fixed fuel input, run until it settles on the propeller
curve, and its steady state (no controller involved)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import plant
from ..plant.mechanics import friction_torque
from ..plant.params import BAR, RPM
from ..spec import EngineSpec
from ..jaxmode import entry
from .schema import FUEL_MODES


@dataclass(frozen=True)
class SteadyState:
    engine: str
    mode: str
    dt_s: float
    batch: int
    fuel_g_per_cycle: tuple[float, float, float]   # per cylinder: main, pilot, gas
    speed_rpm: float
    speed_ripple_rpm: float      # max - min over the last revolution samples
    indicated_power_kw: float
    brake_power_kw: float
    pmax_bar: tuple[float, ...]
    pmax_deg: tuple[float, ...]
    imep_bar: tuple[float, ...]
    indicated_efficiency: float
    bsfc_g_per_kwh: float        # diesel equivalent (fuel energy / diesel LHV)
    gas_energy_share: float
    rail_p_bar: float
    rail_range_bar: tuple[float, float]   # min, max over the last revolution's records
    heat_ratio: tuple[float, float, float]   # released heat / (fuel x LHV): main, pilot, gas
    fcv_pct: float
    injection_ms: float          # main injection command duration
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
            f"engine {self.engine}, {self.mode} mode, fixed fuel per cylinder and cycle: main "
            f"{self.fuel_g_per_cycle[0]:.1f} g, pilot {self.fuel_g_per_cycle[1]:.2f} g, gas "
            f"{self.fuel_g_per_cycle[2]:.1f} g; propeller load, dt {self.dt_s * 1e3:g} ms, no ECS",
            f"  speed            {self.speed_rpm:8.2f} rpm (ripple {self.speed_ripple_rpm:.2f} rpm)",
            f"  indicated power  {self.indicated_power_kw:8.0f} kW   brake power {self.brake_power_kw:8.0f} kW",
            f"  pmax             {f(self.pmax_bar, '6.1f')} bar",
            f"  pmax angle       {f(self.pmax_deg, '6.1f')} deg after TDC",
            f"  IMEP             {f(self.imep_bar, '6.2f')} bar",
            f"  indicated efficiency {100 * self.indicated_efficiency:5.1f} %   "
            f"BSFC {self.bsfc_g_per_kwh:5.1f} g/kWh (diesel equivalent)   gas share "
            f"{100 * self.gas_energy_share:4.1f} %   scavenge air {self.scav_p_bar:.2f} bar",
            f"  rail             {self.rail_p_bar:8.1f} bar ({self.rail_range_bar[0]:.0f}-"
            f"{self.rail_range_bar[1]:.0f} over a revolution) at FCV {self.fcv_pct:5.1f} %, "
            f"main injection {self.injection_ms:5.1f} ms",
            f"  torque: induced {self.torque_ind_knm:7.1f} kNm = friction {self.torque_fric_knm:6.1f}"
            f" + propeller {self.torque_load_knm:7.1f} kNm  (balance error {100 * self.torque_balance_error:+.2f} %)",
            f"  compile {self.compile_s:.2f} s, run {self.run_s:.2f} s for {self.steps} steps x {self.batch} "
            f"scenarios = {self.scenario_steps_per_s:,.0f} scenario-steps/s "
            f"({self.steps * self.dt_s * self.batch / self.run_s:,.0f}x real time)",
        ])


class Program(NamedTuple):
    compiled: object        # the AOT-compiled chunk: compiled(*args) -> ((state, ctrl, inputs), records)
    args: tuple
    params: plant.PlantParams
    every: int              # steps per record
    steps: int
    compile_s: float


@entry
def fixed_fuel_program(spec: EngineSpec, *, seconds: float, dt_s: float = 1e-3, fuel_kg: float | None = None,
                       mode: str = "diesel", batch: int = 1, dtype=jnp.float32) -> Program:
    """The compiled fixed-fuel run the demo and the benchmarks time: warm at rated speed,
    `batch` copies, one record every 10 ms, the compile timed apart from the run."""
    rated = spec.rated_fuel_kg_per_cycle
    gas = mode == "gas"
    main = 0.0 if gas else (rated if fuel_kg is None else fuel_kg)
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    scen = plant.scenario_params(spec, params)
    state = plant.init_state(params, speed_rpm=spec.engine.rated_speed_rpm, gas=gas)
    inputs = plant.nominal_inputs(spec, gas=gas, dtype=dtype)
    ctrl = plant.fixed_fuel(spec, main, pilot_kg=0.01 * rated if gas else 0.0, dtype=dtype)
    if batch > 1:
        scen, state, inputs, ctrl = (plant.stack([x] * batch) for x in (scen, state, inputs, ctrl))
    every = max(1, int(round(0.01 / dt_s)))
    n_rec = int(round(seconds / dt_s)) // every
    fn = plant.run_chunk_batch if batch > 1 else plant.run_chunk
    args = (params, scen, state, inputs, ctrl)
    t0 = time.perf_counter()
    compiled = fn.lower(*args, n_records=n_rec, every=every, control=plant.fixed_fuel_control).compile()
    return Program(compiled, args, params, every, n_rec * every, time.perf_counter() - t0)


@entry
def steady_state(spec: EngineSpec, *, seconds: float = 40.0, dt_s: float = 1e-3,
                 fuel_kg: float | None = None, mode: str = "diesel", batch: int = 1,
                 dtype=jnp.float32) -> SteadyState:
    """Run the engine warm from rated speed and report the last completed cycle.

    diesel: a fixed main fuel mass per cycle (default: rated fuel for the file's estimated
    BSFC). gas (dual-fuel only): the file's nominal gas admission window at its nominal
    supply pressure, with pilot fuel at 1 % of the rated fuel. Injection durations come from
    the injector map at the current rail pressure; a PI holds the rails at nominal pressure
    (`plant.FixedFuel`, not the reference ECS)."""
    if mode not in FUEL_MODES:
        raise ValueError(f"mode: expected diesel or gas, got {mode!r}")
    if mode == "gas" and not spec.dual_fuel:
        raise ValueError(f"mode: {spec.name} is not a dual-fuel engine")
    run = fixed_fuel_program(spec, seconds=seconds, dt_s=dt_s, fuel_kg=fuel_kg, mode=mode,
                             batch=batch, dtype=dtype)
    params, every, compile_s = run.params, run.every, run.compile_s
    t0 = time.perf_counter()
    (final, _, final_inputs), rec = run.compiled(*run.args)
    jax.block_until_ready(final)
    run_s = time.perf_counter() - t0
    if batch > 1:
        final, rec, final_inputs = (jax.tree.map(lambda x: x[0], t) for t in (final, rec, final_inputs))
    c = final.cycle
    rev_samples = int(math.ceil(2 * math.pi / max(float(final.omega), 1e-6) / (every * dt_s)))
    omegas = np.asarray(rec.omega, dtype=np.float64)[-rev_samples:]
    omega = float(omegas.mean())
    imep = np.asarray(c.last_imep, dtype=np.float64)
    vs = float(params.swept_volume)
    # Cycle-mean induced torque from IMEP: the p_scav term integrates to zero over a cycle.
    m_ind = imep.sum() * vs / (2 * math.pi)
    m_load = float(params.prop_k) * float(np.mean(omegas ** 2))
    p_brake = m_load * omega
    fuel = np.asarray(c.last_fuel, dtype=np.float64).sum(axis=0)          # main, pilot, gas
    fuel_energy = fuel * np.asarray(params.lhvs, dtype=np.float64)
    energy = float(np.sum(fuel_energy))
    lhv_d = float(params.lhvs[0])
    rails = np.asarray(rec.rail_p, dtype=np.float64)[-rev_samples:]
    heat = np.asarray(c.last_heat, dtype=np.float64).sum(axis=0)
    cycles_per_s = omega / (2 * math.pi)
    return SteadyState(
        engine=spec.name, mode=mode, dt_s=dt_s, batch=batch,
        fuel_g_per_cycle=tuple(fuel / spec.n_cyl * 1e3),
        speed_rpm=omega / RPM, speed_ripple_rpm=float(np.ptp(omegas) / RPM),
        indicated_power_kw=m_ind * omega / 1e3, brake_power_kw=p_brake / 1e3,
        pmax_bar=tuple(np.asarray(c.last_pmax, dtype=float) / BAR),
        pmax_deg=tuple(np.degrees(np.asarray(c.last_pmax_angle, dtype=float))),
        imep_bar=tuple(imep / BAR),
        indicated_efficiency=float(imep.sum() * vs / energy),
        bsfc_g_per_kwh=energy / lhv_d * cycles_per_s * 3.6e9 / p_brake,
        gas_energy_share=float(fuel[2] * float(params.lhvs[2]) / energy),
        rail_p_bar=float(final.rail_p) / BAR,
        rail_range_bar=(float(rails.min()) / BAR, float(rails.max()) / BAR),
        heat_ratio=tuple(float(h / f) if f > 0 else float("nan") for h, f in zip(heat, fuel_energy)),
        fcv_pct=float(np.mean(final_inputs.fcv_pct)),
        injection_ms=float(np.mean(final_inputs.inj_dur)) * 1e3,
        torque_ind_knm=m_ind / 1e3, torque_fric_knm=float(friction_torque(params, omega)) / 1e3,
        torque_load_knm=m_load / 1e3,
        scav_p_bar=float(jnp.interp(final.load, params.rec_load, params.rec_p_scav)) / BAR,
        compile_s=compile_s, run_s=run_s, steps=run.steps,
    )
