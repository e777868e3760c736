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
    return FaultSlots(kind=np.asarray(cols[0], np.int32), target=np.asarray(cols[1], np.int32),
                      t_on=np.asarray(cols[2], dtype), t_off=np.asarray(cols[3], dtype),
                      value=np.asarray(cols[4], dtype))


# what each kind targets: the size of its target space, from the params
TARGET_SPACE = {CCM_DROPOUT: "n_ccm", SENSOR_LOSS: "n_sensors", SENSOR_STUCK: "n_sensors",
                SENSOR_OFFSET: "n_sensors", SENSOR_DRIFT: "n_sensors", SENSOR_NOISE: "n_sensors",
                ACT_STUCK: "n_act", ACT_OPEN_CIRCUIT: "n_act", ACT_SHORT_CIRCUIT: "n_act",
                PUMP_FAILURE: "n_pumps", GAS_TRIP: 1, LOAD_SCALE: 1}


@pytree_dataclass
class FaultTable:
    """The fault slots spread out per kind and target, built once per scenario, so the step
    tests windows elementwise instead of matching every slot against every target (which
    cost a fifth of the step). Per kind: on, off, value (W, n) for up to W windows per
    target, in slot order (a later window wins where two overlap); unused: on = inf."""
    on: dict
    off: dict
    value: dict

    def active(self, t, kind: int):
        """(mask (n,), value (n,)): which targets have an active fault of this kind at time
        t, and its value (0 where none)."""
        # a loop over the W windows, not reductions over them: batched, a reduction over
        # the middle axis of (B, W, n) goes to a library call that costs more than the test
        on, off, val = self.on[kind], self.off[kind], self.value[kind]
        mask, value = jnp.zeros(on.shape[1:], bool), jnp.zeros_like(val[0])
        for w in range(on.shape[0]):
            hit = (t >= on[w]) & (t < off[w])
            mask, value = mask | hit, jnp.where(hit, val[w], value)
        return mask, value

    def drift(self, t):
        """(n,) sum over active drift windows of value x (t - t_on)."""
        on, off, val = self.on[SENSOR_DRIFT], self.off[SENSOR_DRIFT], self.value[SENSOR_DRIFT]
        total = jnp.zeros_like(val[0])
        for w in range(on.shape[0]):
            total = total + jnp.where((t >= on[w]) & (t < off[w]), val[w] * (t - on[w]), 0.0)
        return total


def target_counts(params) -> dict:
    return {k: v if isinstance(v, int) else (len(params.sensor_names) if v == "n_sensors" else getattr(params, v))
            for k, v in TARGET_SPACE.items()}


def windows_needed(faults) -> int:
    """The most windows one (kind, target) has among these fault tuples."""
    count = {}
    for kind, target, *_ in faults:
        count[kind, target] = count.get((kind, target), 0) + 1
    return max(count.values(), default=0)


def fault_table(faults, counts: dict, n_windows: int = 2, dtype=jnp.float32) -> FaultTable:
    """Spread (kind, target, t_on, t_off, value) tuples over (W, n) tables per kind."""
    if windows_needed(faults) > n_windows:
        raise ValueError(f"more than {n_windows} faults of one kind on one target")
    on = {k: np.full((n_windows, n), np.inf) for k, n in counts.items()}
    off = {k: np.full((n_windows, n), np.inf) for k, n in counts.items()}
    value = {k: np.zeros((n_windows, n)) for k, n in counts.items()}
    used = {}
    for kind, target, t_on, t_off, v in faults:
        if kind == NONE:
            continue
        target = max(int(target), 0)
        w = used.get((kind, target), 0)
        used[kind, target] = w + 1
        on[kind][w, target], off[kind][w, target], value[kind][w, target] = t_on, t_off, v
    cast = lambda d: {k: np.asarray(a, dtype) for k, a in d.items()}
    return FaultTable(on=cast(on), off=cast(off), value=cast(value))
