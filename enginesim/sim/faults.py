"""The fault catalogue of a scenario (`es.faults`). Indices are 1-based, as in the signal
names (CCM 2, pump 1, cylinder 3); times in s from the scenario start; a fault without
`t_off_s` lasts to the end.

Each fault checks itself against an engine (`check(spec)`, raising ValueError naming the
field) and packs into a plant fault slot (`slots(spec)`); `BusLoss` acts on the remote
control bus in the driver, not in the plant, so it has no slot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..plant import fault_table as codes
from ..plant.params import actuator_layout
from ..spec import EngineSpec

INF = math.inf
SENSOR_MODES = {"loss": codes.SENSOR_LOSS, "stuck": codes.SENSOR_STUCK, "offset": codes.SENSOR_OFFSET,
                "drift": codes.SENSOR_DRIFT, "noise": codes.SENSOR_NOISE}
# mode -> (plant kind, value override or None to take the fault's value)
ACTUATOR_MODES = {"stuck_closed": (codes.ACT_STUCK, 0.0), "stuck_open": (codes.ACT_STUCK, 1.0),
                  "stuck": (codes.ACT_STUCK, None), "open_circuit": (codes.ACT_OPEN_CIRCUIT, 0.0),
                  "short_circuit": (codes.ACT_SHORT_CIRCUIT, 0.0)}
ACTUATORS = ("injector", "pilot", "exhaust_valve", "gas_valve", "start_air", "lube", "fcv", "pilot_fcv")
BUSES = ("rcs",)


def _window(f) -> None:
    for key in ("t_on_s", "t_off_s"):
        v = getattr(f, key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or math.isnan(v):
            raise ValueError(f"{key}: expected a number, got {v!r}")
    if not 0.0 <= f.t_on_s < INF:
        raise ValueError(f"t_on_s: must be finite and >= 0, got {f.t_on_s}")
    if not f.t_off_s > f.t_on_s:
        raise ValueError(f"t_off_s: must be after t_on_s ({f.t_on_s}), got {f.t_off_s}")


def _index(key: str, value, count: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{key}: expected an integer, got {value!r}")
    if not 1 <= value <= count:
        raise ValueError(f"{key}: {what} {value} does not exist (1..{count})")
    return value - 1


def _finite(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{key}: expected a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class CCMDropout:
    """A cylinder control module goes dead: its cylinder outputs and common functions stop."""
    ccm: int
    t_on_s: float
    t_off_s: float = INF

    def slots(self, spec: EngineSpec):
        _window(self)
        k = _index("ccm", self.ccm, spec.ccm.count, "CCM")
        return [(codes.CCM_DROPOUT, k, self.t_on_s, self.t_off_s, 0.0)]


@dataclass(frozen=True)
class SensorFault:
    """mode: loss (0 mA, invalid), stuck (holds its reading), offset (+value), drift
    (+value per s), noise (extra noise, standard deviation value); in the signal's unit."""
    sensor: str
    mode: str
    t_on_s: float
    t_off_s: float = INF
    value: float = 0.0

    def slots(self, spec: EngineSpec):
        _window(self)
        names = spec.sensor_names
        if self.sensor not in names:
            raise ValueError(f"sensor: unknown sensor {self.sensor!r} (engine {spec.name}: {', '.join(names[:6])}, ...)")
        if self.mode not in SENSOR_MODES:
            raise ValueError(f"mode: must be one of {', '.join(SENSOR_MODES)}, got {self.mode!r}")
        value = _finite("value", self.value)
        if self.mode == "noise" and value < 0:
            raise ValueError(f"value: noise standard deviation must be >= 0, got {value}")
        return [(SENSOR_MODES[self.mode], names.index(self.sensor), self.t_on_s, self.t_off_s, value)]


@dataclass(frozen=True)
class ActuatorFault:
    """actuator: injector or pilot (index = (cylinder, injector)), exhaust_valve, gas_valve,
    start_air, lube (index = cylinder), fcv (index = pump), pilot_fcv (index = 1).
    mode: stuck_closed, stuck_open, stuck (value = position 0-1), open_circuit, short_circuit
    (the actuator is dead and the ECS sees the diagnostic flag)."""
    actuator: str
    index: int | tuple[int, int]
    mode: str
    t_on_s: float
    t_off_s: float = INF
    value: float = 0.0

    def channel(self, spec: EngineSpec) -> int:
        layout = {g: (off, n) for g, off, n in actuator_layout(spec)}
        if self.actuator not in ACTUATORS:
            raise ValueError(f"actuator: must be one of {', '.join(ACTUATORS)}, got {self.actuator!r}")
        off, n = layout[self.actuator]
        if n == 0:
            raise ValueError(f"actuator: engine {spec.name} has no {self.actuator}")
        if self.actuator in ("injector", "pilot"):
            per = n // spec.n_cyl
            if not (isinstance(self.index, (tuple, list)) and len(self.index) == 2):
                raise ValueError(f"index: {self.actuator} faults take (cylinder, injector), got {self.index!r}")
            cyl = _index("index[0]", self.index[0], spec.n_cyl, "cylinder")
            k = _index("index[1]", self.index[1], per, f"{self.actuator} of the cylinder")
            return off + cyl * per + k
        what = {"fcv": "pump", "pilot_fcv": "pilot pump"}.get(self.actuator, "cylinder")
        return off + _index("index", self.index, n, what)

    def slots(self, spec: EngineSpec):
        _window(self)
        channel = self.channel(spec)
        if self.mode not in ACTUATOR_MODES:
            raise ValueError(f"mode: must be one of {', '.join(ACTUATOR_MODES)}, got {self.mode!r}")
        kind, value = ACTUATOR_MODES[self.mode]
        if value is None:
            value = _finite("value", self.value)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"value: a stuck position is 0 (closed) to 1 (open), got {value}")
        return [(kind, channel, self.t_on_s, self.t_off_s, value)]


@dataclass(frozen=True)
class PumpFailure:
    """A main fuel pump delivers nothing."""
    pump: int
    t_on_s: float
    t_off_s: float = INF

    def slots(self, spec: EngineSpec):
        _window(self)
        k = _index("pump", self.pump, spec.fuel_pumps.count, "pump")
        return [(codes.PUMP_FAILURE, k, self.t_on_s, self.t_off_s, 0.0)]


@dataclass(frozen=True)
class BusLoss:
    """Remote control commands (telegraph, bridge) no longer arrive. Acts in the driver."""
    t_on_s: float
    t_off_s: float = INF
    bus: str = "rcs"

    def slots(self, spec: EngineSpec):
        _window(self)
        if self.bus not in BUSES:
            raise ValueError(f"bus: must be one of {', '.join(BUSES)}, got {self.bus!r}")
        return []


@dataclass(frozen=True)
class GasSupplyTrip:
    """The gas valve unit shuts off, vents and purges with inert gas (dual-fuel only)."""
    t_on_s: float
    t_off_s: float = INF

    def slots(self, spec: EngineSpec):
        _window(self)
        if not spec.dual_fuel:
            raise ValueError(f"GasSupplyTrip: engine {spec.name} has no gas supply")
        return [(codes.GAS_TRIP, 0, self.t_on_s, self.t_off_s, 0.0)]


@dataclass(frozen=True)
class LoadStep:
    """The propeller torque is multiplied by `scale` (> 1 a load step, < 1 propeller
    emergence in heavy weather) from t_on_s to t_off_s."""
    t_on_s: float
    scale: float
    t_off_s: float = INF

    def slots(self, spec: EngineSpec):
        _window(self)
        scale = _finite("scale", self.scale)
        if not 0.0 <= scale <= 3.0:
            raise ValueError(f"scale: must be 0-3, got {scale}")
        return [(codes.LOAD_SCALE, 0, self.t_on_s, self.t_off_s, scale)]


def PropellerEmergence(t_on_s: float, t_off_s: float, scale: float = 0.3) -> LoadStep:
    """The propeller comes partly out of the water: the load drops to `scale` for a while."""
    return LoadStep(t_on_s=t_on_s, scale=scale, t_off_s=t_off_s)


FAULT_TYPES = (CCMDropout, SensorFault, ActuatorFault, PumpFailure, BusLoss, GasSupplyTrip, LoadStep)
