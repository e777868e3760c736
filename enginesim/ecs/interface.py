"""The signal interface between the plant and a controller (the ECS under test): every
value a controller reads each ECS period and every command it writes, with its name,
unit, range and update rate, generated from an engine file and the code
(`enginesim interface ENGINE`, `docs/interface.md`).

Names are flat: an array is one name per element with 1-based indices, cylinder first
(`inj_dur_3_1` is cylinder 3, injector 1; `fcv_pct_2` is fuel pump 2; `p_cyl_4` the
fourth cylinder's pressure sensor). An FMU's variables carry these names; a Python
controller gets the structured arrays (`sensors["values"][:, i]`, `PlantInputs` fields)
and may use `Interface.read` and `Interface.frame` to work with the flat names.

Units are those the controller sees: sensors in their engineering unit (rpm, bar, deg,
%, degC), commands as the plant holds them (angles rad after the cylinder's own TDC,
durations s, pressures Pa). What the driver owns (the load scale, the dynamometer hold)
is not part of the interface."""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..plant.inputs import PlantInputs, nominal_inputs
from ..plant.params import BAR, actuator_layout
from ..sim.scenario import COMMAND_FIELDS
from ..spec import EngineSpec

# PlantInputs fields the driver sets (the scenario's load), not the controller
DRIVER_FIELDS = ("load_scale", "hold_speed")
PER_STEP, PER_PERIOD, PER_REV = "per step", "per ECS period", "once per revolution"
FMI_TYPE = "Real (FMI 2) / Float64 (FMI 3)"

_SIGNAL_UNITS = {"rpm": "rpm", "deg": "deg", "bar": "bar", "pct": "%", "c": "degC"}
_SENSOR_KINDS = {"speed_rpm": "speed pickup", "crank_deg": "crank-angle pickup", "tc_speed_rpm": "speed pickup",
                 "exh_t_c": "thermocouple", "ev_pos_pct": "position transmitter",
                 "gav_pos_pct": "position transmitter"}
# actuator diagnosis channels: plant group -> (interface prefix, what it drives)
_DIAG = {"injector": ("inj", "main injector"), "pilot": ("pil", "pilot injector"),
         "exhaust_valve": ("ev", "exhaust valve"), "gas_valve": ("gav", "gas admission valve"),
         "start_air": ("sa", "start-air valve"), "lube": ("lube", "lubricator"), "fcv": ("fcv", "fuel pump FCV"),
         "pilot_fcv": ("pilot_fcv", "pilot pump FCV")}
_COMMANDS = {   # field -> (unit, description)
    "inj_soi": ("rad", "main injection start, after the cylinder's TDC"),
    "inj_dur": ("s", "main injection duration (0: none)"),
    "pil_soi": ("rad", "pilot injection start, after the cylinder's TDC"),
    "pil_dur": ("s", "pilot injection duration (0: none)"),
    "evo": ("rad", "exhaust valve open command angle"),
    "evc": ("rad", "exhaust valve close command angle (evc = evo: stays shut)"),
    "sa_open": ("rad", "start-air valve window start"), "sa_close": ("rad", "start-air valve window end"),
    "sa_enable": ("1", "start-air valve released (0/1)"),
    "gav_open": ("rad", "gas admission valve window start"), "gav_close": ("rad", "gas admission window end"),
    "gav_enable": ("1", "gas admission valve released (0/1)"),
    "lube_open": ("rad", "lubrication pulse start"), "lube_close": ("rad", "lubrication pulse end"),
    "lube_enable": ("1", "lubrication released (0/1)"),
    "fcv_pct": ("%", "main fuel pump flow control valve"), "pilot_fcv_pct": ("%", "pilot pump flow control valve"),
    "gas_enable": ("1", "gas valve unit supplies gas (0/1)"), "gas_p_set": ("Pa", "gas valve unit pressure setpoint"),
    "servo_p_set": ("Pa", "servo oil pressure setpoint"),
}


@dataclass(frozen=True)
class Signal:
    """One value a controller reads, per scenario. `where`: its place in the sensors dict
    a Python controller gets (leading batch axis)."""
    name: str
    unit: str
    lo: float
    hi: float
    kind: str
    valid: str
    rate: str
    where: str
    description: str


@dataclass(frozen=True)
class CommandSignal:
    """One value a controller writes, per scenario: element `index` of PlantInputs field
    `field` (without the batch axis)."""
    name: str
    unit: str
    lo: float
    hi: float
    nominal: float
    fmi_type: str
    field: str
    index: tuple
    description: str


def flat_names(name: str, shape: tuple) -> list[str]:
    """`name` for a scalar, else one name per element with 1-based indices, row-major."""
    if not shape:
        return [name]
    return [f"{name}_{'_'.join(str(i + 1) for i in idx)}" for idx in np.ndindex(*shape)]


class Interface:
    """The controller interface of one engine: `signals` (read) and `commands` (written)."""

    def __init__(self, spec: EngineSpec):
        self.spec = spec
        self.signals = tuple(self._signals())
        self.commands = tuple(self._commands())

    @cached_property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    @cached_property
    def command_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.commands)

    @cached_property
    def _by_command(self) -> dict:
        return {c.name: c for c in self.commands}

    # ------------------------------------------------------------------ what is read
    def _signals(self):
        spec, c = self.spec, self.spec.n_cyl
        for k, (sen, i) in enumerate(spec.sensor_channels()):
            name = spec.sensor_names[k]
            unit = _SIGNAL_UNITS.get(sen.signal.rsplit("_", 1)[-1], "")
            kind = _SENSOR_KINDS.get(sen.signal, "pressure transmitter" if sen.signal.endswith("_bar") else "sensor")
            what = sen.signal if i is None else f"{sen.signal} of cylinder {i + 1}"
            yield Signal(name, unit, sen.lo, sen.hi, f"{kind}, 4-20 mA", f"{name}_valid", PER_STEP,
                         f'values[:, {k}]', f"{what} (4-20 mA over the range; lost: the 0 mA value, "
                         f"lo - 25 % of the span, and invalid)")
        for k, name in enumerate(spec.sensor_names):
            yield Signal(f"{name}_valid", "1", 0.0, 1.0, "valid flag", "", PER_STEP, f'valid[:, {k}]',
                         f"1 while {name}'s loop current is within 3.8-20.5 mA (0: lost or out of range)")
        for group, off, n in actuator_layout(spec):
            prefix, what = _DIAG[group]
            per_cyl = n // c if group in ("injector", "pilot") and c else 0
            for j in range(n):
                idx = (f"_{j // per_cyl + 1}_{j % per_cyl + 1}" if per_cyl else
                       f"_{j + 1}" if n > 1 or group not in ("pilot_fcv",) else "")
                yield Signal(f"diag_{prefix}{idx}", "code", 0.0, 2.0, "actuator diagnosis", "", PER_STEP,
                             f"diag[:, {off + j}]", f"{what}: 0 ok, 1 open circuit, 2 short circuit")
        p_hi = max([s.hi for s, _ in spec.sensor_channels() if s.signal == "p_cyl_bar"], default=250.0)
        for j in range(c):
            yield Signal(f"pmax_bar_{j + 1}", "bar", 0.0, p_hi, "signal processor", "", PER_REV,
                         f"pmax_bar[:, {j}]", f"firing pressure of cylinder {j + 1}'s last cycle (BDC to BDC)")
        for j in range(c):
            yield Signal(f"pmax_deg_{j + 1}", "deg", -180.0, 180.0, "signal processor", "", PER_REV,
                         f"pmax_deg[:, {j}]", f"crank angle of that pmax after cylinder {j + 1}'s TDC")
        for j in range(c):
            yield Signal(f"imep_bar_{j + 1}", "bar", -10.0, 50.0, "signal processor", "", PER_REV,
                         f"imep_bar[:, {j}]", f"indicated mean effective pressure of cylinder {j + 1}'s last cycle")
        for j in range(c):
            yield Signal(f"cycles_{j + 1}", "count", 0.0, math.inf, "signal processor", "", PER_REV,
                         f"cycles[:, {j}]", f"cycles cylinder {j + 1} has completed (int32)")
        rcs = {"start": ("1", 0.0, 1.0, "start order (1) or its withdrawal (0)"),
               "stop": ("1", 0.0, 1.0, "stop order (1) or its withdrawal (0)"),
               "speed_setpoint_rpm": ("rpm", 0.0, 1.2 * spec.engine.rated_speed_rpm, "speed setpoint"),
               "fuel_mode": ("code", 0.0, 1.0, "fuel mode ordered: 0 diesel, 1 gas"),
               "balancing": ("1", 0.0, 1.0, "cylinder balancing on (1) or off (0)")}
        for k in COMMAND_FIELDS:
            unit, lo, hi, what = rcs[k]
            yield Signal(f"rcs_{k}", unit, lo, hi, "remote control", "", PER_PERIOD, f'rcs_{k}[:]',
                         f"{what}: the latest command received, NaN until one arrives; held while the bus is down")
        for j in range(c):
            yield Signal(f"rcs_soi_offsets_deg_{j + 1}", "deg", -10.0, 10.0, "remote control", "", PER_PERIOD,
                         f"rcs_soi_offsets_deg[:, {j}]", f"manual injection timing offset of cylinder {j + 1} (NaN: none)")
        yield Signal("bus_ok", "1", 0.0, 1.0, "bus", "", PER_PERIOD, "bus_ok[:]",
                     "1 while the remote-control bus is up (0 inside a BusLoss window)")
        for k in range(spec.ccm.count):
            yield Signal(f"ccm_alive_{k + 1}", "1", 0.0, 1.0, "control module", "", PER_PERIOD,
                         f"ccm_alive[:, {k}]", f"control module {k + 1} is heard from (bool; 0 during a CCMDropout)")

    # ------------------------------------------------------------------ what is written
    @cached_property
    def template(self) -> PlantInputs:
        """The frame a command nobody writes takes: the engine file's nominal timing, no
        fuel, FCVs shut, start air off (NumPy, float64)."""
        import jax
        return jax.tree.map(np.asarray, nominal_inputs(self.spec, fcv_pct=0.0, dtype=np.float64))

    def _commands(self):
        spec = self.spec
        rev_s = 60.0 / spec.engine.rated_speed_rpm
        gas_hi = spec.gas_admission.max_supply_p_bar * BAR if spec.gas_admission else 0.0
        ranges = {"rad": (-2 * math.pi, 2 * math.pi), "s": (0.0, rev_s), "1": (0.0, 1.0), "%": (0.0, 100.0)}
        hi_pa = {"gas_p_set": gas_hi, "servo_p_set": 2.0 * spec.feedback.servo_oil_bar * BAR}
        tpl = self.template
        for f in dataclasses.fields(PlantInputs):
            if f.name in DRIVER_FIELDS:
                continue
            unit, what = _COMMANDS[f.name]
            value = np.asarray(getattr(tpl, f.name))
            lo, hi = ranges.get(unit, (0.0, hi_pa.get(f.name, 0.0)))
            for name, idx in zip(flat_names(f.name, value.shape), np.ndindex(*value.shape)):
                yield CommandSignal(name, unit, lo, hi, float(value[idx]), FMI_TYPE, f.name, tuple(idx), what)

    def shapes(self) -> dict:
        """PlantInputs field -> its shape without the batch axis (the controller's fields)."""
        return {f.name: np.shape(getattr(self.template, f.name)) for f in dataclasses.fields(PlantInputs)
                if f.name not in DRIVER_FIELDS}

    # ------------------------------------------------------------------ flat names
    @cached_property
    def _places(self) -> dict:
        """interface name -> (sensors dict key, column or None)."""
        out = {}
        for s in self.signals:
            key, _, rest = s.where.partition("[")
            out[s.name] = (key, None if rest == ":]" else int(rest[3:-1]))
        return out

    def read(self, sensors: dict, names=None) -> dict:
        """The sensors dict a controller gets, as {interface name: (B,) array} (views of
        NumPy arrays, slices of JAX ones), for every signal or the `names` given."""
        places = self._places
        out = {}
        for name in (self.signal_names if names is None else names):
            key, col = places[name]
            arr = sensors[key]
            out[name] = arr if col is None else arr[:, col]
        return out

    def frame(self, named: dict) -> dict:
        """{interface command name: (B,) array} -> {PlantInputs field: (B, ...) array} for
        the fields named (each field whole: its missing elements from the nominal frame)."""
        fields = {}
        for name, v in named.items():
            c = self._by_command.get(name)
            if c is None:
                raise KeyError(name)
            fields.setdefault(c.field, []).append((c.index, v))
        out = {}
        for field, items in fields.items():
            v0 = np.asarray(items[0][1])
            b = v0.shape[0] if v0.ndim else 1
            base = np.asarray(getattr(self.template, field), dtype=v0.dtype if v0.dtype.kind == "f" else np.float64)
            full = np.array(np.broadcast_to(base, (b, *base.shape)))
            for idx, v in items:
                full[(slice(None), *idx)] = v
            out[field] = full
        return out

    # ------------------------------------------------------------------ the contract as text
    def rows(self) -> list[dict]:
        rd = [{"direction": "read", "name": s.name, "unit": s.unit, "lo": s.lo, "hi": s.hi, "kind": s.kind,
               "valid": s.valid, "rate": s.rate, "python": f"sensors[\"{s.where.split('[')[0]}\"]"
               f"[{s.where.split('[', 1)[1]}", "nominal": "", "fmi_type": FMI_TYPE, "description": s.description}
              for s in self.signals]
        wr = [{"direction": "write", "name": c.name, "unit": c.unit, "lo": c.lo, "hi": c.hi, "kind": "command",
               "valid": "", "rate": PER_PERIOD, "python": f"{c.field}[:{''.join(f', {i}' for i in c.index)}]",
               "nominal": c.nominal, "fmi_type": c.fmi_type, "description": c.description} for c in self.commands]
        return rd + wr

    def render(self, fmt: str = "md") -> str:
        rows = self.rows()
        if fmt == "json":
            return json.dumps({"engine": self.spec.name, "signals": [r for r in rows if r["direction"] == "read"],
                               "commands": [r for r in rows if r["direction"] == "write"]}, indent=1,
                              default=lambda x: None)
        if fmt == "csv":
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            return buf.getvalue()
        if fmt != "md":
            raise ValueError(f"format: expected md, csv or json, got {fmt!r}")
        num = lambda x: "" if x == "" else ("inf" if x == math.inf else f"{x:.6g}")
        lines = [f"### {self.spec.name}: what a controller reads ({len(self.signals)} values)", "",
                 "| name | unit | range | kind | valid flag | update | Python | meaning |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| `{r['name']}` | {r['unit']} | {num(r['lo'])} .. {num(r['hi'])} | {r['kind']} | "
                  f"{'`' + r['valid'] + '`' if r['valid'] else ''} | {r['rate']} | `{r['python']}` | "
                  f"{r['description']} |" for r in rows if r["direction"] == "read"]
        lines += ["", f"### {self.spec.name}: what a controller writes ({len(self.commands)} values, "
                      f"each held for an ECS period)", "",
                  "| name | unit | range | nominal | FMI type | Python | meaning |", "|---|---|---|---|---|---|---|"]
        lines += [f"| `{r['name']}` | {r['unit']} | {num(r['lo'])} .. {num(r['hi'])} | {num(r['nominal'])} | "
                  f"{r['fmi_type']} | `{r['python']}` | {r['description']} |" for r in rows if r["direction"] == "write"]
        return "\n".join(lines) + "\n"


def interface(engine) -> Interface:
    """The interface of a bundled engine (name), an engine file (path) or an EngineSpec."""
    from ..catalog import load_engine
    return Interface(engine if isinstance(engine, EngineSpec) else load_engine(engine))


__all__ = ["Interface", "Signal", "CommandSignal", "interface", "flat_names", "DRIVER_FIELDS"]


INTRO = """# The controller interface

What a controller (the ECS under test) reads each ECS period and what it writes, for the
bundled engines; generated from the engine files and the code (`python -m
enginesim.interface docs/interface.md` writes this file; `enginesim interface ENGINE
[--format md|csv|json]` prints it for any engine file). A test fails when it is out of date.

- **Names** are flat, with 1-based indices, cylinder first: `inj_dur_3_1` is cylinder 3,
  injector 1; `fcv_pct_2` is fuel pump 2; `p_cyl_4` is cylinder 4's pressure sensor. An
  FMU's variables carry these names (a campaign's `[controller] mapping` renames); a
  Python controller gets the structured arrays of the `Python` column (leading batch axis)
  and returns a `PlantInputs`, a dict of its fields, or a dict of these names.
- **Units** are those the controller sees: sensors in their engineering units, commands as
  the plant holds them (angles in rad after the cylinder's own TDC, durations in s,
  pressures in Pa). An FMU sees the same values.
- **Update rates.** The controller is called at the end of every ECS period (default
  10 ms). Sensors and actuator diagnoses change every plant step (noise, faults; the
  controller reads the last step's value); remote-control commands, the bus and the
  control modules' liveness are evaluated at the period's end; the signal processor's
  values (pmax, its angle, IMEP) change once per revolution of their cylinder (BDC to
  BDC). A remote-control value is NaN until its first command arrives.
- **Commands** are held for the next ECS period. One a controller does not write takes
  the engine file's nominal frame (the `nominal` column: nominal timing, no fuel, FCVs
  shut, start air off). A command of another shape or kind stops the run at the first
  call with one line naming it; a non-finite one later stops that scenario as an error.
- **Left out:** what the driver owns, the scenario's load scale and the dynamometer hold.
"""


def document(engines=("x62df", "x92")) -> str:
    """docs/interface.md: the introduction and the tables of the bundled engines."""
    return INTRO + "".join("\n## " + e + "\n\n" + interface(e).render("md") for e in engines)


def write_document(path) -> None:
    """Write docs/interface.md (`python -m enginesim.interface docs/interface.md`)."""
    from pathlib import Path
    Path(path).write_text(document())


if __name__ == "__main__":
    import sys
    write_document(sys.argv[1])
