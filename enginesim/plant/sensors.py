"""Stage 6, sensors: what the ECS sees. Each sensor reads one entry of the signal bank on
a 4-20 mA loop over [lo, hi], with seeded noise and the sensor faults of the scenario."""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from . import fault_table as flt
from .fastmath import erfinv, take
from .params import PlantParams
from .scenario_arrays import ScenarioParams


def _mix(x):
    """A 32-bit integer hash (lowbias32): counter-based noise, so a reading depends only on
    (seed, step, sensor), never on the chunking or the batch it runs in."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def normal(seed, step, n: int, dtype):
    """n standard normal samples for this (seed, step): the inverse normal CDF of one hashed
    counter each (sqrt(2) erfinv(2u - 1), `fastmath.erfinv`): one hash and one erfinv,
    cheaper than Box-Muller's two hashes, log, sqrt and cos (docs/performance.md)."""
    i = jnp.arange(n, dtype=jnp.uint32)
    k = (seed.astype(jnp.uint32) * jnp.uint32(0x9E3779B9) + step.astype(jnp.uint32) * jnp.uint32(0x85EBCA6B)
         + i * jnp.uint32(0xC2B2AE35))
    # 2u - 1 on the odd multiples of 2^-23 in (-1, 1): exact in float32, symmetric, |z| < 5.3
    x = (2.0 * (_mix(k) >> 9).astype(dtype) + 1.0) * (1.0 / 8388608.0) - 1.0
    return math.sqrt(2.0) * erfinv(x)


def with_noise(params: PlantParams, scen: ScenarioParams, state):
    """The state with `noise` set to this step's draws, normal(seed, step). The step reads
    the draws from its state and leaves the next step's in the new one, so that they are a
    fusion of their own (vector code); fused into the sensor fusion they make all of it
    scalar code. Part of `step.prime`."""
    return dataclasses.replace(state, noise=normal(scen.seed, state.step, len(params.sensor_src), state.noise.dtype))


def sense(params: PlantParams, scen: ScenarioParams, f: flt.FaultRow, t, z, bank, held):
    """bank (N_sig,) true and feedback signals; f the step's faults at time t; z (S,) this
    step's standard normal draws (`with_noise`); held (S,) the previous readings.
    Returns (sensed (S,), valid (S,) as 0/1, held (S,))."""
    value = take(bank, params.sensor_src)
    loss, _ = f.active(flt.SENSOR_LOSS)
    stuck, _ = f.active(flt.SENSOR_STUCK)
    _, offset = f.active(flt.SENSOR_OFFSET)
    _, extra_noise = f.active(flt.SENSOR_NOISE)
    # the fault terms only where they are not zero, so that a zero row gives the bits of
    # no fault terms at all (-0.0 + 0.0 is +0.0): `step.with_fault_row` counts on that
    shift = offset + f.drift(t)
    sigma = jnp.where(extra_noise != 0.0, scen.sensor_noise + extra_noise, scen.sensor_noise)
    reading = jnp.where(shift != 0.0, value + shift, value) + z * sigma
    reading = jnp.where(stuck, held, reading)
    # The 4-20 mA loop in engineering units (no round trip through mA, which would only add
    # rounding): the loop saturates at 0 and 24 mA, the ECS flags readings outside
    # 3.8-20.5 mA, and a lost sensor reads 0 mA.
    sensed = jnp.where(loss, params.sensor_min, jnp.clip(reading, params.sensor_min, params.sensor_max))
    valid = (~loss & (reading >= params.valid_lo) & (reading <= params.valid_hi)).astype(value.dtype)
    return sensed, valid, reading
