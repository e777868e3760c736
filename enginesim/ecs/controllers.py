"""The ECS under test, chosen by a campaign: the reference ECS (tuned by `[ecs]`), a Python
factory from outside the package (`[controller] entry = "package.module:factory"`), or an
FMI co-simulation FMU (`[controller] fmu = "ecs.fmu"`). Parsing a campaign only records
the choice (`ControllerSpec`); the code is imported and the controller built at run time
(`build`), where a run also records what it tested (`identity`).

An entry is found among the installed packages and in the campaign file's own directory
(which is put first on `sys.path` when it holds the entry's top-level module, the way
pytest imports a `conftest.py`). The factory is called as
`factory(engine, *, dt_s, ecs_period_s, dtype, **settings)`."""
from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import json
import re
import sys
import tomllib
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

from .protocol import ControllerError, check_protocol

REFERENCE_ENTRY = "enginesim.ecs.reference:reference_ecs"
_ENTRY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_TABLE_KEYS = ("entry", "fmu", "settings", "mapping", "ignore", "path")


@dataclass(frozen=True)
class ControllerSpec:
    """What a campaign (or the command line) chose as the ECS under test. `fmu`: an
    absolute path; `settings`: the factory's keyword arguments (an FMU's parameters) as
    canonical JSON; `mapping`: (FMU variable, interface name) pairs; `ignore`: FMU
    variables left alone; `base`: the campaign file's directory; `path`: more directories
    to find an entry's module in (absolute)."""
    entry: str = ""
    fmu: str = ""
    settings: str = "{}"
    mapping: tuple = ()
    ignore: tuple = ()
    base: str = ""
    path: tuple = ()

    @property
    def kind(self) -> str:
        return "fmu" if self.fmu else "reference" if self.entry == REFERENCE_ENTRY else "entry"

    @property
    def settings_dict(self) -> dict:
        return json.loads(self.settings)

    def describe(self) -> str:
        return f"FMU {self.fmu}" if self.fmu else "the reference ECS" if self.kind == "reference" else self.entry

    def overridden(self, entry: str | None = None, settings=(), cwd: Path | None = None) -> "ControllerSpec":
        """With the command line's --controller (an entry, or a path to an .fmu relative to
        the working directory) and --controller-setting KEY=VALUE pairs, which replace the
        file's: a different controller drops the file's settings (they were for it)."""
        try:
            return self._overridden(entry, settings, cwd)
        except ValueError as e:
            raise ControllerError(str(e)) from None

    def _overridden(self, entry, settings, cwd):
        cs = self
        if entry:
            if entry.endswith(".fmu"):
                path = str((Path(cwd or Path.cwd()) / entry).resolve())
                cs = self if path == self.fmu else ControllerSpec(fmu=path, base=self.base)
            else:
                check_entry(entry, "--controller")
                cs = self if entry == self.entry and not self.fmu else ControllerSpec(entry=entry, base=self.base)
        if settings:
            merged = cs.settings_dict
            merged.update(dict(settings))
            cs = replace(cs, settings=canonical(merged, "--controller-setting"))
        return cs

    def table(self) -> dict:
        """The `[controller]` table that chooses this controller from a campaign file in
        another directory (a fuzzer's replay file): absolute paths, the entry's module
        directories listed in `path`."""
        if self.fmu:
            t = {"fmu": self.fmu}
            if self.mapping:
                t["mapping"] = dict(self.mapping)
            if self.ignore:
                t["ignore"] = list(self.ignore)
        else:
            t = {"entry": self.entry}
            dirs = [d for d in (self.base, *self.path) if d and _holds(Path(d), self.entry.split(".")[0].split(":")[0])]
            if dirs:
                t["path"] = dirs
        if self.settings_dict:
            t["settings"] = self.settings_dict
        return t

    def cli_args(self) -> list[str]:
        """The command-line options that choose this controller (for a replay command)."""
        args = ["--controller", self.fmu or self.entry]
        for k, v in self.settings_dict.items():
            args += ["--controller-setting", f"{k}={_toml_value(v)}"]
        return args


def reference_spec(ecs_settings: dict | None = None, base: str = "") -> ControllerSpec:
    """The reference ECS with `[ecs]` settings (ECSSettings fields)."""
    return ControllerSpec(entry=REFERENCE_ENTRY, settings=canonical(ecs_settings or {}, "[ecs]"), base=base)


def check_entry(entry, where: str) -> str:
    if not isinstance(entry, str) or not _ENTRY.match(entry):
        raise ValueError(f"{where}: expected \"package.module:factory\", got {entry!r}")
    return entry


def canonical(settings: dict, where: str) -> str:
    """Settings as canonical JSON (sorted keys; inf and nan as Python's json writes them);
    TOML dates and times are refused."""
    def check(v, key):
        if isinstance(v, dict):
            for k, x in v.items():
                check(x, f"{key}.{k}")
        elif isinstance(v, list):
            for i, x in enumerate(v):
                check(x, f"{key}[{i}]")
        elif not isinstance(v, (str, int, float, bool)):
            raise ValueError(f"{where}: {key}: expected a string, number, boolean, list or table, got {v!r}")
    for k, v in settings.items():
        check(v, k)
    return json.dumps(settings, sort_keys=True)


def parse_setting(text: str) -> tuple[str, object]:
    """--controller-setting KEY=VALUE: VALUE read as a TOML value (0.5, true, [1, 2],
    "text"), or as plain text where it is none."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", key):
        raise ValueError(f"--controller-setting: expected KEY=VALUE with KEY a name, got {text!r}")
    try:
        v = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        v = value.strip()
    canonical({key: v}, "--controller-setting")
    return key, v


def parse_table(table, base: Path | None) -> ControllerSpec:
    """The `[controller]` table (data only; nothing is imported): entry or fmu, settings,
    and for an FMU mapping and ignore. ValueError("key: problem") otherwise."""
    if not isinstance(table, dict):
        raise ValueError(f"expected a table, got {table!r}")
    unknown = [k for k in table if k not in _TABLE_KEYS]
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (known: {', '.join(_TABLE_KEYS)})")
    if ("entry" in table) == ("fmu" in table):
        raise ValueError("entry/fmu: give exactly one: entry = \"package.module:factory\" or fmu = \"path/ecs.fmu\"")
    settings = table.get("settings", {})
    if not isinstance(settings, dict):
        raise ValueError(f"settings: expected a table of name = value, got {settings!r}")
    cs = ControllerSpec(settings=canonical(settings, "settings"), base=str(base or ""))
    if "entry" in table:
        for k in ("mapping", "ignore"):
            if k in table:
                raise ValueError(f"{k}: only for an FMU (fmu = ...)")
        dirs = table.get("path", [])
        if not isinstance(dirs, list) or not all(isinstance(d, str) and d for d in dirs):
            raise ValueError(f"path: expected a list of directories, got {dirs!r}")
        dirs = tuple(str((Path(d) if Path(d).is_absolute() or base is None else Path(base) / d).resolve())
                     for d in dirs)
        return replace(cs, entry=check_entry(table["entry"], "entry"), path=dirs)
    if "path" in table:
        raise ValueError("path: only for an entry (where to find its module)")
    fmu = table["fmu"]
    if not isinstance(fmu, str) or not fmu:
        raise ValueError(f"fmu: expected a path to an .fmu file, got {fmu!r}")
    path = Path(fmu)
    path = path if path.is_absolute() or base is None else Path(base) / path
    mapping = table.get("mapping", {})
    if not isinstance(mapping, dict) or not all(isinstance(v, str) for v in mapping.values()):
        raise ValueError(f"mapping: expected a table of fmu_variable = \"interface_name\", got {mapping!r}")
    ignore = table.get("ignore", [])
    if not isinstance(ignore, list) or not all(isinstance(v, str) for v in ignore):
        raise ValueError(f"ignore: expected a list of FMU variable names, got {ignore!r}")
    return replace(cs, fmu=str(path.resolve()), mapping=tuple(sorted(mapping.items())), ignore=tuple(ignore))


# ------------------------------------------------------------------------------ building

_BUILT: dict = {}


def build(cs: ControllerSpec, spec, *, dt_s: float, ecs_period_s: float, dtype: str):
    """The controller for one engine, built once per process for equal arguments (so the
    programs compiled for it are reused). ControllerError (one line) when it cannot be."""
    key = (cs, spec.digest(), dt_s, ecs_period_s, dtype)
    if key not in _BUILT:
        if cs.fmu:
            from ..fmi import load_fmu
            _BUILT[key] = load_fmu(cs, spec, dt_s=dt_s, ecs_period_s=ecs_period_s, dtype=dtype)
        else:
            _BUILT[key] = _from_entry(cs, spec, dt_s, ecs_period_s, dtype)
    return _BUILT[key]


def _from_entry(cs, spec, dt_s, ecs_period_s, dtype):
    module, _, attr = cs.entry.partition(":")
    where = "[controller] entry" if cs.kind != "reference" else "the reference ECS"
    mod = import_entry_module(module, (cs.base, *cs.path), cs.entry)
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerError(f"{where} {cs.entry}: module {module!r} ({_file(mod)}) has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ControllerError(f"{where} {cs.entry}: {attr!r} is not callable")
    try:
        controller = obj(spec, dt_s=dt_s, ecs_period_s=ecs_period_s, dtype=dtype, **cs.settings_dict)
    except ControllerError:
        raise
    except Exception as e:  # noqa: BLE001 - the user's factory: its error in one line
        raise ControllerError(f"{where} {cs.entry}: the factory raised {_one_line(e)}") from None
    try:
        check_protocol(controller)
    except ControllerError as e:
        raise ControllerError(f"{where} {cs.entry}: the factory returned no controller: {e}") from None
    return controller


def import_entry_module(module: str, dirs, entry: str):
    """The entry's module: installed, or in one of `dirs` (the campaign file's directory
    first), which then goes first on sys.path."""
    top = module.split(".")[0]
    dirs = [d for d in dirs if d]
    for d in dirs:
        if _holds(Path(d), top):
            if d not in sys.path:
                sys.path.insert(0, d)
            break
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name and (module == e.name or module.startswith(e.name + ".")):
            looked = f"nor {top}.py or {top}/ in {', '.join(dirs)}" if dirs else "and no campaign directory to look in"
            raise ControllerError(f"[controller] entry {entry}: no module {e.name!r} (not an installed package, "
                                  f"{looked})") from None
        raise ControllerError(f"[controller] entry {entry}: module {module!r} does not import: {_one_line(e)}") from None
    except SyntaxError as e:
        raise ControllerError(f"[controller] entry {entry}: module {module!r} does not import: "
                              f"{e.filename}:{e.lineno}: SyntaxError: {e.msg}") from None
    except Exception as e:  # noqa: BLE001 - the user's module: its error in one line
        raise ControllerError(f"[controller] entry {entry}: module {module!r} does not import: {_one_line(e)}") from None


def _holds(d: Path, top: str) -> bool:
    """Whether directory d holds the top-level module `top` (a file or a package)."""
    return (d / f"{top}.py").is_file() or (d / top).is_dir()


def _one_line(e: BaseException) -> str:
    """`Type: message (file:line)`, the line being the innermost frame outside importlib."""
    frames = [f for f in traceback.extract_tb(e.__traceback__) if "importlib" not in f.filename
              and not f.filename.startswith("<frozen")]
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    at = f" ({frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return f"{type(e).__name__}: {msg}{at}" if msg else f"{type(e).__name__}{at}"


def _file(mod) -> str:
    return getattr(mod, "__file__", None) or "namespace package"


# ------------------------------------------------------------------------------ identity

def identity(cs: ControllerSpec, controller) -> dict:
    """What a run tested, for its manifest: the entry and its settings, the installed
    distribution and version that provides it (if any) and a sha256 over its top-level
    package or module (every file, data and binaries included; byte code left out); for
    an FMU its path, sha256 and GUID or instantiation token (`controller.identity()`)."""
    out = {"kind": cs.kind, "settings": cs.settings_dict}
    if cs.fmu:
        return out | controller.identity()
    top = cs.entry.split(":")[0].split(".")[0]
    mod = sys.modules.get(top) or importlib.import_module(top)
    path = Path(getattr(mod, "__file__", None) or next(iter(getattr(mod, "__path__", []))))
    root = path.parent if path.name == "__init__.py" else path
    dist = importlib.metadata.packages_distributions().get(top, [None])[0]
    version = None
    if dist:
        try:
            version = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            dist = None
    return out | {"entry": cs.entry, "distribution": dist, "version": version, "path": str(root),
                  "sha256": tree_digest(root)}


def tree_digest(root: Path) -> str:
    """sha256 over a file, or over a directory's files (relative path and content, in
    sorted order), byte code and __pycache__ left out."""
    h = hashlib.sha256()
    root = Path(root)
    # byte code is derived: it changes whenever Python runs the code
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file()
                                                 and "__pycache__" not in p.parts
                                                 and not p.name.endswith((".pyc", ".pyo")))
    for p in files:
        h.update(str(p.relative_to(root.parent if root.is_file() else root)).encode() + b"\0")
        h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def same_controller(a: dict | None, b: dict | None) -> bool:
    """Whether two identities name the same controller: kind, entry or FMU, settings,
    sha256 (the path may differ, as on another machine)."""
    keys = ("kind", "entry", "settings", "sha256", "guid", "mapping", "ignore")
    pick = lambda d: {k: (d or {}).get(k) for k in keys}
    return pick(a) == pick(b)


def differences(a: dict | None, b: dict | None) -> list[str]:
    """What changed between two identities, one phrase each."""
    a, b = a or {}, b or {}
    out = []
    for k in ("kind", "entry", "fmu", "distribution", "version", "guid", "sha256", "settings", "mapping", "ignore"):
        if a.get(k) != b.get(k):
            show = lambda v: (str(v)[:12] if k == "sha256" and v else json.dumps(v) if isinstance(v, (dict, list)) else v)
            out.append(f"{k} {show(a.get(k))} -> {show(b.get(k))}")
    return out


def _toml_value(v) -> str:
    import tomli_w
    return tomli_w.dumps({"v": v})[4:].strip()
