"""Rail pressure control: setpoint from load, PI on the pump FCVs."""
from __future__ import annotations

import jax.numpy as jnp


def rail_setpoint_bar(load, low=600.0, high=1000.0):
    """600 bar at low load to 1000 bar at full load (linear in the fuel command)."""
    return low + (high - low) * jnp.clip(load, 0.0, 1.0)


def rail_pi(integ, p_bar, set_bar, kp, ki, dt):
    """FCV position (%) and integrator; integrator clamped to the valve range."""
    err = set_bar - p_bar
    integ = jnp.clip(integ + ki * err * dt, 0.0, 100.0)
    return jnp.clip(integ + kp * err, 0.0, 100.0), integ
