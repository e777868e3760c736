"""An FMI 2.0 or 3.0 co-simulation FMU as the ECS under test, through fmpy (the optional
extra `fmi`: `pip install -e '.[fmi]'`).

The FMU's inputs are the sensors and its outputs the commands, matched by the interface
names (`enginesim interface ENGINE`); `[controller] mapping` renames (fmu_variable =
"interface_name") and `ignore` lists FMU variables to leave alone; `settings` set the
FMU's parameters before its initialisation. A command the FMU does not write takes the
engine file's nominal frame (one warning lists them). The FMU runs in host mode only:
one instance per scenario, set up and initialised at t = 0, and at the end of each ECS
period (time t, period T) its inputs are set to the sensors and `doStep(t - T, T)` runs,
so its time matches the plant's, and its outputs are the commands held over the next
period.

A batch's instances live in a process of their own (`fmi/child.py`): an FMU that crashes
there ends that batch, whose scenarios become errors (`ControllerCrash`), and the run goes
on. An instance that returns Error or Fatal stops its own scenario, as an error with the
FMU's last log line; the rest of the batch goes on."""
from __future__ import annotations

import atexit
import hashlib
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..ecs.protocol import ControllerCrash, ControllerError
from ..ecs.interface import Interface

# the FMI type the adapter exchanges (others are refused when the FMU is loaded): the
# interface is floats, flags included (0/1)
TYPES = {"2": ("Real",), "3": ("Float64",)}


def _fmpy():
    try:
        import fmpy
    except ImportError:
        raise ControllerError("[controller] fmu: needs fmpy (pip install -e '.[fmi]')") from None
    return fmpy


def load_fmu(cs, spec, *, dt_s: float, ecs_period_s: float, dtype: str) -> "FMUController":
    """The FMU of a ControllerSpec, checked against the engine's interface: ControllerError
    (one line) for a missing file, a file that is not an FMU, an FMU without co-simulation,
    without a binary for this platform, one that can be instantiated only once per process,
    or variables that match no interface name."""
    fmpy = _fmpy()
    path = Path(cs.fmu)
    where = f"[controller] fmu {path}"
    if not path.is_file():
        raise ControllerError(f"{where}: no such file")
    if not zipfile.is_zipfile(path):
        raise ControllerError(f"{where}: not an FMU (not a zip archive)")
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    if "modelDescription.xml" not in names:
        raise ControllerError(f"{where}: not an FMU (no modelDescription.xml)")
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as e:  # noqa: BLE001 - fmpy's parser: its message in one line
        raise ControllerError(f"{where}: not an FMU ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    major = str(md.fmiVersion or "?").split(".")[0]
    if major not in TYPES:
        raise ControllerError(f"{where}: FMI {md.fmiVersion} is not supported (FMI 2.0 or 3.0 co-simulation)")
    cosim = md.coSimulation
    if cosim is None:
        raise ControllerError(f"{where}: no co-simulation interface (a model-exchange FMU; enginesim runs "
                              f"co-simulation FMUs)")
    if cosim.canBeInstantiatedOnlyOncePerProcess:
        raise ControllerError(f"{where}: can be instantiated only once per process (canBeInstantiatedOnlyOnce"
                              f"PerProcess); enginesim runs one instance per scenario")
    plat = fmpy.platform if major == "2" else fmpy.platform_tuple
    binary = f"binaries/{plat}/{cosim.modelIdentifier}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        raise ControllerError(f"{where}: no binary for this platform ({binary} missing; it has "
                              f"{', '.join(have) or 'none'})")
    iface = Interface(spec)
    return FMUController(path, md, _variables(where, md, major, iface, cs), iface, ecs_period_s,
                         _parameters(where, md, major, cs), dict(cs.mapping), tuple(cs.ignore))


@dataclass(frozen=True)
class _Vars:
    inputs: tuple       # ((value reference, type, interface name), ...) in the FMU's order
    outputs: tuple


def _variables(where, md, major, iface: Interface, cs) -> _Vars:
    mapping, ignore = dict(cs.mapping), set(cs.ignore)
    by_name = {v.name: v for v in md.modelVariables}
    for k in list(mapping) + list(ignore):
        if k not in by_name:
            raise ControllerError(f"{where}: {'mapping' if k in mapping else 'ignore'}: no variable {k!r} in the FMU")
    signals, commands = set(iface.signal_names), set(iface.command_names)
    inputs, outputs, seen = [], [], {}
    for v in md.modelVariables:
        if v.causality not in ("input", "output") or v.name in ignore:
            continue
        name = mapping.get(v.name, v.name)
        want, kind = (signals, "interface signal (what a controller reads)") if v.causality == "input" else \
            (commands, "interface command (what a controller writes)")
        if name not in want:
            hint = "map it in [controller] mapping, or list it in ignore"
            raise ControllerError(f"{where}: FMU {v.causality} {v.name!r}"
                                  f"{f' (mapped to {name!r})' if name != v.name else ''} is no {kind}; {hint}")
        if v.type not in TYPES[major]:
            raise ControllerError(f"{where}: FMU {v.causality} {v.name!r} has type {v.type}; the interface "
                                  f"exchanges {', '.join(TYPES[major])}")
        if v.shape or v.dimensions:
            raise ControllerError(f"{where}: FMU {v.causality} {v.name!r} is an array; map scalar variables")
        if name in seen:
            raise ControllerError(f"{where}: FMU variables {seen[name]!r} and {v.name!r} both give {name!r}")
        seen[name] = v.name
        (inputs if v.causality == "input" else outputs).append((v.valueReference, v.type, name))
    return _Vars(tuple(inputs), tuple(outputs))


def _parameters(where, md, major, cs) -> tuple:
    by_name = {v.name: v for v in md.modelVariables}
    out = []
    for k, value in cs.settings_dict.items():
        v = by_name.get(k)
        if v is None or v.causality != "parameter":
            raise ControllerError(f"{where}: settings.{k}: no parameter {k!r} in the FMU")
        if v.type not in TYPES[major] or isinstance(value, (str, list, dict)):
            raise ControllerError(f"{where}: settings.{k}: expected a number for the FMU's {v.type} parameter, "
                                  f"got {value!r}")
        out.append((v.valueReference, v.type, float(value)))
    return tuple(out)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class FMUController:
    """The Controller of an FMU (host mode: `fusable` is False)."""

    fusable = False

    def __init__(self, path: Path, md, variables: _Vars, iface: Interface, ecs_period_s: float, parameters,
                 mapping, ignore):
        self.path, self.md, self.vars, self.iface = path, md, variables, iface
        self.period_s, self.parameters = float(ecs_period_s), parameters
        self.mapping, self.ignore = mapping, ignore
        self.sha256 = _sha256(path)
        self.inputs = [name for _, _, name in variables.inputs]
        self.outputs = [name for _, _, name in variables.outputs]
        written = set(self.outputs)
        self.unwritten = [c for c in iface.command_names if c not in written]
        if self.unwritten:
            fields = {}
            for c in iface.commands:
                if c.name in self.unwritten:
                    fields[c.field] = fields.get(c.field, 0) + 1
            listed = ", ".join(f if n == 1 else f"{f}_* ({n})" for f, n in fields.items())
            warnings.warn(f"FMU {path.name} writes {len(self.outputs)} of the {len(iface.commands)} commands; the "
                          f"others take the engine file's nominal frame: {listed}", stacklevel=2)
        self._dir = None

    def identity(self) -> dict:
        return {"fmu": str(self.path), "sha256": self.sha256, "guid": self.md.guid, "fmi_version": self.md.fmiVersion,
                "model_name": self.md.modelName, "mapping": dict(sorted(self.mapping.items())),
                "ignore": list(self.ignore)}

    # the FMU's files, extracted once per process
    def _unzipped(self) -> str:
        if self._dir is None:
            self._dir = tempfile.mkdtemp(prefix="enginesim-fmu-")
            atexit.register(shutil.rmtree, self._dir, True)
            with zipfile.ZipFile(self.path) as z:
                z.extractall(self._dir)
        return self._dir

    def init(self, engine, batch_size: int) -> "FMUState":
        child = _Child(self.path.name)
        cfg = {"fmi_version": self.md.fmiVersion, "unzip_dir": self._unzipped(), "guid": self.md.guid,
               "model_identifier": self.md.coSimulation.modelIdentifier, "instances": int(batch_size),
               "inputs": [(vr, t) for vr, t, _ in self.vars.inputs],
               "outputs": [(vr, t) for vr, t, _ in self.vars.outputs],
               "parameters": list(self.parameters), "start_time": 0.0}
        child.request(("init", cfg), 0.0)
        return FMUState(child=child, batch=int(batch_size))

    def step(self, state: "FMUState", sensors: dict, t_s):
        named = self.iface.read(sensors, self.inputs)
        x = (np.stack([np.asarray(named[n], np.float64) for n in self.inputs], axis=1) if self.inputs
             else np.zeros((state.batch, 0)))
        t = float(t_s)
        outputs, errors = state.child.request(("step", t - self.period_s, self.period_s, x), t)
        state.errors.update(errors)
        return state, {name: outputs[:, j] for j, name in enumerate(self.outputs)}

    def errors(self, state: "FMUState") -> dict:
        return state.errors

    def close(self, state: "FMUState") -> None:
        state.child.close()


@dataclass
class FMUState:
    """A batch's FMU instances (their process) and the rows that failed, with messages."""
    child: "_Child"
    batch: int
    errors: dict = field(default_factory=dict)


class _Child:
    """The process that holds a batch's instances (`child.py`, run as a script)."""

    def __init__(self, name: str):
        self.name = name
        self.log = tempfile.TemporaryFile()
        script = Path(__file__).with_name("child.py")
        self.proc = subprocess.Popen([sys.executable, str(script)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log)

    def request(self, msg, t):
        try:
            pickle.dump(msg, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()
            reply = pickle.load(self.proc.stdout)
        except (EOFError, BrokenPipeError, ConnectionError, pickle.UnpicklingError):
            raise ControllerCrash(self._died(t)) from None
        if reply[0] == "error":
            if msg[0] == "init":
                raise ControllerError(f"[controller] fmu {self.name}: setting up its instances failed: {reply[1]}")
            raise ControllerCrash(f"FMU {self.name}: {reply[1]} (t = {t:g} s)")
        return reply[1] if len(reply) == 2 else reply[1:]

    def _died(self, t) -> str:
        try:
            code = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        self.log.seek(0)
        tail = [ln for ln in self.log.read().decode("utf-8", "replace").splitlines() if ln.strip()][-1:]
        return (f"FMU {self.name}: its process died at t = {t:g} s ({how})"
                + (f": {tail[0].strip()[:200]}" if tail else ""))

    def close(self):
        if self.proc.poll() is None:
            try:
                pickle.dump(("close",), self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                self.proc.stdin.flush()
                pickle.load(self.proc.stdout)
            except (EOFError, BrokenPipeError, ConnectionError, pickle.UnpicklingError):
                pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()


__all__ = ["load_fmu", "FMUController", "TYPES"]
