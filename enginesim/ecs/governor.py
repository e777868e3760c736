"""Speed governor: PI with anti-windup, start fuel limit and a torque (fuel-vs-speed) limiter.
Fuel command as a fraction of the rated fuel per cycle."""
from __future__ import annotations

import jax.numpy as jnp


def governor(integ, speed_rel, setpoint_rel, limit, kp, ki, dt):
    """integ: integrator state (fuel fraction). speed and setpoint relative to rated.
    Returns (fuel command, integrator): the integrator stops where the output saturates."""
    err = setpoint_rel - speed_rel
    raw = integ + kp * err
    fuel = jnp.clip(raw, 0.0, limit)
    winding = ((raw >= limit) & (err > 0)) | ((raw <= 0.0) & (err < 0))
    integ = jnp.where(winding, integ, integ + ki * err * dt)
    return fuel, jnp.clip(integ, 0.0, limit)


def torque_limit(speed_rel, base=0.45, slope=0.75):
    """Fuel limit rising with speed (an estimate of the usual torque limiter shape)."""
    return jnp.clip(base + slope * speed_rel, 0.0, 1.1)


def slowdown_setpoint(setpoint_rpm, request, slowdown_rpm):
    """The speed setpoint the governor follows: the ordered one, limited to the slowdown
    speed while a slowdown is requested (the order itself is kept for when it clears)."""
    return jnp.where(request, jnp.minimum(setpoint_rpm, slowdown_rpm), setpoint_rpm)
