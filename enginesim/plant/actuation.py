"""Stage 1, actuation: angle-referenced commands become valve states for this step.

An event that falls between two steps acts for the matching fraction of the step, so a
command's effect follows its angles exactly instead of jumping with the time grid.
"""
from __future__ import annotations

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from .inputs import PlantInputs
from .params import PlantParams

TWO_PI = 2.0 * jnp.pi


def window_overlap(start, end, a0, a1):
    """Measure (rad) of the swept interval [a0, a1] (a1 >= a0, unwrapped) that lies inside
    the periodic window [start, end) modulo 2 pi. Broadcasts."""
    width = jnp.mod(end - start, TWO_PI)

    def covered(a):  # measure of the window in [start, a], extended periodically
        u = a - start
        return jnp.floor(u / TWO_PI) * width + jnp.minimum(jnp.mod(u, TWO_PI), width)

    return covered(a1) - covered(a0)


def in_window(start, end, a):
    return jnp.mod(a - start, TWO_PI) < jnp.mod(end - start, TWO_PI)


def active_fraction(start, end, a0, dphi):
    """Fraction of this step a window command is active; at standstill, whether a0 is inside."""
    moving = dphi > 1e-9
    frac = window_overlap(start, end, a0, a0 + dphi) / jnp.where(moving, dphi, 1.0)
    return jnp.where(moving, frac, in_window(start, end, a0).astype(a0.dtype))


@pytree_dataclass
class Actuation:
    """Valve and injector states for one step. Shapes (C,)."""
    fuel_kg: jnp.ndarray       # fuel injected during this step
    lift0: jnp.ndarray         # exhaust valve lift at the start and end of the step (m)
    lift1: jnp.ndarray
    sa_open: jnp.ndarray       # fraction of the step the start-air valve is open


def actuate(params: PlantParams, inputs: PlantInputs, local0, dphi, lift0) -> Actuation:
    """local0 (C,) local crank angle at the start of the step, dphi its advance (rad)."""
    # Rectangular injection rate in crank angle: the step gets the share of the cycle's fuel
    # that its swept angle covers, so a pulse delivers exactly fuel_kg at any speed.
    inj = window_overlap(inputs.soi, inputs.soi + inputs.inj_dur, local0, local0 + dphi)
    fuel = inputs.fuel_kg * inj / jnp.maximum(inputs.inj_dur, 1e-9)
    # Exhaust valve lift: rate-limited hydraulic opening and closing, each for its part of
    # the step, in the order the command edges come (closed part first in an opening step).
    f_open = active_fraction(inputs.evo, inputs.evc, local0, dphi)
    up = f_open * params.dt_s * params.ev_open_rate
    down = (1.0 - f_open) * params.dt_s * params.ev_close_rate
    clip = lambda x: jnp.clip(x, 0.0, params.ev_max_lift)
    opening_edge = (f_open > 0.0) & ~in_window(inputs.evo, inputs.evc, local0)
    lift1 = jnp.where(opening_edge, clip(clip(lift0 - down) + up), clip(clip(lift0 + up) - down))
    sa = inputs.sa_enable * active_fraction(inputs.sa_open, inputs.sa_close, local0, dphi)
    return Actuation(fuel_kg=fuel, lift0=lift0, lift1=lift1, sa_open=sa)
