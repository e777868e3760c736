"""PlantState: everything the plant integrates, one pytree per scenario."""
from __future__ import annotations

import math

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from .params import RPM, PlantParams
from .kinematics import piston
from .receivers import boundary


@pytree_dataclass
class CycleEval:
    """Per-cylinder, per-cycle evaluation (cycle = BDC to BDC of that cylinder). Shapes (C,).

    `work`, `pmax`, `pmax_angle`, `fuel` accumulate the running cycle; the `last_*` fields
    hold the values of the last completed cycle until the next one completes.
    """
    work: jnp.ndarray          # J, integral of p dV
    pmax: jnp.ndarray          # Pa
    pmax_angle: jnp.ndarray    # rad after the cylinder's TDC, in (-pi, pi]
    fuel: jnp.ndarray          # kg
    last_imep: jnp.ndarray     # Pa
    last_pmax: jnp.ndarray     # Pa
    last_pmax_angle: jnp.ndarray
    last_fuel: jnp.ndarray     # kg
    cycles: jnp.ndarray        # int32, completed cycles


@pytree_dataclass
class PlantState:
    """Shapes: scalars unless noted, C = n_cyl.

    Time is the integer `step` (t = step * dt) and the crank angle is kept in [0, 2 pi) with
    the revolution count apart, so float32 keeps its resolution over a 600 s horizon.
    """
    step: jnp.ndarray          # int32
    rev: jnp.ndarray           # int32, completed revolutions
    crank: jnp.ndarray         # rad in [0, 2 pi), cylinder 1 TDC at 0
    omega: jnp.ndarray         # rad/s
    mass: jnp.ndarray          # (C,) kg of gas in each cylinder
    temp: jnp.ndarray          # (C,) K
    ev_lift: jnp.ndarray       # (C,) m
    heat_rate: jnp.ndarray     # (C,) W, PT1 state of the heat release
    load: jnp.ndarray          # lagged indicated power / rated power
    cycle: CycleEval


def init_state(params: PlantParams, *, crank_deg: float = 0.0, speed_rpm: float = 0.0) -> PlantState:
    """Cylinders filled with scavenge air at the receiver state for the starting load.

    A running start (speed_rpm > 0) assumes the propeller-law load at that speed.
    """
    dt = params.dt_s.dtype
    c = params.n_cyl
    omega = jnp.asarray(speed_rpm * RPM, dt)
    rated_omega = jnp.cbrt(params.rated_power / params.prop_k)
    load = jnp.clip((omega / rated_omega) ** 3, 0.0, 1.1).astype(dt)
    crank = jnp.asarray(math.radians(crank_deg % 360.0), dt)
    p_scav, t_scav, _, _ = boundary(params, load)
    _, vol, _ = piston(params, crank - params.tdc_angle)
    mass = p_scav * vol / (params.gas_r * t_scav)
    zeros = jnp.zeros((c,), dt)
    return PlantState(
        step=jnp.asarray(0, jnp.int32), rev=jnp.asarray(0, jnp.int32), crank=crank, omega=omega,
        mass=mass, temp=jnp.full((c,), t_scav, dt), ev_lift=zeros, heat_rate=zeros, load=load,
        cycle=CycleEval(work=zeros, pmax=zeros, pmax_angle=zeros, fuel=zeros, last_imep=zeros,
                        last_pmax=zeros, last_pmax_angle=zeros, last_fuel=zeros,
                        cycles=jnp.zeros((c,), jnp.int32)),
    )
