"""Cylinder balancing: per revolution, move each cylinder's start of injection so its
firing pressure approaches the mean (earlier injection, higher pmax), within limits."""
from __future__ import annotations

import jax.numpy as jnp


def balance(corr, seen, pmax_bar, cycles, enabled, gain_deg_per_bar=0.03, limit_deg=4.0):
    """corr (C,) deg SOI corrections, seen: the cycle count already used; pmax_bar and
    cycles (C,) from the signal processor. Returns (corr, seen). Disabled: corrections
    stay where they are (the ECS keeps the learnt offsets)."""
    new = jnp.min(cycles)
    fresh = enabled & (new > seen) & (new >= 1)
    step = gain_deg_per_bar * (pmax_bar - jnp.mean(pmax_bar))
    corr = jnp.where(fresh, jnp.clip(corr + step, -limit_deg, limit_deg), corr)
    return corr, jnp.maximum(seen, new)
