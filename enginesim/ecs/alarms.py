"""Alarms: a fixed, named vector of level signals (on while the condition stands, or from
detection to reset where it latches), so a recorder turns their edges into events."""
from __future__ import annotations

import jax.numpy as jnp

from ..spec import EngineSpec


def alarm_names(spec: EngineSpec) -> tuple[str, ...]:
    """The alarm vector's names for an engine: fixed per engine (its CCMs and cylinders,
    gas alarms on dual-fuel engines only)."""
    names = ["speed_pickup_disagree", "speed_pickup_lost", "rail_sensor_disagree", "rail_sensor_lost"]
    names += [f"ccm_{k + 1}_lost" for k in range(spec.ccm.count)]
    names += ["rail_control_takeover"]
    names += [f"cylinder_{i + 1}_cut_out" for i in range(spec.n_cyl)]
    names += ["slowdown", "overspeed", "pickup_loss_shutdown", "start_retry", "start_failed"]
    if spec.dual_fuel:
        names += ["pilot_rail_sensor_disagree", "pilot_rail_sensor_lost", "gas_trip"]
    return tuple(names)


def debounce(timer, cond, period, delay):
    """A condition that must stand for `delay` before it counts, and stops counting as soon
    as it clears (noise cannot hold an alarm on). Returns (timer, on)."""
    timer = jnp.where(cond, timer + period, 0.0)
    return timer, cond & (timer >= delay - 0.5 * period)


def latch(old, detect, reset):
    """On from detection until reset."""
    return (old | detect) & ~reset
