"""Stage 5, feedback: signals generated from configurable characteristics (paper sec.
"Modular approach"): a dead time, a first-order lag and a rate limit per signal group,
from the per-scenario ScenarioParams so they change without recompiling."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .params import PlantParams
from .scenario import FEEDBACK_GROUPS, ScenarioParams

LUBE = FEEDBACK_GROUPS.index("lube")


def channel_groups(n_cyl: int) -> np.ndarray:
    """Group of each feedback channel: ev_pos, gav_pos, lube (C each), servo_oil, scav,
    exh_rec, tc_speed (1 each), exh_temp (C)."""
    return np.array([0] * n_cyl + [1] * n_cyl + [2] * n_cyl + [3, 4, 5, 6] + [7] * n_cyl, np.int32)


def feedback_step(params: PlantParams, scen: ScenarioParams, ring, out, step, raw):
    """ring (D, N), out (N,), raw (N,) this step's undelayed values. Returns (ring, out).

    Before a channel has `delay` steps of history it reads the first raw value, and the
    first step starts every output at its raw value (a warm start, not a ramp from zero)."""
    groups = channel_groups(params.n_cyl)
    d = params.ring
    slot = jnp.mod(step, d)
    ring = ring.at[slot].set(raw)
    delay = scen.fb_delay[groups]
    delayed = ring[jnp.mod(jnp.maximum(step - delay, 0), d), jnp.arange(raw.shape[0])]
    tau = scen.fb_tau[groups]
    # Lubrication pulses rise with the group's lag and decay with their own fall time.
    tau = jnp.where((groups == LUBE) & (delayed < out), params.lube_fall_tau, tau)
    a = jnp.where(tau > 0.0, 1.0 - jnp.exp(-params.dt_s / jnp.maximum(tau, 1e-12)), 1.0)
    lagged = out + a * (delayed - out)
    rate = scen.fb_rate[groups] * params.dt_s
    limited = jnp.where(rate > 0.0, out + jnp.clip(lagged - out, -rate, rate), lagged)
    return ring, jnp.where(step == 0, raw, limited)
