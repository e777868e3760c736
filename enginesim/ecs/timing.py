"""Injection and exhaust valve timing from load (the fuel command, a fraction of rated).

Estimates for the class, not public maps: injection advanced by up to 1.5 deg at part load
to hold the firing pressure up, none at full load (pmax at its limit) nor near idle and on
the start (at 10 rpm one degree is 17 ms, so an advance there is a large lead in time);
the exhaust valve opens later and closes earlier at low load (more expansion, more
compression for ignition), at the engine file's nominal angles at full load.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..plant.fastmath import interp

SOI_LOAD = (0.0, 0.25, 0.5, 0.75, 1.0)
SOI_ADVANCE_DEG = (0.0, 1.0, 1.5, 1.0, 0.0)     # estimate
EVO_LATE_DEG = 3.0                              # estimate, at zero load
EVC_EARLY_DEG = 6.0                             # estimate, at zero load


def soi_shift_deg(load):
    """Start-of-injection shift (deg, negative = earlier) from the load map."""
    load = jnp.clip(load, 0.0, 1.0)
    return -interp(load, jnp.asarray(SOI_LOAD, load.dtype), jnp.asarray(SOI_ADVANCE_DEG, load.dtype))


def exhaust_shift_deg(load):
    """(opening, closing) shifts from the nominal angles (deg, positive = later)."""
    low = 1.0 - jnp.clip(load, 0.0, 1.0)
    return EVO_LATE_DEG * low, -EVC_EARLY_DEG * low
