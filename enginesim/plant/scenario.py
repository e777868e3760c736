"""ScenarioParams: what may differ between scenarios of one batch without recompiling:
feedback characteristics, sensor noise, faults and the noise seed. Batched like the state."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..spec import SIGNALS_CYLINDER, EngineSpec
from .faults import FaultSlots, fault_slots

FEEDBACK_GROUPS = ("ev_pos", "gav_pos", "lube", "servo_oil", "scav", "exh_rec", "tc_speed", "exh_temp")


@pytree_dataclass
class ScenarioParams:
    """Shapes: G = len(FEEDBACK_GROUPS), S = sensors."""
    seed: jnp.ndarray            # uint32
    fb_delay: jnp.ndarray        # (G,) int32 dead time in steps
    fb_tau: jnp.ndarray          # (G,) s, first-order lag (0 = none)
    fb_rate: jnp.ndarray         # (G,) signal unit per s (0 = no limit)
    sensor_noise: jnp.ndarray    # (S,) standard deviation, signal unit
    faults: FaultSlots


def scenario_params(spec: EngineSpec, *, dt_s: float = 1e-3, seed: int = 0, faults=(),
                    n_slots: int = 8, feedback: dict | None = None, noise_scale: float = 1.0,
                    dtype=jnp.float32) -> ScenarioParams:
    """Defaults from the engine file. `feedback` overrides characteristics per group, e.g.
    {"ev_pos": {"dead_time_ms": 8.0}}; `noise_scale` scales every sensor's noise."""
    fb = spec.feedback
    over = feedback or {}
    unknown = set(over) - set(FEEDBACK_GROUPS)
    if unknown:
        raise ValueError(f"feedback: unknown signal group {sorted(unknown)[0]!r}")
    delay, tau, rate = [], [], []
    for g in FEEDBACK_GROUPS:
        c = getattr(fb, g)
        o = over.get(g, {})
        dead = o.get("dead_time_ms", c.dead_time_ms)
        if not 0 <= dead <= fb.max_dead_time_ms:
            raise ValueError(f"feedback.{g}.dead_time_ms: {dead} outside 0-{fb.max_dead_time_ms} ms")
        delay.append(int(round(dead / 1e3 / dt_s)))
        tau.append(o.get("lag_ms", c.lag_ms) / 1e3)
        rate.append(o.get("rate_per_s", c.rate_per_s))
    noise = []
    for s in spec.sensors:
        noise += [s.noise * noise_scale] * (spec.n_cyl if s.signal in SIGNALS_CYLINDER else 1)
    return ScenarioParams(
        seed=jnp.asarray(np.uint32(seed % 2 ** 32)), fb_delay=jnp.asarray(delay, jnp.int32),
        fb_tau=jnp.asarray(tau, dtype), fb_rate=jnp.asarray(rate, dtype),
        sensor_noise=jnp.asarray(noise, dtype), faults=fault_slots(faults, n_slots, dtype))
