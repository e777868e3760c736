"""ScenarioParams: what may differ between scenarios of one batch without recompiling:
feedback characteristics, sensor noise, faults and the noise seed. Batched like the state."""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..spec import FEEDBACK_GROUPS, EngineSpec
from .fault_table import FaultSlots, FaultTable, fault_slots, fault_table, target_counts
from .feedback import channel_groups
from .params import PlantParams
from ..jaxmode import entry


@pytree_dataclass
class ScenarioParams:
    """Shapes: N = feedback channels (`feedback.channel_groups`), S = sensors. The feedback
    characteristics are stored per channel as step coefficients, computed once here."""
    seed: jnp.ndarray            # uint32
    fb_delay: jnp.ndarray        # (N,) int32 dead time in steps
    fb_rise: jnp.ndarray         # (N,) lag coefficient 1 - exp(-dt/tau) while rising (1 = no lag)
    fb_fall: jnp.ndarray         # (N,) the same while falling (lubrication: its own fall time)
    fb_step: jnp.ndarray         # (N,) rate limit x dt, signal unit per step (0 = no limit)
    sensor_noise: jnp.ndarray    # (S,) standard deviation, signal unit
    faults: FaultSlots           # the slots as given (F,)
    table: FaultTable            # the same per kind and target, as the step reads them


def _lag(tau_s: float, dt_s: float) -> float:
    return 1.0 - math.exp(-dt_s / tau_s) if tau_s > 0 else 1.0


@entry
def scenario_params(spec: EngineSpec, params: PlantParams, *, seed: int = 0, faults=(),
                    n_slots: int = 8, n_windows: int = 2, feedback: dict | None = None,
                    noise_scale: float = 1.0) -> ScenarioParams:
    """Defaults from the engine file, for the params' step and dtype. `feedback` overrides
    characteristics per group, e.g. {"ev_pos": {"dead_time_ms": 8.0}}; `noise_scale` scales
    every sensor's noise."""
    fb = spec.feedback
    dt = float(params.dt_s)
    dtype = params.dt_s.dtype
    over = feedback or {}
    unknown = set(over) - set(FEEDBACK_GROUPS)
    if unknown:
        raise ValueError(f"feedback: unknown signal group {sorted(unknown)[0]!r}")
    delay, rise, fall, step = [], [], [], []
    for g in FEEDBACK_GROUPS:
        c = getattr(fb, g)
        o = over.get(g, {})
        dead = o.get("dead_time_ms", c.dead_time_ms)
        if not 0 <= dead <= fb.max_dead_time_ms:
            raise ValueError(f"feedback.{g}.dead_time_ms: {dead} outside 0-{fb.max_dead_time_ms} ms")
        delay.append(min(int(round(dead / 1e3 / dt)), params.ring - 1))
        rise.append(_lag(o.get("lag_ms", c.lag_ms) / 1e3, dt))
        # Lubrication pulses rise with the group's lag and decay with their own fall time.
        fall.append(_lag(fb.lube_fall_ms / 1e3, dt) if g == "lube" else rise[-1])
        step.append(o.get("rate_per_s", c.rate_per_s) * dt)
    groups = channel_groups(spec.n_cyl)
    pick = lambda xs: np.asarray(xs)[groups]
    noise = [s.noise * noise_scale for s, _ in spec.sensor_channels()]
    base = ScenarioParams(
        seed=None, fb_delay=np.asarray(pick(delay), np.int32),
        fb_rise=np.asarray(pick(rise), dtype), fb_fall=np.asarray(pick(fall), dtype),
        fb_step=np.asarray(pick(step), dtype), sensor_noise=np.asarray(noise, dtype), faults=None, table=None)
    return with_faults(base, params, seed=seed, faults=faults, n_slots=n_slots, n_windows=n_windows)


def with_faults(base: ScenarioParams, params: PlantParams, *, seed: int = 0, faults=(), n_slots: int = 8,
                n_windows: int = 2) -> ScenarioParams:
    """base with this seed and these fault tuples (`scenario_params`): a batch of scenarios
    with the engine file's feedback and noise builds those once and this per scenario."""
    dtype = params.dt_s.dtype
    return with_seed(dataclasses.replace(base, faults=fault_slots(faults, n_slots, dtype),
                                         table=fault_table(faults, target_counts(params), n_windows, dtype,
                                                           n_breaks=2 * n_slots)), seed)


def with_seed(sp: ScenarioParams, seed: int) -> ScenarioParams:
    """sp with this seed (its noise's counter base, modulo 2^32)."""
    return dataclasses.replace(sp, seed=seed_leaf(seed))


def seed_leaf(seed: int) -> np.ndarray:
    """A scenario's seed as its params hold it: uint32, modulo 2^32."""
    return np.asarray(np.uint32(seed % 2 ** 32))
