"""Sensor redundancy: the ECS's view of a measured quantity from its redundant sensors,
and the alarms on them."""
from __future__ import annotations

import jax.numpy as jnp

from .alarms import debounce


def pick(values, valid, idx):
    """Mean of the valid readings among sensors idx (K,); (value, any_valid, disagree)
    where disagree compares the first two when both are valid. values, valid: (S,)."""
    v, ok = values[idx], valid[idx] > 0.5
    n = jnp.sum(ok)
    mean = jnp.sum(jnp.where(ok, v, 0.0)) / jnp.maximum(n, 1)
    spread = jnp.where(jnp.all(ok[:2]), jnp.abs(v[0] - v[1]), 0.0) if idx.shape[0] > 1 else 0.0 * mean
    return mean, n > 0, spread


def redundancy_alarms(valid, idx, spread, tol, timer, period, delay):
    """(disagree, lost, timer): disagreement beyond `tol` for `delay` (both valid; one
    reading cannot be told right from the other, so the ECS keeps their mean and alarms),
    and the loss of any of the sensors (its loop outside the 4-20 mA band)."""
    timer, disagree = debounce(timer, spread > tol, period, delay)
    lost = jnp.any(valid[idx] <= 0.5)
    return disagree, lost, timer
