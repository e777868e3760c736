"""Fault slots: a scenario's faults as fixed-shape arrays (kind, target, t_on, t_off,
value), applied inside the step with masks, never with Python branches.

`target` is a CCM, sensor, actuator channel or pump index (0-based) depending on the kind;
actuator channels are numbered by `PlantParams.act_layout`.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass

NONE = 0
CCM_DROPOUT = 1          # target: CCM; its outputs are dead
SENSOR_LOSS = 2          # target: sensor; loop current 0 mA, flagged invalid
SENSOR_STUCK = 3         # target: sensor; holds the reading from the onset
SENSOR_OFFSET = 4        # target: sensor; value added (signal unit)
SENSOR_DRIFT = 5         # target: sensor; value x (t - t_on) added (unit/s)
SENSOR_NOISE = 6         # target: sensor; extra noise, standard deviation = value
ACT_STUCK = 7            # target: actuator channel; position held at value (0 closed, 1 open)
ACT_OPEN_CIRCUIT = 8     # target: actuator channel; inert, diagnostic flag 1
ACT_SHORT_CIRCUIT = 9    # target: actuator channel; inert, diagnostic flag 2
PUMP_FAILURE = 10        # target: fuel pump; no delivery
GAS_TRIP = 11            # gas supply trip: GVU shuts off, vents and purges with inert gas
LOAD_SCALE = 12          # propeller torque multiplied by value (load step, emergence)


@pytree_dataclass
class FaultSlots:
    """Shapes (F,): F fixed per batch; unused slots have kind NONE."""
    kind: jnp.ndarray        # int32
    target: jnp.ndarray      # int32
    t_on: jnp.ndarray        # s
    t_off: jnp.ndarray       # s
    value: jnp.ndarray


def fault_slots(faults=(), n_slots: int = 8, dtype=jnp.float32) -> FaultSlots:
    """Pack (kind, target, t_on, t_off, value) tuples into n_slots padded slots."""
    if len(faults) > n_slots:
        raise ValueError(f"{len(faults)} faults do not fit in {n_slots} slots")
    rows = list(faults) + [(NONE, -1, np.inf, np.inf, 0.0)] * (n_slots - len(faults))
    cols = list(zip(*rows))
    return FaultSlots(kind=jnp.asarray(cols[0], jnp.int32), target=jnp.asarray(cols[1], jnp.int32),
                      t_on=jnp.asarray(cols[2], dtype), t_off=jnp.asarray(cols[3], dtype),
                      value=jnp.asarray(cols[4], dtype))


def hits(f: FaultSlots, t, kind: int, n: int):
    """(F, n) bool: slot k is an active fault of this kind on target j at time t."""
    on = (f.kind == kind) & (t >= f.t_on) & (t < f.t_off)
    return on[:, None] & (f.target[:, None] == jnp.arange(n)[None, :])


def active(f: FaultSlots, t, kind: int, n: int):
    """(mask (n,), value (n,)): which of n targets have an active fault of this kind, and
    its value (the last slot wins where two overlap)."""
    hit = hits(f, t, kind, n)
    mask = jnp.any(hit, axis=0)
    last = jnp.max(jnp.where(hit, jnp.arange(hit.shape[0])[:, None], -1), axis=0)
    value = jnp.where(mask, f.value[jnp.clip(last, 0)], 0.0)
    return mask, value
