"""Stage 7, evaluation: per cylinder and cycle (BDC to BDC) pmax, its angle, IMEP and fuel."""
from __future__ import annotations

import jax.numpy as jnp

from .params import PlantParams
from .state import CycleEval

TWO_PI = 2.0 * jnp.pi


def update_cycle(params: PlantParams, ce: CycleEval, p0, p1, v0, v1, local0, dphi, fuel) -> CycleEval:
    """Accumulate one step; latch and restart when a cylinder passes its BDC. Shapes (C,)."""
    work = ce.work + 0.5 * (p0 + p1) * (v1 - v0)            # trapezoidal p dV
    angle = jnp.mod(local0 + dphi + jnp.pi, TWO_PI) - jnp.pi
    higher = p1 > ce.pmax
    pmax = jnp.where(higher, p1, ce.pmax)
    pmax_angle = jnp.where(higher, angle, ce.pmax_angle)
    fuel_acc = ce.fuel + fuel
    rel0 = jnp.mod(local0 - jnp.pi, TWO_PI)
    rel1 = jnp.mod(local0 + dphi - jnp.pi, TWO_PI)
    done = (dphi > 0.0) & (rel1 < rel0)
    zero = jnp.zeros_like(work)
    return CycleEval(
        work=jnp.where(done, zero, work), pmax=jnp.where(done, zero, pmax),
        pmax_angle=jnp.where(done, zero, pmax_angle), fuel=jnp.where(done, zero, fuel_acc),
        last_imep=jnp.where(done, work / params.swept_volume, ce.last_imep),
        last_pmax=jnp.where(done, pmax, ce.last_pmax),
        last_pmax_angle=jnp.where(done, pmax_angle, ce.last_pmax_angle),
        last_fuel=jnp.where(done, fuel_acc, ce.last_fuel),
        cycles=ce.cycles + done.astype(ce.cycles.dtype),
    )
