"""The start sequence and the engine modes, with start failure detection and retry.

The start order is a level (the telegraph out of stop), so a failed start cannot be told
from the same order still standing: after the last attempt fails the sequence disarms and
waits for the order to be withdrawn (start false or stop) and given again.
"""
from __future__ import annotations

import jax.numpy as jnp

from .._pytree import pytree_dataclass

UNKNOWN, STOPPED, AIR, FIRING, RUNNING, SHUTDOWN, START_WAIT = -1, 0, 1, 2, 3, 4, 5
MODE_NAMES = {UNKNOWN: "unknown", STOPPED: "stopped", AIR: "starting_air", FIRING: "firing",
              RUNNING: "running", SHUTDOWN: "shutdown", START_WAIT: "start_wait"}


@pytree_dataclass
class StartLimits:
    """Speeds and times of the start sequence (scalars)."""
    firing_rpm: jnp.ndarray          # fuel released above this speed on air
    air_cut_rpm: jnp.ndarray         # start air cut, governor takes over
    min_inject_bar: jnp.ndarray      # no fuel release below this rail pressure
    air_limit_s: jnp.ndarray         # on air without reaching firing speed: attempt failed
    fire_limit_s: jnp.ndarray        # fuel released without reaching the air-cut speed: failed
    retry_wait_s: jnp.ndarray        # air and fuel cut this long between attempts
    max_attempts: jnp.ndarray        # int32


@pytree_dataclass
class Sequence:
    """Where the sequence stands (one scenario)."""
    mode: jnp.ndarray                # int32, see MODE_NAMES
    t_mode: jnp.ndarray              # s in the current mode
    attempts: jnp.ndarray            # int32, start attempts of the current start order
    armed: jnp.ndarray               # bool: a standing start order may begin a start
    failed: jnp.ndarray              # bool: the last start order failed every attempt


def advance_sequence(q: Sequence, lim: StartLimits, start_req, stop, speed, rail_bar, overspeed,
                     pickups_lost, period) -> Sequence:
    """One ECS period. start_req: a start order stands (start and not stop); stop: the
    stop order (bools). Overspeed shuts down in any mode, the loss of every speed pickup
    in any mode but stopped; a shutdown holds until the stop order with the cause gone."""
    stayed = lambda m: (q.mode == m)
    elapsed = q.t_mode + period
    # times are sums of periods: half a period of slack keeps float32 rounding from
    # moving a limit by one period
    past = lambda limit: elapsed >= limit - 0.5 * period
    m = jnp.where(q.mode == UNKNOWN, jnp.where(speed > lim.air_cut_rpm, RUNNING, STOPPED), q.mode)
    begin = (m == STOPPED) & start_req & q.armed
    attempts = jnp.where(begin, 1, q.attempts)
    m = jnp.where(begin, AIR, m)
    m = jnp.where((m == AIR) & (speed > lim.firing_rpm) & (rail_bar > lim.min_inject_bar), FIRING, m)
    m = jnp.where((m == FIRING) & (speed > lim.air_cut_rpm), RUNNING, m)
    # a mode kept past its limit fails the attempt (the time counts from entering it)
    timed_out = (((m == AIR) & stayed(AIR) & past(lim.air_limit_s))
                 | ((m == FIRING) & stayed(FIRING) & past(lim.fire_limit_s)))
    m = jnp.where(timed_out, START_WAIT, m)
    waited = (m == START_WAIT) & stayed(START_WAIT) & past(lim.retry_wait_s)
    again = waited & (attempts < lim.max_attempts)
    give_up = waited & ~again
    attempts = jnp.where(again, attempts + 1, attempts)
    m = jnp.where(again, AIR, jnp.where(give_up, STOPPED, m))
    running = (m == AIR) | (m == FIRING) | (m == RUNNING) | (m == START_WAIT)
    m = jnp.where(running & stop, STOPPED, m)
    trip = overspeed | (pickups_lost & (m != STOPPED))
    m = jnp.where(trip, SHUTDOWN, m)
    m = jnp.where((m == SHUTDOWN) & stop & ~trip, STOPPED, m)
    armed = (q.armed | ~start_req) & ~give_up
    failed = (q.failed | give_up) & ~begin
    t_mode = jnp.where(m == q.mode, elapsed, 0.0)
    return Sequence(mode=m.astype(jnp.int32), t_mode=t_mode, attempts=attempts.astype(jnp.int32),
                    armed=armed, failed=failed)


def retrying(q: Sequence):
    """A start attempt has failed and the sequence is still trying (level)."""
    starting = (q.mode == AIR) | (q.mode == FIRING) | (q.mode == START_WAIT)
    return starting & ((q.attempts > 1) | (q.mode == START_WAIT))
