"""PlantInputs: what the plant receives each step from outside (the ECS command frame and
the load), held between ECS calls. Angles are rad after each cylinder's own TDC."""
from __future__ import annotations

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from ..spec import EngineSpec
from .params import DEG


@pytree_dataclass
class PlantInputs:
    """Shapes: (C,) per cylinder, scalars otherwise."""
    fuel_kg: jnp.ndarray       # (C,) fuel mass per injection (cycle)
    soi: jnp.ndarray           # (C,) start of injection
    inj_dur: jnp.ndarray       # (C,) injection duration (rectangular rate in crank angle)
    evo: jnp.ndarray           # (C,) exhaust valve open command angle
    evc: jnp.ndarray           # (C,) exhaust valve close command angle
    sa_open: jnp.ndarray       # (C,) start-air window
    sa_close: jnp.ndarray      # (C,)
    sa_enable: jnp.ndarray     # (C,) 1.0 = start-air valve released for this cylinder
    load_scale: jnp.ndarray    # multiplies the propeller law torque
    hold_speed: jnp.ndarray    # 1.0 = dynamometer holds the speed (tests, motoring)


def nominal_inputs(spec: EngineSpec, *, fuel_kg: float = 0.0, start_air: bool = False,
                   load_scale: float = 1.0, hold_speed: bool = False,
                   dtype=jnp.float32) -> PlantInputs:
    """The engine file's nominal timing, the same fuel mass in every cylinder."""
    c = spec.n_cyl
    full = lambda v: jnp.full((c,), v, dtype)
    cm, ev, sa = spec.combustion, spec.exhaust_valve, spec.start_air
    return PlantInputs(
        fuel_kg=full(fuel_kg), soi=full(cm.injection_start_deg * DEG),
        inj_dur=full(cm.injection_duration_deg * DEG),
        evo=full(ev.open_deg * DEG), evc=full(ev.close_deg * DEG),
        sa_open=full(sa.open_deg * DEG), sa_close=full(sa.close_deg * DEG),
        sa_enable=full(1.0 if start_air else 0.0),
        load_scale=jnp.asarray(load_scale, dtype), hold_speed=jnp.asarray(float(hold_speed), dtype),
    )
