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


def angle_speed(values, valid, idx, prev, prev_ok, period):
    """The speed the crank-angle pickups idx (2,) show: the angle each turned through since
    the last ECS period (wrapped to +-180 deg), mean of those valid now and then, in rpm
    (deg/s / 6). Returns (rpm, ok, angles (2,), valid (2,)): the last two are the next
    period's prev and prev_ok. A stuck pickup reads 0 rpm: only `vote` uses this, and only
    where it agrees with one of the speed pickups."""
    a, ok = values[idx], valid[idx] > 0.5
    turned = jnp.remainder(a - prev + 180.0, 360.0) - 180.0
    both = ok & prev_ok
    n = jnp.sum(both)
    rpm = jnp.sum(jnp.where(both, turned, 0.0)) / jnp.maximum(n, 1) / (6.0 * period)
    return rpm, n > 0, a, ok


def vote(mean, spread, values, idx, third, third_ok, tol):
    """Two readings that disagree beyond tol (spread, from `pick`) and a third opinion: the
    reading nearer the third where it lies within tol of it (two out of three agree),
    else the mean (no two agree: keep the mean and alarm, as without a third)."""
    v = values[idx]
    near = jnp.where(jnp.abs(v[0] - third) <= jnp.abs(v[1] - third), v[0], v[1])
    return jnp.where((spread > tol) & third_ok & (jnp.abs(near - third) <= tol), near, mean)


def redundancy_alarms(valid, idx, spread, tol, timer, period, delay):
    """(disagree, lost, timer): disagreement beyond `tol` for `delay` (both valid; alarmed
    whether or not a third opinion settles which reading governs, see `vote`), and the
    loss of any of the sensors (its loop outside the 4-20 mA band)."""
    timer, disagree = debounce(timer, spread > tol, period, delay)
    lost = jnp.any(valid[idx] <= 0.5)
    return disagree, lost, timer
