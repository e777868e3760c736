"""Engine definitions: the validated, frozen `EngineSpec` read from an engine TOML file.

An engine file has one TOML table per dataclass below; every key is a field of that
dataclass, in the engineering unit its name ends with (bar, rpm, deg, mm, kW, ...). The
dataclasses are the schema: types come from the annotations, bounds from the field
metadata, so the validator and the documentation of a key cannot drift apart.

Angles are crank degrees after the cylinder's own top dead centre (TDC); a two-stroke
cycle is one revolution, so every window is read modulo 360.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import typing
from dataclasses import dataclass, field

from .tomltypes import coerce


class EngineFileError(ValueError):
    """A bad engine file. The message is one line: file, table.key and the problem."""


def _num(unit: str, lo: float | None = None, hi: float | None = None, *, open_lo: bool = False,
         length: str | None = None, choices: tuple = ()):
    return field(metadata=dict(unit=unit, lo=lo, hi=hi, open_lo=open_lo, length=length,
                               choices=choices))


@dataclass(frozen=True)
class EngineInfo:
    name: str = _num("")
    description: str = _num("")
    fuel: str = _num("", choices=("diesel", "dual-fuel"))
    rated_power_kw: float = _num("kW", 0, 150_000, open_lo=True)
    rated_speed_rpm: float = _num("rpm", 0, 250, open_lo=True)


@dataclass(frozen=True)
class Geometry:
    cylinders: int = _num("", 3, 14)
    bore_mm: float = _num("mm", 0, 1200, open_lo=True)
    stroke_mm: float = _num("mm", 0, 4000, open_lo=True)
    conrod_mm: float = _num("mm", 0, 20_000, open_lo=True)
    compression_ratio: float = _num("", 1, 30, open_lo=True)
    # TDC angle of each cylinder (1-based order), cylinder 1 at 0.
    firing_angles_deg: tuple[float, ...] = _num("deg", 0, 360, length="geometry.cylinders")


@dataclass(frozen=True)
class ScavengePorts:
    # Ports open when the piston crown passes below them; closing is symmetric about BDC.
    open_deg: float = _num("deg", 90, 180, open_lo=True)
    effective_width_mm: float = _num("mm", 0, 20_000, open_lo=True)   # sum of port widths
    flow_coefficient: float = _num("", 0, 1, open_lo=True)


@dataclass(frozen=True)
class ExhaustValve:
    diameter_mm: float = _num("mm", 0, 2_000, open_lo=True)
    max_lift_mm: float = _num("mm", 0, 1_000, open_lo=True)
    flow_coefficient: float = _num("", 0, 1, open_lo=True)
    opening_time_ms: float = _num("ms", 0, 500, open_lo=True)   # 0 -> full lift
    closing_time_ms: float = _num("ms", 0, 500, open_lo=True)   # full lift -> 0
    open_deg: float = _num("deg", 0, 360)    # nominal command, used until an ECS sets it
    close_deg: float = _num("deg", 0, 360)


@dataclass(frozen=True)
class StartAir:
    valve_diameter_mm: float = _num("mm", 0, 2_000, open_lo=True)
    flow_coefficient: float = _num("", 0, 1, open_lo=True)
    supply_pressure_bar: float = _num("bar", 1, 60)
    supply_temperature_c: float = _num("degC", -20, 100)
    open_deg: float = _num("deg", 0, 360)
    close_deg: float = _num("deg", 0, 360)


@dataclass(frozen=True)
class GasProperties:
    # kappa: the one the flow function through ports and valves is fitted with (the paper,
    # sec. "Simplified Thermodynamics", keeps it constant); the cylinder charge's c_v and
    # kappa follow its temperature and composition (docs/physics.md).
    kappa: float = _num("", 1, 1.67, open_lo=True)
    gas_constant_j_per_kg_k: float = _num("J/(kg K)", 0, 5_000, open_lo=True)
    # Above this downstream/upstream pressure ratio the nozzle flow is linearised so its
    # slope stays finite as the ratio tends to 1 (no step-to-step chatter).
    linear_flow_pressure_ratio: float = _num("", 0.8, 0.999)


@dataclass(frozen=True)
class WiebeLaw:
    """The diesel's heat release as a Wiebe function in crank angle (docs/physics.md "Heat
    release laws"): from each injection's start, after ignition_delay_ms, the fuel injected
    so far burns along x = 1 - exp(-shape_a (phi / duration_deg)^(form_m + 1))."""
    shape_a: float = _num("", 0, 20, open_lo=True)             # 6.908: 99.9 % burned at duration_deg
    form_m: float = _num("", 0, 5)                             # form factor: small = fast early release
    duration_deg: float = _num("deg", 0, 180, open_lo=True)
    ignition_delay_ms: float = _num("ms", 0, 50)


@dataclass(frozen=True)
class Combustion:
    lhv_diesel_mj_per_kg: float = _num("MJ/kg", 0, 100, open_lo=True)
    # the diesel's heat release: "paper" (sec. "Fuel Injection": a rectangular rate through
    # a PT1 of heat_release_lag_ms) or "wiebe" (the [combustion.wiebe] table)
    heat_release_law: str = _num("", choices=("paper", "wiebe"))
    heat_release_lag_ms: float = _num("ms", 0, 200, open_lo=True)    # PT1 time constant
    injection_start_deg: float = _num("deg", -40, 40)    # nominal SOI, negative = before TDC
    rated_bsfc_g_per_kwh: float = _num("g/kWh", 100, 300)
    ignition_temperature_c: float = _num("degC", 100, 1500)    # below it injected diesel does not burn
    stoichiometric_air_fuel_ratio: float = _num("", 1, 40)      # kg air per kg diesel
    pmax_limit_bar: float = _num("bar", 20, 500)                # the engine's firing pressure limit
    wiebe: WiebeLaw = None                                       # read where heat_release_law = "wiebe"


@dataclass(frozen=True)
class SafetyValve:
    """The cylinder cover's safety (relief) valve, venting to the exhaust side: shut below
    its opening pressure, fully open at full_open_pressure_bar, linear between."""
    opening_pressure_bar: float = _num("bar", 20, 600)
    full_open_pressure_bar: float = _num("bar", 20, 700)
    diameter_mm: float = _num("mm", 0, 500, open_lo=True)
    flow_coefficient: float = _num("", 0, 1, open_lo=True)


@dataclass(frozen=True)
class WallHeat:
    """Heat lost to the combustion chamber's walls by Woschni's correlation (docs/physics.md
    "Wall heat"): the correlation's coefficient times calibration_factor, and the surface
    temperatures of the cover (head), the piston crown and the liner."""
    calibration_factor: float = _num("", 0, 10)       # 0: adiabatic walls
    head_temperature_c: float = _num("degC", 20, 800)
    piston_temperature_c: float = _num("degC", 20, 800)
    liner_temperature_c: float = _num("degC", 20, 800)


@dataclass(frozen=True)
class Rail:
    """A common rail (paper sec. "Fuel oil system"): constant volume, fluid bulk modulus."""
    volume_l: float = _num("l", 0, 100_000, open_lo=True)
    bulk_modulus_bar: float = _num("bar", 0, 100_000, open_lo=True)
    fuel_density_kg_per_m3: float = _num("kg/m3", 500, 1200)
    feed_p_bar: float = _num("bar", 0, 50)           # booster pump; the rail never falls below
    relief_set_bar: float = _num("bar", 0, 3000, open_lo=True)
    relief_gain_l_per_s_bar: float = _num("l/(s bar)", 0, 1_000, open_lo=True)
    nominal_p_bar: float = _num("bar", 0, 3000, open_lo=True)   # initial value, running start


@dataclass(frozen=True)
class Pumps:
    """Plunger pumps with an upstream flow control valve, V_in = min(V(speed), V(FCV))
    (paper figs. 7-8). V_max is the geometric delivery of one pump at rated pump speed."""
    count: int = _num("", 1, 12)
    plungers: int = _num("", 1, 12)
    plunger_diameter_mm: float = _num("mm", 0, 2_000, open_lo=True)
    effective_stroke_mm: float = _num("mm", 0, 1_000, open_lo=True)
    strokes_per_rev: float = _num("", 0, 20, open_lo=True)   # per plunger and crank revolution
    speed_coefficient: float = _num("", 0, 1.5, open_lo=True)    # V(speed) = c n_rel V_max
    fcv_coefficients: tuple[float, ...] = _num("", -1, 1)         # V(FCV) = (a x^2 + b x) V_max
    fcv_pct_per_unit: float = _num("%", 0, 100, open_lo=True)     # x = FCV % / this


@dataclass(frozen=True)
class ElectricPump:
    """The pilot-fuel pump: electrically driven, so FCV law only (no speed dependence)."""
    vmax_l_per_min: float = _num("l/min", 0, 10_000, open_lo=True)
    speed_coefficient: float = _num("", 0, 1.5, open_lo=True)
    fcv_coefficients: tuple[float, ...] = _num("", -1, 1)
    fcv_pct_per_unit: float = _num("%", 0, 100, open_lo=True)


@dataclass(frozen=True)
class InjectorMap:
    """Injector characteristic points (paper fig. 5): command duration and injected volume
    per injector and pulse at the response time, end of the ballistic phase and a point of
    the fully open phase, measured at a low (P1-P3) and a high (P4-P6) rail pressure."""
    per_cylinder: int = _num("", 1, 4)
    low_p_bar: float = _num("bar", 0, 3000, open_lo=True)
    high_p_bar: float = _num("bar", 0, 3000, open_lo=True)
    low_duration_ms: tuple[float, ...] = _num("ms", 0, 200)      # P1, P2, P3
    low_volume_cm3: tuple[float, ...] = _num("cm3", 0, 1000)
    high_duration_ms: tuple[float, ...] = _num("ms", 0, 200)     # P4, P5, P6
    high_volume_cm3: tuple[float, ...] = _num("cm3", 0, 1000)


@dataclass(frozen=True)
class PilotSystem:
    rail: Rail
    pump: ElectricPump
    injectors: InjectorMap
    injection_start_deg: float = _num("deg", -40, 40)
    heat_release_lag_ms: float = _num("ms", 0, 200, open_lo=True)


@dataclass(frozen=True)
class GasAdmission:
    """Gas valve unit (emulated) feeding one gas admission valve per cylinder."""
    lhv_mj_per_kg: float = _num("MJ/kg", 0, 100, open_lo=True)
    gas_constant_j_per_kg_k: float = _num("J/(kg K)", 0, 5_000, open_lo=True)
    supply_temperature_c: float = _num("degC", -50, 100)
    max_supply_p_bar: float = _num("bar", 1, 20)
    nominal_p_bar: float = _num("bar", 1, 20)           # GVU setpoint until the ECS sets one
    ramp_bar_per_s: float = _num("bar/s", 0, 10_000, open_lo=True)
    vent_bar_per_s: float = _num("bar/s", 0, 10_000, open_lo=True)   # after shut-off or trip
    purge_flush_s: float = _num("s", 0, 3_600, open_lo=True)        # inert gas flushed out after
    valve_diameter_mm: float = _num("mm", 0, 2_000, open_lo=True)
    flow_coefficient: float = _num("", 0, 1, open_lo=True)
    opening_time_ms: float = _num("ms", 0, 200, open_lo=True)
    closing_time_ms: float = _num("ms", 0, 200, open_lo=True)
    open_deg: float = _num("deg", 0, 360)      # nominal admission window command
    close_deg: float = _num("deg", 0, 360)
    burn_duration_deg: float = _num("deg", 0, 120, open_lo=True)   # rectangular release
    heat_release_lag_ms: float = _num("ms", 0, 200, open_lo=True)
    ignition_temperature_c: float = _num("degC", 100, 1500)    # below it the pilot-lit gas does not burn
    stoichiometric_air_fuel_ratio: float = _num("", 1, 40)      # kg air per kg fuel gas
    rich_limit_lambda: float = _num("", 0, 1, open_lo=True)     # richer premixed gas does not burn


@dataclass(frozen=True)
class Characteristic:
    """A feedback signal's dynamics (paper sec. "Modular approach"): dead time, then a
    first-order lag, then a rate limit (0 = none). Each is changeable per scenario."""
    dead_time_ms: float = _num("ms", 0, 1000)
    lag_ms: float = _num("ms", 0, 600000)
    rate_per_s: float = _num("unit/s", 0, 1e9)


@dataclass(frozen=True)
class Feedback:
    max_dead_time_ms: float = _num("ms", 1, 1000)      # ring buffer length (static)
    ev_pos: Characteristic
    gav_pos: Characteristic
    lube: Characteristic                  # lag_ms is the rise; lube_fall_ms the decay
    servo_oil: Characteristic
    scav: Characteristic
    exh_rec: Characteristic
    tc_speed: Characteristic
    exh_temp: Characteristic
    lube_peak_bar: float = _num("bar", 0, 300, open_lo=True)
    lube_fall_ms: float = _num("ms", 0, 10000, open_lo=True)
    servo_oil_bar: float = _num("bar", 0, 400, open_lo=True)
    tc_speed_rpm: tuple[float, ...] = _num("rpm", 0, 40000, length="receivers.load_pct")


# Feedback signal groups: the Characteristic fields of [feedback], in this order.
FEEDBACK_GROUPS = ("ev_pos", "gav_pos", "lube", "servo_oil", "scav", "exh_rec", "tc_speed", "exh_temp")

SIGNALS_ENGINE = ("speed_rpm", "crank_deg", "rail_p_bar", "pilot_rail_p_bar", "gas_p_bar",
                  "scav_p_bar", "exh_rec_p_bar", "tc_speed_rpm", "servo_oil_p_bar")
SIGNALS_CYLINDER = ("p_cyl_bar", "ev_pos_pct", "gav_pos_pct", "lube_p_bar", "exh_t_c")


@dataclass(frozen=True)
class Sensor:
    """A measurement the ECS sees: a signal on a 4-20 mA loop over [lo, hi] with noise.
    A per-cylinder signal makes one sensor per cylinder, named `<name>_<i>`."""
    name: str = _num("")
    signal: str = _num("", choices=SIGNALS_ENGINE + SIGNALS_CYLINDER)
    lo: float = _num("", -1e6, 1e6)
    hi: float = _num("", -1e6, 1e6)
    noise: float = _num("", 0, 1e6)     # standard deviation, in the signal's unit


@dataclass(frozen=True)
class Mechanics:
    inertia_kg_m2: float = _num("kg m2", 0, 1e8, open_lo=True)   # engine + shafting + propeller
    # running friction mean effective pressure a + b n + c n^2 (n in rpm, either direction)
    friction_mep_bar: float = _num("bar", 0, 10)                                  # a
    friction_mep_linear_bar_per_rpm: float = _num("bar/rpm", 0, 0.1)              # b
    friction_mep_quadratic_bar_per_rpm2: float = _num("bar/rpm2", 0, 1e-3)        # c
    friction_mep_standstill_bar: float = _num("bar", 0, 10)


@dataclass(frozen=True)
class LoadSpec:
    kind: str = _num("", choices=("propeller",))


@dataclass(frozen=True)
class Receivers:
    # Boundary conditions against the lagged engine load (indicated power / rated power).
    load_pct: tuple[float, ...] = _num("%", 0, 200)
    scavenge_p_bar: tuple[float, ...] = _num("bar", 0.5, 10, length="receivers.load_pct")
    scavenge_t_c: tuple[float, ...] = _num("degC", -20, 200, length="receivers.load_pct")
    exhaust_p_bar: tuple[float, ...] = _num("bar", 0.5, 10, length="receivers.load_pct")
    exhaust_t_c: tuple[float, ...] = _num("degC", 0, 700, length="receivers.load_pct")
    response_time_s: float = _num("s", 0, 120, open_lo=True)   # turbocharger lag
    exhaust_volume_m3: float = _num("m3", 0, 1_000, open_lo=True)   # mixes the cylinders' outflow


@dataclass(frozen=True)
class AirPath:
    """The dynamic air path (docs/physics.md "Air path"): the exhaust receiver (its volume is
    receivers.exhaust_volume_m3) emptied through the turbine, a turbocharger from simple maps
    with its rotor's inertia, the charge air cooler as an effectiveness, the scavenge
    receiver, and auxiliary blowers with a hysteresis. With `enabled` false the plant reads
    the [receivers] load tables instead; a running start takes its first air path state
    from them either way."""
    enabled: bool = _num("")
    ambient_p_bar: float = _num("bar", 0.5, 1.5)
    ambient_t_c: float = _num("degC", -40, 60)
    scavenge_volume_m3: float = _num("m3", 0, 1_000, open_lo=True)
    # compressor: speed lines (p_ratio - 1) = (rated - 1) n^2 (1 + slope (1 - phi)), n the
    # rotor speed / rated, phi the flow / (rated flow x n); efficiency
    # peak (1 - drop (phi - 1)^2 - speed_drop (1 - n)^2): lower off the design flow and on low speed lines
    compressor_pressure_ratio: float = _num("", 1, 8, open_lo=True)      # at rated speed and flow
    compressor_flow_kg_s: float = _num("kg/s", 0, 1_000, open_lo=True)
    compressor_slope: float = _num("", 0, 20, open_lo=True)
    compressor_efficiency: float = _num("", 0, 1, open_lo=True)
    compressor_efficiency_drop: float = _num("", 0, 10)
    compressor_efficiency_speed_drop: float = _num("", 0, 10)
    rotor_rated_rpm: float = _num("rpm", 0, 100_000, open_lo=True)
    rotor_inertia_kg_m2: float = _num("kg m2", 0, 1_000, open_lo=True)
    # turbine: a nozzle of the effective area (its flow parameter) to the back pressure
    turbine_area_cm2: float = _num("cm2", 0, 100_000, open_lo=True)
    turbine_efficiency: float = _num("", 0, 1, open_lo=True)
    turbine_back_p_bar: float = _num("bar", 0.5, 2)
    cooler_effectiveness: float = _num("", 0, 1)
    cooling_water_t_c: float = _num("degC", 0, 100)
    # auxiliary blowers (electric, beside the compressor): on below blower_on_bar, off above
    # blower_off_bar (scavenge receiver, absolute); fan curve flow (1 - rise / max rise)^0.5
    blower_on_bar: float = _num("bar", 0.5, 10)
    blower_off_bar: float = _num("bar", 0.5, 10)
    blower_flow_kg_s: float = _num("kg/s", 0, 1_000)
    blower_rise_bar: float = _num("bar", 0, 5, open_lo=True)


@dataclass(frozen=True)
class CCMLayout:
    count: int = _num("", 1, 24)
    cylinder_ccm: tuple[int, ...] = _num("", 1, 24, length="geometry.cylinders")
    fuel_pressure_control_ccm: tuple[int, ...] = _num("", 1, 24)   # host, then backups
    fuel_pump_fcv_ccm: tuple[int, ...] = _num("", 1, 24)           # one per fuel pump
    servo_oil_control_ccm: tuple[int, ...] = _num("", 1, 24)


_TABLES = {
    "engine": EngineInfo, "geometry": Geometry, "scavenge_ports": ScavengePorts,
    "exhaust_valve": ExhaustValve, "start_air": StartAir, "gas": GasProperties,
    "combustion": Combustion, "safety_valve": SafetyValve, "wall_heat": WallHeat, "mechanics": Mechanics,
    "load": LoadSpec,
    "receivers": Receivers, "ccm": CCMLayout, "fuel_rail": Rail, "fuel_pumps": Pumps,
    "injectors": InjectorMap, "feedback": Feedback,
}
_DUAL_FUEL_TABLES = {"pilot": PilotSystem, "gas_admission": GasAdmission}
_OPTIONAL_TABLES = {"air_path": AirPath}


@dataclass(frozen=True)
class EngineSpec:
    """A validated engine, in engineering units, exactly as its file says. Immutable."""
    engine: EngineInfo
    geometry: Geometry
    scavenge_ports: ScavengePorts
    exhaust_valve: ExhaustValve
    start_air: StartAir
    gas: GasProperties
    combustion: Combustion
    safety_valve: SafetyValve
    wall_heat: WallHeat
    mechanics: Mechanics
    load: LoadSpec
    receivers: Receivers
    ccm: CCMLayout
    fuel_rail: Rail
    fuel_pumps: Pumps
    injectors: InjectorMap
    feedback: Feedback
    sensors: tuple[Sensor, ...]
    pilot: PilotSystem | None = None
    gas_admission: GasAdmission | None = None
    air_path: AirPath | None = None
    source: str = field(default="", compare=False)

    @property
    def dual_fuel(self) -> bool:
        return self.engine.fuel == "dual-fuel"

    def sensor_channels(self) -> list[tuple[Sensor, int | None]]:
        """(sensor, cylinder index or None) for every sensor channel: per-cylinder sensors
        expand to one channel per cylinder."""
        return [(s, i) for s in self.sensors
                for i in (range(self.n_cyl) if s.signal in SIGNALS_CYLINDER else [None])]

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """Every sensor channel's name, per-cylinder ones as `<name>_<i>` (1-based)."""
        return tuple(s.name if i is None else f"{s.name}_{i + 1}" for s, i in self.sensor_channels())

    @property
    def name(self) -> str:
        return self.engine.name

    @property
    def n_cyl(self) -> int:
        return self.geometry.cylinders

    @property
    def swept_volume_m3(self) -> float:
        g = self.geometry
        return math.pi / 4 * (g.bore_mm / 1e3) ** 2 * g.stroke_mm / 1e3

    @property
    def propeller_k_w_per_rpm3(self) -> float:
        """Propeller law constant P = k n^3 through the rating point (sec. "Torque computation")."""
        return self.engine.rated_power_kw * 1e3 / self.engine.rated_speed_rpm ** 3

    @property
    def rated_fuel_kg_per_cycle(self) -> float:
        """Fuel per cylinder and cycle at rating for the file's (estimated) rated BSFC."""
        e = self.engine
        fuel_kg_s = self.combustion.rated_bsfc_g_per_kwh * e.rated_power_kw / 3.6e6
        return fuel_kg_s / (self.n_cyl * e.rated_speed_rpm / 60.0)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        if d["air_path"] is None:      # (an engine without one keeps the digest it had)
            d.pop("air_path")
        return d

    def digest(self) -> str:
        """Content hash of the engine (independent of file formatting and comments)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ----------------------------------------------------------------------------- parsing

def _check_value(where: str, value, ftype, meta: dict):
    origin = typing.get_origin(ftype)
    if origin is tuple:
        elem = typing.get_args(ftype)[0]
        if not isinstance(value, list) or not value:
            raise ValueError(f"{where}: expected a non-empty list, got {value!r}")
        return tuple(_check_value(f"{where}[{i}]", v, elem, meta) for i, v in enumerate(value))
    value = coerce(value, ftype, where)
    if ftype is str:
        if meta["choices"] and value not in meta["choices"]:
            raise ValueError(f"{where}: must be one of {', '.join(meta['choices'])}, got {value!r}")
        return value
    if ftype is float and not math.isfinite(value):
        raise ValueError(f"{where}: must be finite, got {value!r}")
    lo, hi, unit = meta["lo"], meta["hi"], meta["unit"]
    u = f" {unit}" if unit else ""
    if lo is not None and (value <= lo if meta["open_lo"] else value < lo):
        raise ValueError(f"{where}: must be {'>' if meta['open_lo'] else '>='} {lo}{u}, got {value}")
    if hi is not None and value > hi:
        raise ValueError(f"{where}: must be <= {hi}{u}, got {value}")
    return value


def _parse_table(where: str, table, cls):
    """One TOML table into dataclass `cls`; nested dataclass fields are sub-tables."""
    if not isinstance(table, dict):
        raise ValueError(f"[{where}]: missing table" if table is None else f"[{where}]: expected a table")
    names = [f.name for f in dataclasses.fields(cls)]
    extra = sorted(set(table) - set(names))
    if extra:
        raise ValueError(f"{where}.{extra[0]}: unknown key")
    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        key = f"{where}.{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            # a sub-table with a default of None is optional (`_check_consistency` says when
            # it is needed)
            optional = f.default is None and f.name not in table
            values[f.name] = None if optional else _parse_table(key, table.get(f.name), hints[f.name])
            continue
        if f.name not in table:
            raise ValueError(f"{key}: missing key")
        values[f.name] = _check_value(key, table[f.name], hints[f.name], f.metadata)
    return cls(**values)


def _build(raw: dict) -> EngineSpec:
    known = {**_TABLES, **_DUAL_FUEL_TABLES, **_OPTIONAL_TABLES, "sensor": None}
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise ValueError(f"[{unknown[0]}]: unknown table (known: {', '.join(known)})")
    parts = {t: _parse_table(t, raw.get(t), cls) for t, cls in _TABLES.items()}
    dual = parts["engine"].fuel == "dual-fuel"
    for t, cls in _DUAL_FUEL_TABLES.items():
        if dual:
            parts[t] = _parse_table(t, raw.get(t), cls)
        elif t in raw:
            raise ValueError(f"[{t}]: only for dual-fuel engines (engine.fuel = \"diesel\")")
    for t, cls in _OPTIONAL_TABLES.items():
        if t in raw:
            parts[t] = _parse_table(t, raw[t], cls)
    sensors = raw.get("sensor")
    if not isinstance(sensors, list) or not sensors:
        raise ValueError("[[sensor]]: missing (at least one sensor table)")
    parts["sensors"] = tuple(_parse_table(f"sensor[{i}]", t, Sensor) for i, t in enumerate(sensors))
    # List lengths tied to another key, e.g. one firing angle per cylinder.
    for tname, cls in _TABLES.items():
        for f in dataclasses.fields(cls):
            ref = f.metadata.get("length")
            if ref:
                rt, rk = ref.split(".")
                want = getattr(parts[rt], rk)
                want = len(want) if isinstance(want, tuple) else want
                got = len(getattr(parts[tname], f.name))
                if got != want:
                    raise ValueError(f"{tname}.{f.name}: expected {want} entries ({ref}), got {got}")
    spec = EngineSpec(**parts)
    _check_consistency(spec)
    return spec


def _check_consistency(s: EngineSpec) -> None:
    g = s.geometry
    ang = g.firing_angles_deg
    if ang[0] != 0.0:
        raise ValueError("geometry.firing_angles_deg: cylinder 1 must be at 0 deg (crank_deg reference)")
    if any(a >= 360.0 for a in ang):
        raise ValueError("geometry.firing_angles_deg: angles must be below 360 deg")
    if len(set(ang)) != len(ang):
        raise ValueError("geometry.firing_angles_deg: two cylinders share a firing angle")
    lam = g.stroke_mm / 2 / g.conrod_mm
    if not 0.2 <= lam <= 0.6:
        raise ValueError(f"geometry.conrod_mm: crank radius / rod length = {lam:.3f}, expected 0.2-0.6")
    ev = s.exhaust_valve
    if not 60.0 <= ev.open_deg < s.scavenge_ports.open_deg:
        raise ValueError("exhaust_valve.open_deg: must lie between 60 deg and the scavenge port opening")
    if not 360.0 - s.scavenge_ports.open_deg < ev.close_deg <= 330.0:
        raise ValueError("exhaust_valve.close_deg: must lie after scavenge port closing and before 330 deg")
    if ev.max_lift_mm > ev.diameter_mm:
        raise ValueError("exhaust_valve.max_lift_mm: larger than the valve diameter")
    sv = s.safety_valve
    if sv.full_open_pressure_bar <= sv.opening_pressure_bar:
        raise ValueError("safety_valve.full_open_pressure_bar: must be above opening_pressure_bar")
    if s.combustion.heat_release_law == "wiebe" and s.combustion.wiebe is None:
        raise ValueError('[combustion.wiebe]: missing table (combustion.heat_release_law = "wiebe")')
    if sv.opening_pressure_bar <= s.combustion.pmax_limit_bar:
        raise ValueError("safety_valve.opening_pressure_bar: must be above combustion.pmax_limit_bar")
    sa = s.start_air
    if not sa.close_deg > sa.open_deg or sa.close_deg > ev.open_deg:
        raise ValueError("start_air.close_deg: must follow open_deg and come before exhaust valve opening")
    m = s.mechanics
    if m.friction_mep_standstill_bar < m.friction_mep_bar:
        raise ValueError("mechanics.friction_mep_standstill_bar: must not be below friction_mep_bar")
    r = s.receivers
    if any(b <= a for a, b in zip(r.load_pct, r.load_pct[1:])):
        raise ValueError("receivers.load_pct: must be strictly increasing")
    if r.load_pct[0] != 0.0:
        raise ValueError("receivers.load_pct: must start at 0")
    a = s.air_path
    if a is not None and a.blower_off_bar <= a.blower_on_bar:
        raise ValueError("air_path.blower_off_bar: must be above blower_on_bar (the blowers' hysteresis)")
    for where, m in [("injectors", s.injectors)] + ([("pilot.injectors", s.pilot.injectors)] if s.pilot else []):
        for key in ("low_duration_ms", "low_volume_cm3", "high_duration_ms", "high_volume_cm3"):
            if len(getattr(m, key)) != 3:
                raise ValueError(f"{where}.{key}: expected 3 entries (response, ballistic, open)")
        for key in ("low_duration_ms", "high_duration_ms"):
            d = getattr(m, key)
            if not d[0] < d[1] < d[2]:
                raise ValueError(f"{where}.{key}: durations must increase")
        for key in ("low_volume_cm3", "high_volume_cm3"):
            v = getattr(m, key)
            if not (v[0] == 0.0 and 0.0 < v[1] < v[2]):
                raise ValueError(f"{where}.{key}: volumes must be 0 at the response time, then increase")
        if not m.low_p_bar < m.high_p_bar:
            raise ValueError(f"{where}.high_p_bar: must be above low_p_bar")
    for where, c in [("fuel_pumps", s.fuel_pumps)] + ([("pilot.pump", s.pilot.pump)] if s.pilot else []):
        if len(c.fcv_coefficients) != 2:
            raise ValueError(f"{where}.fcv_coefficients: expected 2 entries (a, b of a x^2 + b x)")
    if len(s.ccm.fuel_pump_fcv_ccm) != s.fuel_pumps.count:
        raise ValueError(f"ccm.fuel_pump_fcv_ccm: expected {s.fuel_pumps.count} entries (fuel_pumps.count)")
    if s.pilot and s.pilot.injectors.per_cylinder > 3:
        raise ValueError("pilot.injectors.per_cylinder: at most 3 pilot injectors per cylinder")
    if s.gas_admission and s.gas_admission.nominal_p_bar > s.gas_admission.max_supply_p_bar:
        raise ValueError("gas_admission.nominal_p_bar: above max_supply_p_bar")
    fb = s.feedback
    for group in FEEDBACK_GROUPS:
        if getattr(fb, group).dead_time_ms > fb.max_dead_time_ms:
            raise ValueError(f"feedback.{group}.dead_time_ms: above feedback.max_dead_time_ms "
                             f"({fb.max_dead_time_ms} ms)")
    names = s.sensor_names
    if len(set(names)) != len(names):
        dup = sorted(n for n in set(names) if names.count(n) > 1)[0]
        raise ValueError(f"[[sensor]]: duplicate sensor name {dup!r}")
    for i, sen in enumerate(s.sensors):
        if not sen.hi > sen.lo:
            raise ValueError(f"sensor[{i}].hi: must be above lo ({sen.name})")
        if not s.dual_fuel and sen.signal in ("pilot_rail_p_bar", "gas_p_bar", "gav_pos_pct"):
            raise ValueError(f"sensor[{i}].signal: {sen.signal} needs a dual-fuel engine ({sen.name})")
    if "p_cyl_bar" not in {sen.signal for sen in s.sensors}:
        raise ValueError("[[sensor]]: a p_cyl_bar sensor is needed (per-cycle evaluation)")
    c = s.ccm
    for key in ("cylinder_ccm", "fuel_pressure_control_ccm", "fuel_pump_fcv_ccm", "servo_oil_control_ccm"):
        bad = [v for v in getattr(c, key) if v > c.count]
        if bad:
            raise ValueError(f"ccm.{key}: CCM {bad[0]} does not exist (ccm.count = {c.count})")


def parse_engine(text: str, source: str = "<string>") -> EngineSpec:
    """Parse and validate engine TOML text. Raises EngineFileError with one clear line."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise EngineFileError(f"{source}: TOML syntax error: {e}") from None
    try:
        spec = _build(raw)
    except ValueError as e:
        raise EngineFileError(f"{source}: {e}") from None
    return dataclasses.replace(spec, source=source)
