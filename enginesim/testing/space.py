"""The space of scenarios an engine can be fuzzed over, written once as draws from finite
domains, so that hypothesis strategies (`strategies`) and the batched falsifier
(`enginesim.fuzz`) explore the same scenarios.

Every value comes from `pick(domain)`: hypothesis maps it to an integer it shrinks toward
0, the falsifier to a random integer. Index 0 of every domain is its simplest value (no
value, the earliest time, the first module, a permanent fault), so shrinking heads for
fewer, earlier and simpler faults. Every scenario a space makes is valid for its engine:
ranges come from the engine file (sensor spans, module and pump counts, actuators it has).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from ..sim import faults as flt
from ..plant.params import actuator_layout
from ..sim.scenario import BatchShape, Command, Initial, Scenario
from ..spec import EngineSpec


@dataclass(frozen=True)
class Choice:
    """One of `values`; the first is the simplest."""
    values: tuple

    @property
    def size(self) -> int:
        return len(self.values)

    def value(self, k: int):
        return self.values[k]


@dataclass(frozen=True)
class Grid:
    """lo, lo + step, ... up to hi; lo is the simplest."""
    lo: float
    hi: float
    step: float

    @property
    def size(self) -> int:
        return int(math.floor((self.hi - self.lo) / self.step + 1e-9)) + 1

    def value(self, k: int) -> float:
        return _round(self.lo + k * self.step)


@dataclass(frozen=True)
class Signed:
    """0, +step, -step, +2 step, ... up to +-limit: small magnitudes are the simplest."""
    limit: float
    step: float

    @property
    def size(self) -> int:
        return 2 * int(math.floor(self.limit / self.step + 1e-9)) + 1

    def value(self, k: int) -> float:
        return _round((1 if k % 2 else -1) * ((k + 1) // 2) * self.step)


Domain = Choice | Grid | Signed
Pick = Callable[[Domain], object]


def _round(x: float) -> float:
    return float(f"{x:.6g}") + 0.0   # + 0.0: no -0.0


def _nice(x: float) -> float:
    """A round step near x (1, 2 or 5 times a power of ten), so drawn values read well."""
    e = math.floor(math.log10(x))
    return min((m * 10 ** e for m in (1, 2, 5, 10)), key=lambda v: abs(math.log(v / x)))


FAULT_KINDS = ("CCMDropout", "SensorFault", "ActuatorFault", "PumpFailure", "BusLoss", "GasSupplyTrip",
               "LoadStep")
LEVELS = Choice((0.8, 0.6, 0.9, 0.7, 0.5, 1.0, 0.4, 0.3))   # x rated speed; a service point first
LENGTHS_S = (math.inf, 1.0, 2.0, 5.0, 10.0, 0.5, 20.0)   # permanent first: the simplest


@dataclass(frozen=True)
class FaultSpace:
    """Faults and operating points for one engine and scenario length.

    onset times lie on a 0.1 s grid in [t_min_s, t_max_s] (default: 1 s to 5 s before the
    end); `kinds` limits the fault kinds (default: every kind the engine has); at most
    `max_faults` per scenario. `shape()` pads every scenario of the space to one
    BatchShape, so all of them share one compiled program."""
    spec: EngineSpec = field(repr=False)
    duration_s: float = 30.0
    max_faults: int = 3
    kinds: tuple[str, ...] | None = None
    t_min_s: float = 1.0
    t_max_s: float | None = None

    def __post_init__(self):
        kinds = tuple(k for k in (self.kinds or FAULT_KINDS)
                      if k != "GasSupplyTrip" or self.spec.dual_fuel)
        unknown = [k for k in kinds if k not in FAULT_KINDS]
        if unknown or not kinds:
            raise ValueError(f"kinds: unknown fault kind {unknown[0]!r} (known: {', '.join(FAULT_KINDS)})"
                             if unknown else "kinds: none of them applies to the engine")
        object.__setattr__(self, "kinds", kinds)
        t_max = self.duration_s - 5.0 if self.t_max_s is None else self.t_max_s
        t_max = min(t_max, self.duration_s)
        if not 0.0 <= self.t_min_s <= t_max:
            raise ValueError(f"t_min_s/t_max_s: need 0 <= {self.t_min_s} <= {t_max} (duration {self.duration_s} s)")
        object.__setattr__(self, "t_max_s", t_max)

    # --- shapes
    def shape(self, rows: int | None = None, command_rows: int = 8) -> BatchShape:
        return BatchShape(rows=rows, fault_slots=max(8, self.max_faults), command_rows=command_rows,
                          fault_windows=max(2, self.max_faults), bus_windows=max(1, self.max_faults))

    # --- faults
    def onset(self, pick: Pick) -> float:
        return pick(Grid(self.t_min_s, self.t_max_s, 0.1))

    def window(self, pick: Pick) -> dict:
        t_on = self.onset(pick)
        length = pick(Choice(LENGTHS_S))
        return {"t_on_s": t_on, "t_off_s": _round(t_on + length) if math.isfinite(length) else math.inf}

    def fault(self, pick: Pick, kind: str | None = None):
        """One fault; `kind` fixed or drawn from the space's kinds."""
        spec = self.spec
        kind = kind or pick(Choice(self.kinds))
        w = self.window(pick)
        if kind == "CCMDropout":
            return flt.CCMDropout(ccm=int(pick(Grid(1, spec.ccm.count, 1))), **w)
        if kind == "SensorFault":
            return self.sensor_fault(pick, pick(Choice(spec.sensor_names)), w)
        if kind == "ActuatorFault":
            return self.actuator_fault(pick, w)
        if kind == "PumpFailure":
            return flt.PumpFailure(pump=int(pick(Grid(1, spec.fuel_pumps.count, 1))), **w)
        if kind == "BusLoss":
            return flt.BusLoss(**w)
        if kind == "GasSupplyTrip":
            return flt.GasSupplyTrip(**w)
        if kind == "LoadStep":
            return flt.LoadStep(scale=_round(1.0 + pick(Signed(0.7, 0.05))), **w)
        raise ValueError(f"kind: unknown fault kind {kind!r}")

    def sensor_fault(self, pick: Pick, sensor: str, w: dict, modes=tuple(flt.SENSOR_MODES)):
        span = self.sensor_span(sensor)
        mode = pick(Choice(modes))
        value = 0.0
        if mode == "offset":
            value = pick(Signed(0.2 * span, _nice(0.01 * span)))
        elif mode == "drift":          # per s
            value = pick(Signed(0.02 * span, _nice(0.001 * span)))
        elif mode == "noise":          # standard deviation
            value = pick(Grid(0.0, 0.05 * span, _nice(0.005 * span)))
        return flt.SensorFault(sensor=sensor, mode=mode, value=value, **w)

    def sensor_span(self, sensor: str) -> float:
        s, _ = self.spec.sensor_channels()[self.spec.sensor_names.index(sensor)]
        return s.hi - s.lo

    def actuator_fault(self, pick: Pick, w: dict):
        spec = self.spec
        present = {g: n for g, _, n in actuator_layout(spec) if n}
        actuator = pick(Choice(tuple(present)))
        if actuator in ("injector", "pilot"):
            per = present[actuator] // spec.n_cyl
            index = (int(pick(Grid(1, spec.n_cyl, 1))), int(pick(Grid(1, per, 1))))
        else:
            index = int(pick(Grid(1, present[actuator], 1)))
        mode = pick(Choice(tuple(flt.ACTUATOR_MODES)))
        value = pick(Grid(0.0, 1.0, 0.1)) if mode == "stuck" else 0.0
        return flt.ActuatorFault(actuator=actuator, index=index, mode=mode, value=value, **w)

    def faults(self, pick: Pick) -> tuple:
        n = int(pick(Grid(0, self.max_faults, 1)))
        return tuple(self.fault(pick) for _ in range(n))

    # --- operating points
    def initial(self, pick: Pick, warm: bool | None = None) -> Initial:
        """Standstill at a crank angle (1 deg grid), or running at one of LEVELS x rated speed."""
        rated = self.spec.engine.rated_speed_rpm
        warm = pick(Choice((True, False))) if warm is None else warm
        if not warm:
            return Initial(crank_deg=pick(Grid(0.0, 359.0, 1.0)), speed_rpm=0.0)
        return Initial(speed_rpm=_round(rated * pick(LEVELS)))

    def commands(self, pick: Pick, initial: Initial) -> tuple[Command, ...]:
        """The setpoint (and a start order from standstill) at 0 s, then up to two setpoint
        changes; on a dual-fuel engine, maybe a transfer to gas."""
        rated = self.spec.engine.rated_speed_rpm
        first = initial.speed_rpm / rated if initial.speed_rpm > 0 else pick(LEVELS)
        cmds = [Command(t_s=0.0, start=True if initial.speed_rpm == 0 else None,
                        speed_setpoint_rpm=_round(first * rated))]
        times = sorted(self.onset(pick) for _ in range(int(pick(Grid(0, 2, 1)))))
        cmds += [Command(t_s=t, speed_setpoint_rpm=_round(pick(LEVELS) * rated)) for t in times]
        if self.spec.dual_fuel and pick(Choice((False, True))):
            cmds.append(Command(t_s=self.onset(pick), fuel_mode="gas"))
        return tuple(sorted(cmds, key=lambda c: c.t_s))

    def scenario(self, pick: Pick, name: str, *, warm: bool | None = None, faults=None) -> Scenario:
        """Initial condition, commands, faults (drawn, or from the callable `faults`), seed."""
        initial = self.initial(pick, warm)
        commands = self.commands(pick, initial)
        fl = self.faults(pick) if faults is None else faults()
        return Scenario(name=name, duration_s=self.duration_s, initial=initial, commands=commands, faults=fl,
                        seed=int(pick(Grid(0, 2 ** 16 - 1, 1))))
