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


def interval_speed(ring, turned_deg, period, interval_deg):
    """The mean speed over the last firing interval (`interval_deg`, 360 deg / cylinders),
    what an ECS measures from its crank-angle pickups, free of the firing ripple, updated
    every ECS period: a sliding window over the angle turned in each of the last K periods.

    ring (K,): those angles (deg), latest first; NaN for a period without a valid pickup.
    turned_deg: this period's. The window reaches back to where the angles add up to
    `interval_deg`, the oldest period's share interpolated. Returns (ring, rpm, measured):
    the new ring; the interval's mean speed in rpm, signed as the rotation; measured False
    where the last K periods turned through less than the interval (standstill, a slow
    start) or a period within it had no valid pickup."""
    ring = jnp.concatenate([jnp.reshape(turned_deg, (1,)).astype(ring.dtype), ring[:-1]])
    w = jnp.abs(ring)
    total = jnp.cumsum(w)                      # NaN from a period without a pickup onwards
    crossed = total >= interval_deg
    measured = jnp.any(crossed)
    j = jnp.argmax(crossed)
    wj = w[j]
    frac = (interval_deg - (total[j] - wj)) / jnp.where(wj > 0.0, wj, 1.0)
    t = (j.astype(ring.dtype) + frac) * period
    inside = jnp.arange(ring.shape[0]) <= j
    sign = jnp.where(jnp.sum(jnp.where(inside, ring, 0.0)) < 0.0, -1.0, 1.0)
    rpm = jnp.where(measured, sign * interval_deg / (6.0 * jnp.where(measured, t, 1.0)), jnp.nan)
    return ring, rpm, measured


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
