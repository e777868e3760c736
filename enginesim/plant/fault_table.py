"""Fault slots: a scenario's faults as fixed-shape arrays (kind, target, t_on, t_off,
value), applied inside the step with masks, never with Python branches.

`target` is a CCM, sensor, actuator channel or pump index (0-based) depending on the kind;
actuator channels are numbered by `PlantParams.act_layout`.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from jax import lax

from .._pytree import pytree_dataclass
from ..jaxmode import entry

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


@entry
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
# (in the order of the table's columns: the sensor kinds last, so that with the drift
# columns after them they are one block, `sensor_columns`)
TARGET_SPACE = {CCM_DROPOUT: "n_ccm", ACT_STUCK: "n_act", ACT_OPEN_CIRCUIT: "n_act", ACT_SHORT_CIRCUIT: "n_act",
                PUMP_FAILURE: "n_pumps", GAS_TRIP: 1, LOAD_SCALE: 1,
                SENSOR_LOSS: "n_sensors", SENSOR_STUCK: "n_sensors", SENSOR_OFFSET: "n_sensors",
                SENSOR_DRIFT: "n_sensors", SENSOR_NOISE: "n_sensors"}
SENSOR_KINDS = (SENSOR_LOSS, SENSOR_STUCK, SENSOR_OFFSET, SENSOR_DRIFT, SENSOR_NOISE)


# the parts of each kind the step reads (m: the mask, v: the value): the table holds only
# these columns, since every step reads the whole row (drift has its own, see FaultTable)
PARTS = {CCM_DROPOUT: "m", SENSOR_LOSS: "m", SENSOR_STUCK: "m", SENSOR_OFFSET: "v", SENSOR_DRIFT: "",
         SENSOR_NOISE: "v", ACT_STUCK: "mv", ACT_OPEN_CIRCUIT: "m", ACT_SHORT_CIRCUIT: "m", PUMP_FAILURE: "m",
         GAS_TRIP: "m", LOAD_SCALE: "mv"}


@pytree_dataclass(static=("layout", "n_windows"))
class FaultTable:
    """A scenario's faults resolved on the host into a schedule the step reads with one
    lookup: the K times at which any fault starts or ends (`breaks`, ascending, unused:
    inf) cut time into K + 1 segments, and row s of `rows` (K + 1, M) holds every kind's
    per-target mask (0/1) and value in segment s, laid out by `layout` (kind, mask column,
    value column, n targets; a column of None where the step reads no such part, `PARTS`).
    The lookup costs K compares and one row read, where testing every window of every kind
    and target would cost that per window in every step.

    Sensor drift, value x (t - t_on) summed over the active windows, is stored per segment
    as slope S, reference R (the last window's onset) and offset Q so that it reads
    S (t - R) + Q: for one window, Q = 0 and the reading is value x (t - t_on) exactly."""
    breaks: jnp.ndarray      # (K,)
    rows: jnp.ndarray        # (K + 1, M)
    layout: tuple            # ((kind, mask_col, value_col, n), ...) then ("drift", S, R, Q, n)
    n_windows: int           # windows per kind and target the table was built to hold

    def segment(self, t):
        """int32: the segment time t falls in."""
        return jnp.sum(t >= self.breaks).astype(jnp.int32)

    def at(self, seg) -> FaultRow:
        """The faults of segment seg. The step takes its segment from its state
        (`PlantState.fault_seg`): computed beside the row lookup, XLA fuses the K compares
        into it and redoes them for every element of the row."""
        return FaultRow(lax.dynamic_index_in_dim(self.rows, seg, axis=0, keepdims=False), self.layout)

    def active(self, t, kind: int):
        """`FaultRow.active` at time t. Only the kind's columns are looked up (the whole row
        per scenario would be a scalar gather of M values)."""
        m, v, n = _columns(self.layout, kind)
        seg = self.segment(t)
        pick = lambda c: None if c is None else lax.dynamic_index_in_dim(self.rows[:, c:c + n], seg, 0, False)
        mask, value = pick(m), pick(v)
        return (None if mask is None else mask > 0.5), value

    def drift(self, t):
        """`FaultRow.drift` at time t."""
        return self.at(self.segment(t)).drift(t)


def _columns(layout, kind: int):
    """(mask column, value column, count) of a fault kind in a table's row (`FaultTable.layout`)."""
    for k, m, v, n in layout[:-1]:
        if k == kind:
            return m, v, n
    raise KeyError(kind)


def sensor_columns(layout) -> int:
    """The first column of the sensor kinds' block, which runs to the row's end."""
    return min(c for k, m, v, _ in layout[:-1] if k in SENSOR_KINDS for c in (m, v) if c is not None)


@dataclasses.dataclass(frozen=True)
class FaultRow:
    """Columns base, base + 1, ... of one segment's row of a FaultTable (M,) (all of it
    from base 0), with the table's layout."""
    row: jnp.ndarray
    layout: tuple
    base: int = 0

    def active(self, kind: int):
        """(mask (n,), value (n,)): which targets have an active fault of this kind, and its
        value (0 where none; where windows overlap, the later slot's); None for a part the
        table does not hold (`PARTS`)."""
        m, v, n = _columns(self.layout, kind)
        return (None if m is None else self._cols(m, n) > 0.5), (None if v is None else self._cols(v, n))

    def drift(self, t):
        """(n,) sum over active drift windows of value x (t - t_on) at time t (in the segment)."""
        _, s, r, q, n = self.layout[-1]
        return self._cols(s, n) * (t - self._cols(r, n)) + self._cols(q, n)

    def _cols(self, c, n):
        """Table columns c .. c + n - 1."""
        return self.row[c - self.base:c - self.base + n]


def target_counts(params) -> dict:
    return {k: v if isinstance(v, int) else (len(params.sensor_names) if v == "n_sensors" else getattr(params, v))
            for k, v in TARGET_SPACE.items()}


def windows_needed(faults) -> int:
    """The most windows one (kind, target) has among these fault tuples."""
    count = {}
    for kind, target, *_ in faults:
        count[kind, target] = count.get((kind, target), 0) + 1
    return max(count.values(), default=0)


def fault_table(faults, counts: dict, n_windows: int = 2, dtype=jnp.float32, n_breaks: int = 16) -> FaultTable:
    """Resolve (kind, target, t_on, t_off, value) tuples into a FaultTable of n_breaks
    break times (two per fault slot hold any faults that fit the slots)."""
    if windows_needed(faults) > n_windows:
        raise ValueError(f"more than {n_windows} faults of one kind on one target")
    # a window opens at a finite time, so segment 0 (before the first break) has none open
    # and its row is zeros: the step counts on that (`step._faults`)
    if any(k != NONE and not np.isfinite(on) for k, _, on, _, _ in faults):
        raise ValueError("a fault's t_on must be finite")
    rows = [(int(k), max(int(tg), 0), *np.asarray((on, off, v), dtype)) for k, tg, on, off, v in faults if k != NONE]
    # the breaks in the step's dtype, so that the step's `t >= break` agrees with the
    # windows' `t >= t_on` and `t < t_off` in that dtype
    breaks = sorted({x for _, _, on, off, _ in rows for x in (on, off) if np.isfinite(x)})
    if len(breaks) > n_breaks:
        raise ValueError(f"{len(breaks)} fault start and end times do not fit in {n_breaks} breaks")
    layout, col = [], 0
    for k, n in counts.items():
        m, v = (col if "m" in PARTS[k] else None), (col + n * ("m" in PARTS[k]) if "v" in PARTS[k] else None)
        layout.append((k, m, v, n))
        col += n * len(PARTS[k])
    cols = {entry[0]: entry for entry in layout}
    n_s = counts[SENSOR_DRIFT]
    layout.append(("drift", col, col + n_s, col + 2 * n_s, n_s))
    table = np.zeros((n_breaks + 1, col + 3 * n_s))
    starts = [-np.inf] + breaks       # segment s holds for t in [starts[s], next break)
    for s, t in enumerate(starts):
        slope, ref, q = np.zeros(n_s), np.zeros(n_s), np.zeros(n_s)
        for k, tg, on, off, v in rows:          # slot order: a later window wins
            if not on <= t < off:
                continue
            _, m, vc, _ = cols[k]
            if m is not None:
                table[s, m + tg] = 1.0
            if vc is not None:
                table[s, vc + tg] = v
            if k == SENSOR_DRIFT:
                # S (t - R) + Q = sum of v (t - on) with R the last onset: adding a window
                # (v, on) moves R to on, so Q gains S (on - R)
                q[tg] += slope[tg] * (on - ref[tg])
                slope[tg], ref[tg] = slope[tg] + v, on
        table[s, col:col + n_s], table[s, col + n_s:col + 2 * n_s], table[s, col + 2 * n_s:] = slope, ref, q
    # past the last break the last segment's row holds; unused segments copy it
    table[len(starts):] = table[len(starts) - 1]
    pad = np.full(n_breaks - len(breaks), np.inf)
    return FaultTable(breaks=np.asarray(np.concatenate([np.asarray(breaks, np.float64), pad]), dtype),
                      rows=np.asarray(table, dtype), layout=tuple(layout), n_windows=n_windows)
