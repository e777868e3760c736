"""A run's options, in three typed groups (`es.Timing`, `es.Recording`, `es.Execution`, as
diffrax's `SaveAt` groups what to save), and the run plan: the options validated and what
follows from them for every sub-batch (steps per ECS period, records per chunk, rows and
tiles per device, the crank windows' layout)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..execution import fitting_batch, pick_devices, tiling
from ..limits import timing as check_timing
from .records import Window
from .scenario import BatchShape, ScenarioError
from .period import WindowLayout
from .schema import MODES

DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class Timing:
    """The run's clocks: the plant step `dt_s`, the controller's period `ecs_period_s` (a
    whole number of steps) and the record rate `record_hz` (a whole number of periods per
    record)."""
    dt_s: float = 1e-3
    ecs_period_s: float = 0.01
    record_hz: float = 100.0


@dataclass(frozen=True)
class Recording:
    """What a run keeps besides its records: `windows`, `es.Window`s of crank-angle
    resolved records (every plant step); `out`, a results directory the timeseries is
    streamed to chunk by chunk (memory then stays flat with the horizon), its parts named
    `out_part`-...; `progress`, a callable taking the fraction done, or True for a bar."""
    windows: tuple = ()
    out: object = None
    out_part: str = "part"
    progress: object = None


@dataclass(frozen=True)
class Execution:
    """How a run executes; results do not depend on it beyond `mode` and `dtype`'s rounding.
    `mode` "fused" traces the controller into the plant scan (pure JAX), "host" calls it in
    Python once per ECS period; `devices`, None for all local devices or an int for the
    first n; `dtype` float32 or float64; `chunk_s`, simulated seconds per compiled chunk;
    `max_batch`, the most scenarios at once (default what fits a quarter of the memory;
    larger batches run as equal sub-batches through one program); `shape`, an
    `es.BatchShape` to pad to, so batches of different sizes share one program;
    `tile_rows`, the most rows a device steps at once (default 128 on CPU; a multiple of 8)."""
    mode: str = "fused"
    devices: object = None
    dtype: object = "float32"
    chunk_s: float = 10.0
    max_batch: int | None = None
    shape: BatchShape | None = None
    tile_rows: int | None = None


GROUPS = {"timing": Timing, "recording": Recording, "execution": Execution}


def options(timing=None, recording=None, execution=None, keywords=None) -> tuple:
    """(Timing, Recording, Execution): the groups given, with any of their fields given as a
    flat keyword (`simulate(..., dt_s=...)`, today's keywords) set on them. TypeError for a
    keyword of none of them; ScenarioError for a group of the wrong type, or a field set
    both in its group and as a keyword. A group's field equal to its default counts as not
    set (a frozen dataclass does not record what its caller passed), so the keyword wins."""
    keywords = dict(keywords or {})
    out = []
    for (key, cls), given in zip(GROUPS.items(), (timing, recording, execution)):
        if given is not None and not isinstance(given, cls):
            raise ScenarioError(f"{key}: expected es.{cls.__name__}, got {type(given).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        mine = {k: keywords.pop(k) for k in list(keywords) if k in names}
        for k in mine:
            if given is not None and getattr(given, k) != getattr(cls(), k):
                raise ScenarioError(f"{k}: given both as a keyword and in {key}")
        out.append(dataclasses.replace(given or cls(), **mine))
    if keywords:
        raise TypeError(f"simulate() got an unexpected keyword argument {next(iter(keywords))!r}")
    return tuple(out)


@dataclass(frozen=True)
class RunPlan:
    """A run's options validated, and what follows from them for every sub-batch."""
    mode: str
    dtype: str
    dt_s: float
    n_ecs: int            # plant steps per ECS period
    per_record: int       # ECS periods per record
    n_total: int          # records of the longest scenario
    n_chunk: int          # records per compiled chunk
    devs: tuple
    rows: int             # rows per sub-batch (all devices)
    tile: int | None      # rows a device steps at once (None: all)
    max_batch: int
    windows: tuple
    layout: WindowLayout

    @property
    def rec_dt(self) -> float:
        """Simulated seconds per record."""
        return self.per_record * self.n_ecs * self.dt_s


def _dtype_name(dtype) -> str | None:
    try:
        return np.dtype(dtype).name
    except TypeError:
        return None


def check(timing: Timing, execution: Execution) -> tuple:
    """(steps per ECS period, periods per record, the devices), or ScenarioError naming
    the option, before any work."""
    if execution.mode not in MODES:
        raise ScenarioError(f"mode: expected one of {', '.join(MODES)}, got {execution.mode!r}")
    if _dtype_name(execution.dtype) not in DTYPES:
        raise ScenarioError(f"dtype: expected one of {', '.join(DTYPES)}, got {execution.dtype!r}")
    try:
        n_ecs, per_record = check_timing(timing.dt_s, timing.ecs_period_s, timing.record_hz)
        devs = pick_devices(execution.devices)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    return n_ecs, per_record, tuple(devs)


def plan(spec, batch, timing: Timing, recording: Recording, execution: Execution, shape: BatchShape,
         checked: tuple | None = None) -> RunPlan:
    """The run plan of `batch` (an `es.ScenarioBatch` of all the run's scenarios) padded to
    `shape`; ScenarioError naming the option. `checked`: what `check(timing, execution)`
    returned, if the caller checked them already."""
    n_ecs, per_record, devs = checked or check(timing, execution)
    windows = tuple(recording.windows)
    for w in windows:
        if not isinstance(w, Window):
            raise ScenarioError(f"windows: expected es.Window, got {type(w).__name__}")
        w.check(batch.names, float(batch.duration_s.max()))
    rec_dt = per_record * n_ecs * timing.dt_s
    n_total = int(math.ceil(float(batch.duration_s.max()) / rec_dt - 1e-9))
    n_chunk = max(1, min(n_total, int(round(execution.chunk_s / rec_dt))))
    max_batch = execution.max_batch
    if max_batch is None:
        max_batch = fitting_batch(spec, batch, n_chunk, devs)
    if isinstance(max_batch, bool) or not isinstance(max_batch, int) or max_batch < 1:
        raise ScenarioError(f"max_batch: expected a positive integer, got {max_batch!r}")
    # batches larger than memory run as equal sub-batches through one compiled program; each
    # device's rows are padded to tiles of a multiple of 8 rows (`execution.tiling`), so a
    # scenario's results do not depend on its batch, bit for bit, and a replay alone
    # reproduces it
    per_dev = -(-min(len(batch.names), max_batch) // len(devs))
    if shape.rows is not None:
        if shape.rows < min(len(batch.names), max_batch):
            raise ScenarioError(f"shape.rows: {shape.rows} rows hold fewer than the "
                                f"{min(len(batch.names), max_batch)} scenarios of a batch")
        per_dev = max(per_dev, -(-shape.rows // len(devs)))
    try:
        per_dev, tile = tiling(per_dev, devs, execution.tile_rows)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    layout = WindowLayout(steps=tuple(int(round((w.t_off_s - w.t_on_s) / timing.dt_s)) for w in windows),
                          signals=tuple(tuple(w.signals) for w in windows))
    return RunPlan(mode=execution.mode, dtype=_dtype_name(execution.dtype), dt_s=timing.dt_s, n_ecs=n_ecs,
                   per_record=per_record, n_total=n_total, n_chunk=n_chunk, devs=devs, rows=per_dev * len(devs),
                   tile=tile, max_batch=max_batch, windows=windows, layout=layout)
