"""Campaign files (TOML): `[campaign]` settings, `[[scenario]]` tables (the fields of
`es.Scenario`, faults as inline tables with a `kind`), `[[sweep]]` tables that expand a
base scenario over the Cartesian product of listed values or ranges, and `[[requirement]]`
tables (`enginesim.requirements`).

Parsing is data only (tomllib, then typed conversion; nothing is evaluated). Every problem
is one `CampaignError` line naming the file, the table and the key."""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import re
import string
import tomllib
import typing
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

from ..sim import faults as flt
from .. import limits, sim
from ..catalog import load_engine
from ..ecs.controllers import REFERENCE_ENTRY, ControllerSpec, parse_table, reference_spec
from ..ecs.reference import ECSSettings
from .requirements import Requirement, parse_requirement
from ..sim.scenario import Command, Initial, Load, Scenario, ScenarioError
from ..spec import EngineFileError
from ..tomltypes import coerce, is_number

MODES = ("auto", *sim.MODES)     # auto: fused for a fusable controller, host for any other
DTYPES = ("float32", "float64")
FAULT_KINDS = {t.__name__: t for t in flt.FAULT_TYPES} | {"PropellerEmergence": flt.PropellerEmergence}
FAULT_CLASSES = {t.__name__ for t in flt.FAULT_TYPES}     # what a fault:<Kind> anchor may name
_PATH = re.compile(r"^[a-z_][a-z0-9_]*(\[\d+\]|\.[a-z_][a-z0-9_]*)*$")
_TOKEN = re.compile(r"\[(\d+)\]|\.?([a-z_][a-z0-9_]*)")


class CampaignError(ValueError):
    """A bad campaign file: one line, naming the file, the table and the key."""


@dataclass(frozen=True)
class Settings:
    """The `[campaign]` table. engine: a bundled name or a path (relative to the campaign
    file); scenarios may name another engine with their own `engine` key."""
    name: str
    engine: str
    dt_s: float = 1e-3
    ecs_period_s: float = 0.01
    record_hz: float = 20.0
    mode: str = "auto"
    dtype: str = "float32"
    description: str = ""


@dataclass(frozen=True)
class FuzzSettings:
    """The `[fuzz]` table: the fault model `enginesim fuzz` draws from for this campaign
    (command-line options override it). kinds: fault kinds (default every kind the engine
    has); max_faults per scenario; batch: scenarios simulated at once; seed of the search."""
    kinds: tuple[str, ...] = ()
    max_faults: int = 3
    batch: int = 32
    seed: int = 0


@dataclass(frozen=True)
class Entry:
    """One scenario of the campaign: its engine (name or resolved path), the scenario, and
    the table it came from (for messages)."""
    engine: str
    scenario: Scenario
    origin: str


@dataclass(frozen=True)
class Campaign:
    settings: Settings
    entries: tuple[Entry, ...]
    requirements: tuple[Requirement, ...]
    source: str
    digest: str
    text: str = dataclasses.field(default="", repr=False)
    ecs: ECSSettings = ECSSettings()     # the [ecs] table: the reference ECS's settings
    fuzz: FuzzSettings = FuzzSettings()  # the [fuzz] table: the fault model to fuzz with
    controller: ControllerSpec = ControllerSpec(entry=REFERENCE_ENTRY)   # [controller], or [ecs]
    # requirements not yet checked against the controller's names (a [controller] is
    # loaded at run time): (requirement, its table) pairs, for `check_names`
    unchecked: tuple = ()

    @property
    def name(self) -> str:
        return self.settings.name

    @property
    def scenarios(self) -> tuple[Scenario, ...]:
        return tuple(e.scenario for e in self.entries)

    def engines(self) -> dict:
        """engine key -> EngineSpec, in first-use order."""
        return {k: load_engine(k) for k in dict.fromkeys(e.engine for e in self.entries)}

    def check_names(self, signals, events) -> None:
        """CampaignError (one line) unless every requirement's signal and events are among
        the names given: those of the loaded controller (a run), or the stored columns (a
        judge). Requirements checked when parsing (the reference ECS's) pass anyway."""
        for r, where in self.unchecked:
            try:
                r.check_names(signals, events)
            except ValueError as e:
                raise CampaignError(f"{self.source}: {where}: {e}") from None


# ------------------------------------------------------------------------------ typed fields

def _build(cls, table, key, *, skip=()):
    """cls(**table) with every field typed; unknown and missing keys named."""
    if not isinstance(table, dict):
        raise ValueError(f"{key}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in skip}
    unknown = [k for k in table if k not in fields]
    if unknown:
        raise ValueError(f"{key}{'.' if key else ''}{unknown[0]}: unknown key (known: {', '.join(fields)})")
    for name, f in fields.items():
        if name not in table and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ValueError(f"{key}{'.' if key else ''}{name}: missing")
    return cls(**{k: coerce(v, hints[k], f"{key}{'.' if key else ''}{k}") for k, v in table.items()})


def _fault(table, key):
    if not isinstance(table, dict):
        raise ValueError(f"{key}: expected an inline table with a kind, got {table!r}")
    kind = table.get("kind")
    if kind not in FAULT_KINDS:
        raise ValueError(f"{key}.kind: expected one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    rest = {k: v for k, v in table.items() if k != "kind"}
    cls = FAULT_KINDS[kind]
    if not isinstance(cls, type):   # PropellerEmergence: a function making a LoadStep
        unknown = [k for k in rest if k not in ("t_on_s", "t_off_s", "scale")]
        if unknown:
            raise ValueError(f"{key}.{unknown[0]}: unknown key (known: kind, t_on_s, t_off_s, scale)")
        for k in ("t_on_s", "t_off_s"):
            if k not in rest:
                raise ValueError(f"{key}.{k}: missing")
        return cls(**{k: coerce(v, float, f"{key}.{k}") for k, v in rest.items()})
    hints = typing.get_type_hints(cls)
    if isinstance(rest.get("index"), list):   # (cylinder, injector) pairs arrive as lists
        hints = {**hints, "index": tuple[int, ...]}
    for name in rest:
        if name not in hints:
            known = ", ".join(["kind", *(f.name for f in dataclasses.fields(cls))])
            raise ValueError(f"{key}.{name}: unknown key (known: {known})")
    missing = [f.name for f in dataclasses.fields(cls)
               if f.name not in rest and f.default is dataclasses.MISSING]
    if missing:
        raise ValueError(f"{key}.{missing[0]}: missing")
    return cls(**{k: coerce(v, hints[k], f"{key}.{k}") for k, v in rest.items()})


SCENARIO_KEYS = tuple(f.name for f in dataclasses.fields(Scenario)) + ("engine",)


def scenario_from_table(table: dict) -> tuple[Scenario, str | None]:
    """An `es.Scenario` (and its `engine` key, or None) from a `[[scenario]]` table."""
    if not isinstance(table, dict):
        raise ValueError(f"expected a table, got {table!r}")
    unknown = [k for k in table if k not in SCENARIO_KEYS]
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (known: {', '.join(SCENARIO_KEYS)})")
    for k in ("name", "duration_s"):
        if k not in table:
            raise ValueError(f"{k}: missing")
    kw = {"name": coerce(table["name"], str, "name"), "duration_s": coerce(table["duration_s"], float, "duration_s")}
    if "initial" in table:
        kw["initial"] = _build(Initial, table["initial"], "initial")
    if "load" in table:
        kw["load"] = _build(Load, table["load"], "load")
    if "seed" in table:
        kw["seed"] = coerce(table["seed"], int, "seed")
    if "tags" in table:
        kw["tags"] = coerce(table["tags"], tuple[str, ...], "tags")
    for k, make in (("commands", lambda t, key: _build(Command, t, key)), ("faults", _fault)):
        if k in table:
            if not isinstance(table[k], list):
                raise ValueError(f"{k}: expected a list of tables, got {table[k]!r}")
            kw[k] = tuple(make(t, f"{k}[{i}]") for i, t in enumerate(table[k]))
    engine = coerce(table["engine"], str, "engine") if "engine" in table else None
    return Scenario(**kw), engine


def nondefault_fields(obj) -> dict:
    """A dataclass's fields that differ from their defaults, tuples as lists (TOML arrays)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.default is not dataclasses.MISSING and v == f.default or v is None:
            continue
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def scenario_to_table(sc: Scenario, engine: str | None = None) -> dict:
    """The `[[scenario]]` table that `scenario_from_table` reads back as `sc`."""
    inverse = {cls: kind for kind, cls in FAULT_KINDS.items() if isinstance(cls, type)}
    t = {"name": sc.name, "duration_s": sc.duration_s}
    if engine:
        t["engine"] = engine
    for key in ("initial", "load"):
        if getattr(sc, key) != type(getattr(sc, key))():
            t[key] = nondefault_fields(getattr(sc, key))
    if sc.commands:
        t["commands"] = [nondefault_fields(c) for c in sc.commands]
    if sc.faults:
        t["faults"] = [{"kind": inverse[type(f)], **nondefault_fields(f)} for f in sc.faults]
    t["seed"] = sc.seed
    if sc.tags:
        t["tags"] = list(sc.tags)
    return t


# ------------------------------------------------------------------------------ sweeps

def _tokens(path: str):
    if not _PATH.match(path) or "__" in path:
        raise ValueError(f"not a field path like initial.crank_deg or faults[0].t_on_s: {path!r}")
    return [int(i) if i else name for i, name in _TOKEN.findall(path)]


def _get(tree, path: str):
    node = tree
    for t in _tokens(path):
        if isinstance(t, int):
            if not isinstance(node, list) or t >= len(node):
                raise ValueError(f"{path}: no item {t} in the base scenario")
        elif not isinstance(node, dict) or t not in node:
            raise ValueError(f"{path}: no {t!r} in the base scenario")
        node = node[t]
    return node


def _set(tree, path: str, value) -> None:
    tokens = _tokens(path)
    if tokens[0] not in SCENARIO_KEYS or tokens[0] == "name":
        raise ValueError(f"{path}: not a scenario field that can be swept (fields: {', '.join(SCENARIO_KEYS[1:])})")
    node = tree
    for t, nxt in zip(tokens[:-1], tokens[1:]):
        if isinstance(t, int):
            if not isinstance(node, list) or t >= len(node):
                raise ValueError(f"{path}: the base scenario has no item {t} to sweep")
        elif t not in node:
            if isinstance(nxt, int):
                raise ValueError(f"{path}: the base scenario has no {t!r} list to sweep")
            node[t] = {}
        node = node[t]
        if not isinstance(node, (dict, list)):
            raise ValueError(f"{path}: {t!r} is not a table or list")
    last = tokens[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ValueError(f"{path}: the base scenario has no item {last} to sweep")
    elif not isinstance(node, dict):
        raise ValueError(f"{path}: not a table")
    node[last] = value


def _values(spec, key) -> list:
    """A sweep axis: a list of values, or {from, to, step} (inclusive of `to`)."""
    if isinstance(spec, list):
        if not spec:
            raise ValueError(f"{key}: empty list")
        return list(spec)
    if isinstance(spec, dict):
        extra = set(spec) - {"from", "to", "step"}
        if extra or len(spec) != 3:
            raise ValueError(f"{key}: a range is {{from, to, step}}, got keys {', '.join(spec)}")
        lo, hi, step = (coerce(spec[k], float, f"{key}.{k}") for k in ("from", "to", "step"))
        if step <= 0 or hi < lo or (hi - lo) / step > 100_000:
            raise ValueError(f"{key}: need step > 0, to >= from and at most 100000 values")
        n = int(math.floor((hi - lo) / step + 1e-9)) + 1
        ints = all(isinstance(spec[k], int) and is_number(spec[k]) for k in ("from", "to", "step"))
        return [int(round(lo + i * step)) if ints else round(lo + i * step, 12) for i in range(n)]
    raise ValueError(f"{key}: expected a list of values or a {{from, to, step}} range, got {spec!r}")


def _name(template: str, tree: dict, index: int) -> str:
    """The template with `{path[:format]}` fields taken from the expanded scenario (no
    attribute lookup, no code: only field paths), and `{index}` the combination number."""
    out = []
    for literal, field, fmt, conv in string.Formatter().parse(template):
        out.append(literal)
        if field is None:
            continue
        if conv:
            raise ValueError(f"name: conversions (!{conv}) are not allowed in a template")
        value = index if field == "index" else _get(tree, field)
        if not isinstance(value, (int, float, str)):
            raise ValueError(f"name: {{{field}}} is not a number or string")
        try:
            out.append(format(value, fmt or ""))
        except ValueError as e:
            raise ValueError(f"name: {{{field}:{fmt}}}: {e}") from None
    return "".join(out)


def expand_sweep(table: dict) -> list[dict]:
    """The scenario tables of a `[[sweep]]`: the base (every key but `name` and `over`)
    with each combination of the `over` axes set, in the order the axes are listed (the
    last varies fastest), named by the `name` template."""
    if not isinstance(table, dict):
        raise ValueError(f"expected a table, got {table!r}")
    if "name" not in table:
        raise ValueError("name: missing (a template such as start_{initial.crank_deg:03.0f})")
    template = coerce(table["name"], str, "name")
    over = table.get("over")
    if not isinstance(over, dict) or not over:
        raise ValueError("over: missing or empty (a table of field path = values or {from, to, step})")
    base = {k: v for k, v in table.items() if k not in ("name", "over")}
    axes = [(path, _values(v, f"over.{path}")) for path, v in over.items()]
    count = math.prod(len(v) for _, v in axes)
    if count > limits.HARD_MAX_SCENARIOS:
        raise ValueError(f"over: {' x '.join(str(len(v)) for _, v in axes)} = {count:,} scenarios, more than "
                         f"the {limits.HARD_MAX_SCENARIOS:,} a campaign may hold")
    for path, _ in axes:
        try:
            _set(_deep_copy(base), path, None)
        except ValueError as e:
            raise ValueError(f"over.{e}") from None
    try:
        fields = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
        for f in fields - {"index"}:
            _tokens(f)
    except ValueError as e:
        raise ValueError(f"name: {e}") from None
    if not fields & ({p for p, _ in axes} | {"index"}):
        raise ValueError("name: the template uses none of the swept fields (names would repeat)")
    out = []
    for i, combo in enumerate(itertools.product(*(v for _, v in axes))):
        tree = _deep_copy(base)
        for (path, _), v in zip(axes, combo):
            _set(tree, path, v)
        tree["name"] = _name(template, tree, i)
        out.append(tree)
    return out


def _deep_copy(x):
    if isinstance(x, dict):
        return {k: _deep_copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deep_copy(v) for v in x]
    return x


# ------------------------------------------------------------------------------ the file

def _settings(table) -> Settings:
    s = _build(Settings, table, "")
    if s.mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {s.mode!r}")
    if s.dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {', '.join(DTYPES)}, got {s.dtype!r}")
    limits.timing(s.dt_s, s.ecs_period_s, s.record_hz)
    limits.check_name(s.name)
    return s


def _ecs(table) -> ECSSettings:
    """The [ecs] table: fields of the reference ECS's ECSSettings, each >= 0 (a time may
    be inf: never)."""
    st = _build(ECSSettings, table, "")
    for f in dataclasses.fields(st):
        v = getattr(st, f.name)
        if v is not None and not (v >= 0 and (math.isfinite(v) or f.name.endswith("_s"))):
            raise ValueError(f"{f.name}: must be >= 0{' (inf: never)' if f.name.endswith('_s') else ''}, got {v}")
    if st.speed_window_deg > 720.0:
        raise ValueError(f"speed_window_deg: must be at most 720 (two revolutions; 0: a firing interval), "
                         f"got {st.speed_window_deg}")
    return st


def _fuzz(table) -> FuzzSettings:
    from ..testing.space import FAULT_KINDS as FUZZ_KINDS
    f = _build(FuzzSettings, table, "")
    bad = [k for k in f.kinds if k not in FUZZ_KINDS]
    if bad:
        raise ValueError(f"kinds: unknown fault kind {bad[0]!r} (known: {', '.join(FUZZ_KINDS)})")
    for key in ("max_faults", "batch"):
        if getattr(f, key) < 1:
            raise ValueError(f"{key}: must be at least 1, got {getattr(f, key)}")
    return f


def _engine_key(name: str, base: Path | None) -> str:
    """A bundled engine name as is; a path resolved against the campaign file's folder."""
    if name.endswith(".toml") or "/" in name:
        p = Path(name)
        return str(p if p.is_absolute() or base is None else (base / p).resolve())
    return name


def parse_campaign(text: str, source: str = "<string>", base: Path | None = None) -> Campaign:
    """Parse and validate a campaign: every scenario against its engine, every requirement
    against the engines' signals and event codes."""
    def fail(where, msg):
        raise CampaignError(f"{source}: {where}: {msg}")

    def table(where, parse, *args):
        """parse(*args), its ValueError named by the table it reads."""
        try:
            return parse(*args)
        except ValueError as e:
            fail(where, e)

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"{source}: TOML syntax: {e}") from None
    for k in doc:
        if k not in ("campaign", "ecs", "controller", "fuzz", "scenario", "sweep", "requirement"):
            fail(f"[{k}]", "unknown table (known: [campaign], [ecs], [controller], [fuzz], [[scenario]], "
                           "[[sweep]], [[requirement]])")
    if not isinstance(doc.get("campaign"), dict):
        fail("[campaign]", "missing (name, engine, dt_s, ecs_period_s, record_hz, mode)")
    settings = table("[campaign]", _settings, doc["campaign"])
    ecs = table("[ecs]", _ecs, doc.get("ecs", {}))
    if "ecs" in doc and "controller" in doc:
        fail("[controller]", "a campaign has [ecs] (settings of the reference ECS) or [controller] (the ECS "
                             "under test), not both")
    if "controller" in doc:
        controller = table("[controller]", parse_table, doc["controller"], base)
    else:
        controller = table("[controller]", reference_spec, {k: v for k, v in dataclasses.asdict(ecs).items()
                                                            if k in doc.get("ecs", {})}, str(base or ""))
    fuzz = table("[fuzz]", _fuzz, doc.get("fuzz", {}))
    for k in ("scenario", "sweep", "requirement"):
        if k in doc and not isinstance(doc[k], list):
            fail(f"[{k}]", f"must be an array of tables: write [[{k}]]")

    raw = []   # (origin, table)
    for i, t in enumerate(doc.get("scenario", [])):
        raw.append((f"[[scenario]] {i + 1}" + (f" {t.get('name')!r}" if isinstance(t, dict) else ""), t))
    for i, t in enumerate(doc.get("sweep", [])):
        where = f"[[sweep]] {i + 1}" + (f" {t.get('name')!r}" if isinstance(t, dict) else "")
        try:
            raw += [(f"{where} -> {x['name']!r}", x) for x in expand_sweep(t)]
        except ValueError as e:
            fail(where, e)
    if not raw:
        fail("[[scenario]]", "the campaign has no scenarios (add [[scenario]] or [[sweep]] tables)")

    specs, entries, seen = {}, [], {}
    for origin, t in raw:
        try:
            sc, engine = scenario_from_table(t)
        except (ValueError, TypeError) as e:
            fail(origin, e)
        key = _engine_key(engine or settings.engine, base)
        if key not in specs:
            try:
                specs[key] = load_engine(key)
            except EngineFileError as e:
                fail(origin if engine else "[campaign]", f"engine: {e}")
        try:
            sc.validate(specs[key])
        except ScenarioError as e:
            fail(origin, str(e).split(": ", 1)[1] if str(e).startswith("scenario ") else e)
        if sc.name in seen:
            fail(origin, f"name: duplicate scenario name {sc.name!r} (also {seen[sc.name]})")
        seen[sc.name] = origin
        entries.append(Entry(engine=key, scenario=sc, origin=origin))

    requirements, names, unchecked = [], set(), []
    # the reference ECS's names are known now; another controller declares its own once it
    # is loaded (`Campaign.check_names`), so here only what the plant records is known
    reference = controller.kind == "reference"
    signals, events = _names(settings, specs, reference)
    for i, t in enumerate(doc.get("requirement", [])):
        where = f"[[requirement]] {i + 1}" + (f" {t.get('name')!r}" if isinstance(t, dict) else "")
        try:
            r = parse_requirement(t)
            if reference:
                r.check_names(signals, events)
            else:
                unchecked.append((r, where))
        except ValueError as e:
            fail(where, e)
        if r.name in names:
            fail(where, f"name: duplicate requirement name {r.name!r}")
        selected = [e.scenario for e in entries if r.selects(e.scenario.name, e.scenario.tags)]
        if not selected:
            fail(where, "scenarios/tags: selects no scenario of the campaign")
        # a requirement that can only be skipped would make a vacuous green night
        if r.after.startswith("fault:") and r.after[6:] not in FAULT_CLASSES:
            fail(where, f"after: no fault kind {r.after[6:]!r} (known: {', '.join(sorted(FAULT_CLASSES))})")
        anchors = [(sc, r.anchor_s(sc)) for sc in selected]
        if all(a is None for _, a in anchors):
            fail(where, f"after: no selected scenario has {r.after[6:] + ' ' if ':' in r.after else ''}fault "
                        f"(after = {r.after!r}): the requirement would be skipped in every one")
        if all(a is None or a + r.from_s >= sc.duration_s - 1e-9 for sc, a in anchors):
            fail(where, f"from_s: its window opens {r.from_s:g} s after the anchor, after every selected scenario "
                        f"has ended (the longest runs {max(sc.duration_s for sc in selected):g} s)")
        for pat in r.xfail:
            if not any(r.selects(e.scenario.name, e.scenario.tags) and fnmatchcase(e.scenario.name, pat)
                       for e in entries):
                fail(where, f"xfail: pattern {pat!r} matches no scenario the requirement selects")
        names.add(r.name)
        requirements.append(r)
    digest = hashlib.sha256(text.encode()).hexdigest()
    return Campaign(settings=settings, entries=tuple(entries), requirements=tuple(requirements), source=source,
                    digest=digest, text=text, ecs=ecs, fuzz=fuzz, controller=controller, unchecked=tuple(unchecked))


def _names(settings, specs, reference=True) -> tuple[set, set]:
    """Signals (timeseries and cycle columns) and event codes the campaign's runs can have,
    with the reference ECS's status and alarms where it is the controller."""
    from ..sim import event_codes, signal_names
    from .requirements import DERIVED_CYCLE_SIGNALS
    signals, events = set(DERIVED_CYCLE_SIGNALS), set()
    for spec in specs.values():
        signals |= set(signal_names(spec, dt_s=settings.dt_s, ecs_period_s=settings.ecs_period_s,
                                    status=None if reference else {}))
        events |= set(event_codes(spec, ecs_period_s=settings.ecs_period_s, dt_s=settings.dt_s,
                                  alarm_names=None if reference else ()))
    return signals, events


def load_campaign(path) -> Campaign:
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CampaignError(f"{p}: cannot read: {e}") from None
    return parse_campaign(text, source=str(p), base=p.parent)
