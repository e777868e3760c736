"""Rail pressure control: setpoint from load, PI on the pump FCVs."""
from __future__ import annotations

import jax.numpy as jnp


def rail_setpoint_bar(load, low=600.0, high=1000.0):
    """600 bar at low load to 1000 bar at full load (linear in the fuel command)."""
    return low + (high - low) * jnp.clip(load, 0.0, 1.0)


def rail_owner(owner, dead_s, host_alive, backup_alive, period, takeover_s):
    """Which CCM runs the rail pressure controller: the host (0) while it lives; the backup
    (1) once the host has been dead for `takeover_s` (the detection delay); back to the
    host when it returns. Returns (owner, dead_s, controller running)."""
    dead_s = jnp.where(host_alive, 0.0, dead_s + period)
    owner = jnp.where(host_alive, 0, jnp.where(dead_s >= takeover_s, 1, owner))
    running = jnp.where(owner == 0, host_alive, backup_alive)
    return owner, dead_s, running


def rail_pi(integ, p_bar, set_bar, kp, ki, dt):
    """FCV position (%) and integrator; integrator clamped to the valve range."""
    err = set_bar - p_bar
    integ = jnp.clip(integ + ki * err * dt, 0.0, 100.0)
    return jnp.clip(integ + kp * err, 0.0, 100.0), integ
