"""The scenario model (`es.Scenario`, `es.Initial`, `es.Command`, `es.Load`) and its
packing into one fixed-shape batch of arrays (`ScenarioBatch`).

A scenario is plain data; `validate(spec)` checks it against an engine and raises
ScenarioError naming the scenario and the field. Packing pads fault slots and command
rows to fixed sizes, so batches of different content but equal shape reuse one compiled
program.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from . import faults as flt
from .. import limits, plant
from ..spec import EngineSpec
from ..jaxmode import entry
from .schema import FUEL_MODES



class ScenarioError(ValueError):
    """A bad scenario: one line, naming the scenario and the field."""


@dataclass(frozen=True)
class Initial:
    """crank_deg: cylinder 1 after its TDC, 0-360. speed_rpm 0: standstill (a start command
    starts it); > 0: a warm engine running at that speed under governor control."""
    crank_deg: float = 0.0
    speed_rpm: float = 0.0


@dataclass(frozen=True)
class Command:
    """A remote-control (telegraph / bridge) command at t_s; None leaves a field unchanged."""
    t_s: float
    start: bool | None = None
    stop: bool | None = None
    speed_setpoint_rpm: float | None = None
    fuel_mode: str | None = None                 # "diesel" or "gas"
    balancing: bool | None = None
    soi_offsets_deg: tuple[float, ...] | None = None   # manual per-cylinder offsets


@dataclass(frozen=True)
class Load:
    """kind "propeller": the engine file's propeller law, times `scale` (a lighter or heavier
    curve, e.g. 0.5 to take half the rated power at 0.79 of the rated speed)."""
    kind: str = "propeller"
    scale: float = 1.0


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    initial: Initial = Initial()
    commands: tuple[Command, ...] = ()
    faults: tuple = ()
    load: Load = Load()
    seed: int = 0
    tags: tuple[str, ...] = ()

    def __post_init__(self):
        # lists are accepted for convenience; stored as tuples so a scenario is hashable
        for key in ("commands", "faults", "tags"):
            object.__setattr__(self, key, tuple(getattr(self, key)))

    def validate(self, spec: EngineSpec) -> None:
        """Raise ScenarioError("scenario 'name': field: problem") for the first bad value."""
        try:
            _validate(self, spec)
        except ValueError as e:
            raise ScenarioError(f"scenario {self.name!r}: {e}") from None


def _number(key, v, lo=-math.inf, hi=math.inf, *, open_lo=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
        raise ValueError(f"{key}: expected a number, got {v!r}")
    if (v <= lo if open_lo else v < lo) or v > hi:
        raise ValueError(f"{key}: must be {'>' if open_lo else '>='} {lo} and <= {hi}, got {v}")
    return float(v)


def _validate(s: Scenario, spec: EngineSpec) -> None:
    limits.check_name(s.name)
    _number("duration_s", s.duration_s, 0.0, 24 * 3600.0, open_lo=True)
    _number("initial.crank_deg", s.initial.crank_deg, 0.0, 360.0)
    rated = spec.engine.rated_speed_rpm
    _number("initial.speed_rpm", s.initial.speed_rpm, 0.0, 1.2 * rated)
    if isinstance(s.seed, bool) or not isinstance(s.seed, int) or not 0 <= s.seed < 2 ** 32:
        raise ValueError(f"seed: expected an integer 0..2^32-1, got {s.seed!r}")
    if s.load.kind != "propeller":
        raise ValueError(f"load.kind: must be 'propeller', got {s.load.kind!r}")
    _number("load.scale", s.load.scale, 0.0, 3.0, open_lo=True)
    last = -math.inf
    for i, c in enumerate(s.commands):
        key = f"commands[{i}]"
        if not isinstance(c, Command):
            raise ValueError(f"{key}: expected es.Command, got {type(c).__name__}")
        t = _number(f"{key}.t_s", c.t_s, 0.0, s.duration_s)
        if t < last:
            raise ValueError(f"{key}.t_s: commands must be in time order ({t} after {last})")
        last = t
        for flag in ("start", "stop", "balancing"):
            v = getattr(c, flag)
            if v is not None and not isinstance(v, bool):
                raise ValueError(f"{key}.{flag}: expected true/false, got {v!r}")
        if c.speed_setpoint_rpm is not None:
            _number(f"{key}.speed_setpoint_rpm", c.speed_setpoint_rpm, 0.0, 1.1 * rated)
        if c.fuel_mode is not None:
            if c.fuel_mode not in FUEL_MODES:
                raise ValueError(f"{key}.fuel_mode: must be diesel or gas, got {c.fuel_mode!r}")
            if c.fuel_mode == "gas" and not spec.dual_fuel:
                raise ValueError(f"{key}.fuel_mode: gas needs a dual-fuel engine; {spec.name} is diesel")
        if c.soi_offsets_deg is not None:
            offs = tuple(c.soi_offsets_deg)
            if len(offs) != spec.n_cyl:
                raise ValueError(f"{key}.soi_offsets_deg: expected {spec.n_cyl} values, got {len(offs)}")
            for j, v in enumerate(offs):
                _number(f"{key}.soi_offsets_deg[{j}]", v, -10.0, 10.0)
    for i, f in enumerate(s.faults):
        if not isinstance(f, flt.FAULT_TYPES):
            raise ValueError(f"faults[{i}]: expected an es.faults fault, got {type(f).__name__}")
        try:
            f.slots(spec)
        except ValueError as e:
            raise ValueError(f"faults[{i}] ({type(f).__name__}).{e}") from None
        if f.t_on_s > s.duration_s:
            raise ValueError(f"faults[{i}] ({type(f).__name__}).t_on_s: after the end of the scenario "
                             f"({f.t_on_s} > {s.duration_s})")


# ------------------------------------------------------------------------------ packing

COMMAND_FIELDS = ("start", "stop", "speed_setpoint_rpm", "fuel_mode", "balancing")


@dataclass(frozen=True)
class CommandTable:
    """Commands as padded arrays, shapes (B, K) and (B, K, C); NaN means "unchanged" and
    padding rows have t_s = inf. fuel_mode: 0 diesel, 1 gas; flags 0/1."""
    t_s: np.ndarray
    values: dict[str, np.ndarray]
    soi_offsets_deg: np.ndarray


@dataclass(frozen=True)
class ScenarioBatch:
    """Scenarios of one engine as one batch with a leading axis B.

    scen: plant ScenarioParams (fault slots, seeds, feedback, noise); state: initial
    PlantState; load_scale (B,); commands: CommandTable; bus_loss: (B, W, 2) windows of
    lost remote-control commands (inf padded)."""
    names: tuple[str, ...]
    duration_s: np.ndarray
    scen: plant.ScenarioParams
    state: plant.PlantState
    load_scale: np.ndarray
    commands: CommandTable
    bus_loss: np.ndarray
    scenarios: tuple[Scenario, ...] = field(repr=False, default=())

    def command_table(self, dtype) -> dict:
        """The commands and bus-loss windows as the step's remote-control table: name ->
        NumPy array of `dtype`, B leading (`records.controller_inputs` reads it)."""
        table = {"t_s": self.commands.t_s, **self.commands.values, "soi_offsets_deg": self.commands.soi_offsets_deg,
                 "bus_loss": self.bus_loss}
        return {k: np.asarray(v, dtype) for k, v in table.items()}


def _padded(n: int, minimum: int = 8, step: int = 8) -> int:
    return max(minimum, -(-n // step) * step)


@dataclass(frozen=True)
class BatchShape:
    """The padded sizes that fix a batch's compiled program: `rows` per (sub-)batch
    (simulate pads with idle rows), fault slots, command rows, fault windows per kind and
    target, bus-loss windows. None: the smallest that holds the batch's scenarios. Give the
    same shape to batches of different scenarios (a campaign's batches) to share one program."""
    rows: int | None = None
    fault_slots: int | None = None
    command_rows: int | None = None
    fault_windows: int | None = None
    bus_windows: int | None = None

    def fit(self, spec: EngineSpec, scenarios) -> "BatchShape":
        """This shape with each unset size the smallest that holds `scenarios`; a set size
        too small for them raises ScenarioError."""
        slots = [_slots(spec, s) for s in scenarios]
        need = {"fault_slots": max(len(x) for x in slots), "command_rows": max(len(s.commands) for s in scenarios),
                "fault_windows": max(plant.fault_table.windows_needed(x) for x in slots),
                "bus_windows": max(len(_bus(s)) for s in scenarios), "rows": len(scenarios)}
        small = {"fault_slots": _padded(need["fault_slots"]), "command_rows": _padded(need["command_rows"]),
                 "fault_windows": max(2, need["fault_windows"]), "bus_windows": max(1, need["bus_windows"]),
                 "rows": None}
        out = {}
        for k, v in dataclasses.asdict(self).items():
            if v is not None and k != "rows" and v < need[k]:
                worst = max(scenarios, key=lambda s, k=k: {"fault_slots": len(_slots(spec, s)),
                                                          "command_rows": len(s.commands)}.get(k, 0))
                label = k.replace("_", " ")
                raise ScenarioError(f"scenario {worst.name!r}: has more {label} than the batch's {v} {label}")
            out[k] = small[k] if v is None else v
        return BatchShape(**out)


def _slots(spec, s):
    return [row for f in s.faults for row in f.slots(spec)]


def _bus(s):
    return [(f.t_on_s, f.t_off_s) for f in s.faults if isinstance(f, flt.BusLoss)]


@entry
def make_batch(spec: EngineSpec, params: plant.PlantParams, scenarios, *, shape: BatchShape | None = None
               ) -> ScenarioBatch:
    """Validate and pack. Fault slots and command rows are padded to multiples of 8 (or to
    the sizes `shape` gives), so equal-size batches share one compiled program."""
    scenarios = tuple(scenarios)
    if not scenarios:
        raise ScenarioError("no scenarios")
    seen = set()
    for s in scenarios:
        if not isinstance(s, Scenario):
            raise ScenarioError(f"expected es.Scenario, got {type(s).__name__}")
        if s.name in seen:
            raise ScenarioError(f"scenario {s.name!r}: name: duplicate scenario name")
        seen.add(s.name)
        s.validate(spec)
    shape = (shape or BatchShape()).fit(spec, scenarios)
    n_slots, n_commands = shape.fault_slots, shape.command_rows
    slots = [_slots(spec, s) for s in scenarios]
    # the engine file's feedback and noise, built once for the batch
    base = plant.scenario_params(spec, params)
    # and each distinct fault list's tables once, stacked once (a sweep's scenarios differ
    # in their seeds), the seeds set as one array
    keys = [repr(x) for x in slots]
    tables = {}
    for k, x in zip(keys, slots):
        if k not in tables:
            tables[k] = plant.scenario_arrays.with_faults(base, params, faults=x, n_slots=n_slots,
                                                          n_windows=shape.fault_windows)
    scen = plant.stack([tables[k] for k in keys])
    scen = dataclasses.replace(scen, seed=np.stack([plant.scenario_arrays.seed_leaf(s.seed) for s in scenarios]))
    # one initial state per distinct initial condition (two compiled dispatches each, `plant.init_states`)
    keys = list(dict.fromkeys((s.initial.crank_deg, s.initial.speed_rpm, s.load.scale) for s in scenarios))
    initial = dict(zip(keys, plant.init_states(params, keys)))
    state = plant.stack([initial[s.initial.crank_deg, s.initial.speed_rpm, s.load.scale] for s in scenarios])
    b, c = len(scenarios), spec.n_cyl
    t = np.full((b, n_commands), np.inf)
    values = {k: np.full((b, n_commands), np.nan) for k in COMMAND_FIELDS}
    offsets = np.full((b, n_commands, c), np.nan)
    for i, s in enumerate(scenarios):
        for j, cmd in enumerate(s.commands):
            t[i, j] = cmd.t_s
            for k in COMMAND_FIELDS:
                v = getattr(cmd, k)
                if v is not None:
                    values[k][i, j] = FUEL_MODES.index(v) if k == "fuel_mode" else float(v)
            if cmd.soi_offsets_deg is not None:
                offsets[i, j] = cmd.soi_offsets_deg
    bus = np.full((b, shape.bus_windows, 2), np.inf)
    for i, s in enumerate(scenarios):
        x = _bus(s)
        if x:
            bus[i, :len(x)] = x
    dtype = params.dt_s.dtype
    return ScenarioBatch(
        names=tuple(s.name for s in scenarios), duration_s=np.array([s.duration_s for s in scenarios]),
        scen=scen, state=state, load_scale=np.array([s.load.scale for s in scenarios], dtype=dtype),
        commands=CommandTable(t_s=t, values=values, soi_offsets_deg=offsets), bus_loss=bus,
        scenarios=scenarios)
