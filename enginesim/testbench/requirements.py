"""Requirements on stored results, with Signal Temporal Logic (STL) semantics.

A `Requirement` is judged per scenario on the result tables (`scenarios`, `timeseries`,
`cycles`, `events`: pandas DataFrames only, no JAX) and gives a verdict and a robustness
margin: how far the requirement is from being violated, in the signal's unit (positive:
satisfied by that much; negative: violated by that much). `judge` returns one row per
(selected scenario, requirement).

Window. Every requirement looks at the samples of the sampled trace x(t) with
``a <= t <= e`` (1e-9 s tolerance on both ends), where the anchor is t=0 (``after="start"``),
the first fault onset (``"fault"``), the first onset of one fault class (``"fault:CCMDropout"``)
or the first event whose code matches a pattern and whose state is "on" or ""
(``"event:ccm_*_lost"``), ``a = anchor + from_s`` and ``e = anchor + to_s`` (or the
scenario's end). A scenario without the anchor is "skipped", as is a signal requirement
whose window holds no sample.

Band margin. ``b(t) = min(x(t) - min, max - x(t))`` over the bounds given; a signal pattern
with ``*`` takes the minimum over all matching columns. A NaN sample counts as outside the
band (b = -inf): nothing shows it was inside. With ``W`` the window's samples:

- always:      margin = min_{t in W} b(t)                        (STL ``always[a:e] band``)
- eventually:  margin = max_{t in W, t <= a+within_s} min_{s in W, t <= s <= t+hold_s} b(s)
               (STL ``eventually[a:a+within](always[0:hold] band)``)
- recovers:    margin = max_{t in W, t <= a+within_s} min_{s in W, s >= t} b(s)
               (STL ``eventually[a:a+within](always band)`` on the trace cut at e)

End of the trace. As in RTAMT's discrete-time offline semantics, samples past the end of
the window simply do not exist: the hold of ``eventually`` is the minimum over the samples
that are there, so a band reached ``hold_s`` before the window end or later counts as
held for the rest of it (RTAMT pads ``always[0:h]`` with +inf past the trace end and
``eventually[a:b]`` with -inf, which is the same thing). An empty window, which RTAMT
would score +inf (always) or -inf (eventually), is "skipped" here instead.

Events. ``never`` fails (margin -inf) if an event whose code matches ``event`` with state
"on" or "" lies in the window, and passes with +inf otherwise. ``event_within`` takes the
first such event at or after ``a`` anywhere in the scenario's record (``to_s`` has no
meaning for it) and has margin ``within_s - (t_event - a)`` seconds; -inf if none occurs.

A scenario that the simulator stopped (status "failed" or "error") is not judged: its rows
are "error" with NaN margin at the failure time.

Known failures. ``xfail`` lists scenario patterns where the requirement is known to fail
(a defect of the ECS under test, with ``xfail_reason``: a ticket, say): there a failing
verdict is "xfail" and does not fail the campaign, and a passing one is "xpass", which
does (the defect is gone, so the entry must go too: strict, as pytest's ``strict=True``).
Margins stay as judged.
"""
from __future__ import annotations

import math
import re
import typing
from dataclasses import dataclass, fields
from fnmatch import fnmatchcase

import numpy as np
import pandas as pd

from .. import limits
from ..tomltypes import coerce, is_number
from ..units import unit_of

KINDS = ("always", "eventually", "recovers", "never", "event_within")
SIGNAL_KINDS = ("always", "eventually", "recovers")
EVENT_KINDS = ("never", "event_within")
DERIVED_CYCLE_SIGNALS = ("pmax_spread_bar", "imep_spread_bar", "speed_cycle_rpm")
COLUMNS = ("scenario", "requirement", "kind", "signal", "verdict", "margin", "unit", "t_s", "message")
VERDICTS = ("pass", "fail", "error", "skipped", "xfail", "xpass")
FAILING = ("fail", "xpass")          # the verdicts that fail a campaign (exit code 1)


def shown_verdicts(present) -> list[str]:
    """The verdict columns of a count table: pass, fail, error and skipped always, xfail
    and xpass where `present` (verdicts that occur) holds them."""
    present = set(present)
    return [k for k in VERDICTS if k not in ("xfail", "xpass") or k in present]
TOL_S = 1e-9

_FAULT_CLASS_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_KEY_COLUMNS = {"scenario", "t_s", "cycle"}
_ON_STATES = ("on", "")
_MAX_KNOWN = 8
# kind -> keys that have no effect for it; setting one is a mistake in the requirement file
_UNUSED = {
    "always": ("event", "within_s", "hold_s"),
    "eventually": ("event",),
    "recovers": ("event", "hold_s"),
    "never": ("signal", "min", "max", "within_s", "hold_s"),
    "event_within": ("signal", "min", "max", "hold_s", "to_s"),
}


def _known(names, pattern: str = "") -> str:
    """At most _MAX_KNOWN names, those sharing the longest prefix with `pattern` first."""
    def shared(n):
        k = 0
        while k < min(len(n), len(pattern)) and n[k] == pattern[k]:
            k += 1
        return k
    names = sorted(set(names), key=lambda n: (-shared(n), n))
    more = ", ..." if len(names) > _MAX_KNOWN else ""
    return ", ".join(names[:_MAX_KNOWN]) + more


def _split_tags(tags) -> tuple[str, ...]:
    if tags is None or (not isinstance(tags, (str, list, tuple, set, frozenset)) and pd.isna(tags)):
        return ()
    if isinstance(tags, str):
        tags = tags.split(",")
    return tuple(t.strip() for t in tags if t and t.strip())


def _g(v: float) -> str:
    return f"{v:g}"


def _num(v: float) -> str:
    """Margins and times for messages: 2 decimals, more for tiny values."""
    if not math.isfinite(v):
        return str(v)
    return f"{v:.2f}" if v == 0 or abs(v) >= 0.01 else f"{v:.2e}"


@dataclass(frozen=True)
class Requirement:
    """One requirement; see the module docstring for the semantics. Validated on
    construction (ValueError "<key>: <problem>")."""
    name: str
    kind: str
    signal: str | None = None
    min: float | None = None
    max: float | None = None
    event: str | None = None
    after: str = "start"
    from_s: float = 0.0
    to_s: float | None = None
    within_s: float | None = None
    hold_s: float = 0.0
    scenarios: tuple[str, ...] = ("*",)
    tags: tuple[str, ...] = ()
    description: str = ""
    xfail: tuple[str, ...] = ()      # scenario patterns where it is known to fail
    xfail_reason: str = ""

    def __post_init__(self):
        # accept lists (and a lone string) so that a hand-built Requirement is hashable
        for key in ("scenarios", "tags", "xfail"):
            v = getattr(self, key)
            object.__setattr__(self, key, (v,) if isinstance(v, str) else tuple(v))
        _validate(self)

    def selects(self, name: str, tags) -> bool:
        """`name` matches one of `scenarios` and, if `tags` are given, the scenario has one
        of them (`tags`: the scenario's tags, a list or a comma-separated string)."""
        if not any(fnmatchcase(name, p) for p in self.scenarios):
            return False
        return not self.tags or bool(set(self.tags) & set(_split_tags(tags)))

    def known_failure(self, name: str) -> bool:
        """Whether `name` matches one of the `xfail` patterns."""
        return any(fnmatchcase(name, p) for p in self.xfail)

    def anchor_s(self, scenario) -> float | None:
        """When this requirement's anchor can first occur in `scenario` (an es.Scenario):
        0 for the start (and for an event, which only the run can tell), the first onset of
        a matching fault, or None where the scenario has no such fault."""
        what, arg = _parse_after(self.after)
        if what == "fault_class":
            times = [f.t_on_s for f in scenario.faults if type(f).__name__ == arg]
        elif what == "fault":
            times = [f.t_on_s for f in scenario.faults]
        else:
            return 0.0
        return min(times) if times else None

    def unit(self) -> str:
        """The signal's unit from the last _suffix of its name (cylinder indices and
        wildcards skipped: p_cyl_bar_* -> bar); "s" for event kinds; "" if unknown."""
        if self.kind in EVENT_KINDS:
            return "s"
        return unit_of(self.signal or "")

    def check_names(self, signals, events) -> None:
        """ValueError unless `signal` matches one of `signals` (derived ones included) and
        the event patterns (`event`, an "event:" anchor) match one of `events` (codes)."""
        if self.kind in SIGNAL_KINDS and not any(fnmatchcase(s, self.signal) for s in signals):
            raise ValueError(f"signal: unknown signal {self.signal!r} (known: {_known(signals, self.signal)})")
        if self.kind in EVENT_KINDS and not any(fnmatchcase(c, self.event) for c in events):
            raise ValueError(f"event: pattern {self.event!r} matches no event code "
                             f"(known: {_known(events, self.event)})")
        if self.after.startswith("event:"):
            pat = self.after[len("event:"):]
            if not any(fnmatchcase(c, pat) for c in events):
                raise ValueError(f"after: pattern {pat!r} matches no event code (known: {_known(events, pat)})")


def _validate(r: Requirement) -> None:
    limits.check_name(r.name)
    if r.kind not in KINDS:
        raise ValueError(f"kind: unknown kind {r.kind!r} (one of {', '.join(KINDS)})")
    for key in ("min", "max", "from_s", "to_s", "within_s", "hold_s"):
        v = getattr(r, key)
        if v is not None and not (is_number(v) and math.isfinite(v)):
            raise ValueError(f"{key}: expected a finite number, got {v!r}")
    for key in _UNUSED[r.kind]:
        default = 0.0 if key == "hold_s" else None
        if getattr(r, key) != default:
            raise ValueError(f"{key}: not used by kind {r.kind!r}")
    if r.kind in SIGNAL_KINDS:
        if not r.signal:
            raise ValueError(f"signal: required for kind {r.kind!r}")
        if r.min is None and r.max is None:
            raise ValueError(f"min: kind {r.kind!r} needs min and/or max")
        if r.min is not None and r.max is not None and r.min > r.max:
            raise ValueError(f"min: {_g(r.min)} is greater than max {_g(r.max)}")
    elif not r.event:
        raise ValueError(f"event: required for kind {r.kind!r}")
    if r.kind in ("eventually", "recovers", "event_within"):
        if r.within_s is None:
            raise ValueError(f"within_s: required for kind {r.kind!r}")
        if r.within_s <= 0:
            raise ValueError(f"within_s: must be > 0, got {_g(r.within_s)}")
    if r.hold_s < 0:
        raise ValueError(f"hold_s: must be >= 0, got {_g(r.hold_s)}")
    if r.to_s is not None and r.to_s <= r.from_s:
        raise ValueError(f"to_s: must be greater than from_s ({_g(r.from_s)}), got {_g(r.to_s)}")
    _parse_after(r.after)
    for key in ("scenarios", "tags", "xfail"):
        v = getattr(r, key)
        if not all(isinstance(p, str) and p for p in v):
            raise ValueError(f"{key}: expected non-empty strings, got {list(v)!r}")
    if not r.scenarios:
        raise ValueError("scenarios: must not be empty")
    if r.xfail and not r.xfail_reason.strip():
        raise ValueError("xfail_reason: required with xfail (why the failure is known: a ticket, say)")
    if r.xfail_reason and not r.xfail:
        raise ValueError("xfail_reason: given without xfail")


def _parse_after(after) -> tuple[str, str]:
    """("start"|"fault"|"fault_class"|"event", argument)."""
    if after in ("start", "fault"):
        return after, ""
    if isinstance(after, str) and after.startswith("fault:") and _FAULT_CLASS_RE.match(after[6:]):
        return "fault_class", after[6:]
    if isinstance(after, str) and after.startswith("event:") and after[6:].strip():
        return "event", after[6:]
    raise ValueError(f"after: expected start, fault, fault:<FaultClass> or event:<code pattern>, got {after!r}")


def parse_requirement(table: dict) -> Requirement:
    """A Requirement from a TOML table; ValueError "<key>: <problem>" on bad input."""
    if not isinstance(table, dict):
        # ValueError like every other bad input: callers report one kind of error per file
        raise ValueError(  # noqa: TRY004
            f"requirement: expected a table, got {type(table).__name__}")
    known = [f.name for f in fields(Requirement)]
    for key in table:
        if key not in known:
            raise ValueError(f"{key}: unknown key (known: {', '.join(known)})")
    for key in ("name", "kind"):
        if key not in table:
            raise ValueError(f"{key}: missing")
    hints = typing.get_type_hints(Requirement)
    args = {}
    for key, v in table.items():
        if typing.get_origin(hints[key]) is tuple:      # patterns, tags: one or a list
            if isinstance(v, str):
                v = [v]
            try:
                v = coerce(v, hints[key], key)
            except ValueError:
                raise ValueError(f"{key}: expected a string or a list of strings, got {v!r}") from None
        else:
            v = coerce(v, hints[key], key)
        args[key] = v
    return Requirement(**args)


# --- margins on one window (pure functions of sample times t and band margins b) ---------


def band_margin(x: np.ndarray, lo: float | None, hi: float | None) -> np.ndarray:
    """b = min(x - lo, hi - x) per sample; x is (n,) or (n, columns) -> min over columns."""
    x = np.asarray(x, dtype=np.float64)
    b = np.full(x.shape, np.inf)
    if lo is not None:
        b = np.minimum(b, x - lo)
    if hi is not None:
        b = np.minimum(b, hi - x)
    b = np.where(np.isnan(b), -np.inf, b)
    return b.min(axis=1) if b.ndim == 2 else b


def _range_min(b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """min(b[lo[i]:hi[i]]) for every i (hi > lo) with a sparse table: level k holds the
    minimum over [i, i + 2**k), so every range is the min of two overlapping blocks."""
    length = hi - lo
    k = np.frexp(length.astype(np.float64))[1] - 1          # floor(log2(length)), exact
    levels = [b]
    while (1 << len(levels)) <= length.max():
        prev, w = levels[-1], 1 << (len(levels) - 1)
        levels.append(np.minimum(prev[:-w], prev[w:]))
    out = np.empty(len(lo))
    for level in np.unique(k):
        m = k == level
        tab = levels[level]
        out[m] = np.minimum(tab[lo[m]], tab[hi[m] - (1 << level)])
    return out


def always_margin(b: np.ndarray) -> tuple[float, int, int | None]:
    """(margin, index of the minimum, index of the first violation or None)."""
    i = int(np.argmin(b))
    bad = np.flatnonzero(b < 0)
    return float(b[i]), i, (int(bad[0]) if len(bad) else None)


def held_margin(t: np.ndarray, b: np.ndarray, hold_s: float) -> np.ndarray:
    """min of b over [t_i, t_i + hold_s] for every start i, over the samples that exist."""
    if hold_s <= 0:
        return b
    hi = np.searchsorted(t, t + hold_s + TOL_S, side="right")
    return _range_min(b, np.arange(len(t)), hi)


def suffix_min(b: np.ndarray) -> np.ndarray:
    return np.minimum.accumulate(b[::-1])[::-1]


def best_start(t: np.ndarray, h: np.ndarray, a: float, within_s: float) -> tuple[float, int, int | None]:
    """Over the starts with t <= a + within_s (t already >= a): (max of h, its index, first
    index with h >= 0 or None); margin -inf if there is no start."""
    n = int(np.searchsorted(t, a + within_s + TOL_S, side="right"))
    if n == 0:
        return -math.inf, -1, None
    i = int(np.argmax(h[:n]))
    ok = np.flatnonzero(h[:n] >= 0)
    return float(h[i]), i, (int(ok[0]) if len(ok) else None)


# --- tables ---------------------------------------------------------------------------


class _Grouped:
    """A result table split by scenario once: rows sorted by (scenario, t_s), a slice per
    scenario, numeric columns converted on first use."""

    def __init__(self, df: pd.DataFrame):
        self.df = df
        self.empty = len(df) == 0 or "scenario" not in df.columns or "t_s" not in df.columns
        codes, names = (np.zeros(0, int), []) if self.empty else pd.factorize(df["scenario"])
        t = np.zeros(0) if self.empty else df["t_s"].to_numpy(dtype=np.float64)
        # results are written sorted; only a table that is not pays for a sort
        same = codes[1:] == codes[:-1]
        if np.all(np.diff(codes) >= 0) and np.all(np.diff(t)[same] >= 0):
            self.order = None
        else:
            self.order = np.lexsort((t, codes))
            codes = codes[self.order]
        bounds = np.searchsorted(codes, np.arange(len(names) + 1))
        self.rows = {n: slice(int(bounds[i]), int(bounds[i + 1])) for i, n in enumerate(names)}
        self._cols = {}
        self.t = np.zeros(0) if self.empty else self.column("t_s")

    def column(self, name: str, dtype=np.float64) -> np.ndarray:
        if name not in self._cols:
            v = self.df[name].to_numpy(dtype=dtype)
            self._cols[name] = v if self.order is None else v[self.order]
        return self._cols[name]

    def derived(self, name: str, make) -> np.ndarray:
        """A column computed from others (`make()`, in this table's row order), once."""
        if name not in self._cols:
            self._cols[name] = make()
        return self._cols[name]

    def of(self, scenario: str) -> slice:
        return self.rows.get(scenario, slice(0, 0))


def _spread_columns(cycles: pd.DataFrame) -> dict[str, list[str]]:
    """Derived cycle signal -> the per-cylinder columns it spreads over (those present)."""
    out = {"speed_cycle_rpm": ["t_s"]} if "t_s" in cycles.columns else {}
    for name in DERIVED_CYCLE_SIGNALS[:2]:
        base = name.replace("_spread", "")
        cols = [c for c in cycles.columns if re.fullmatch(re.escape(base) + r"_\d+", c)]
        if cols:
            out[name] = cols
    return out


class _Signals:
    """Signal lookup: timeseries columns, then cycles columns, then derived cycle signals."""

    def __init__(self, timeseries: pd.DataFrame, cycles: pd.DataFrame):
        self.ts, self.cy = _Grouped(timeseries), _Grouped(cycles)
        self.spreads = _spread_columns(cycles)
        # the codes' name columns (`ecs_mode_name`, categorical) are labels, not signals
        self.ts_names = [c for c in timeseries.columns
                         if c not in _KEY_COLUMNS and not isinstance(timeseries[c].dtype, pd.CategoricalDtype)]
        self.cy_names = [c for c in cycles.columns if c not in _KEY_COLUMNS]
        self.known = set(self.ts_names) | set(self.cy_names) | set(self.spreads)
        self._resolved = {}

    def resolve(self, pattern: str):
        """(table, columns) of the first table with a match, or (None, [])."""
        if pattern not in self._resolved:
            self._resolved[pattern] = self._resolve(pattern)
        return self._resolved[pattern]

    def _resolve(self, pattern: str):
        for table, names in ((self.ts, self.ts_names), (self.cy, self.cy_names), (self.cy, list(self.spreads))):
            cols = [c for c in names if fnmatchcase(c, pattern)]
            if cols:
                return table, cols
        return None, []

    def column(self, table: _Grouped, name: str) -> np.ndarray:
        if name in self.spreads and table is self.cy and name not in self.cy_names:
            if name == "speed_cycle_rpm":
                return table.derived(name, lambda: self._cycle_speed(table))

            def spread():
                m = np.column_stack([table.column(c) for c in self.spreads[name]])
                return m.max(axis=1) - m.min(axis=1)
            return table.derived(name, spread)
        try:
            return table.column(name)
        except (TypeError, ValueError) as e:
            raise ValueError(f"signal: column {name!r} is not numeric") from e


    @staticmethod
    def _cycle_speed(table: _Grouped) -> np.ndarray:
        """`revolution_speed` per scenario."""
        t = np.asarray(table.column("t_s"), float)
        cycle = np.asarray(table.column("cycle"), float) if "cycle" in table.df.columns else None
        out = np.full(t.shape, np.nan)
        for rows in table.rows.values():
            out[rows] = revolution_speed(t[rows], None if cycle is None else cycle[rows])
        return out


def revolution_speed(t_s, cycle=None) -> np.ndarray:
    """Mean speed of each revolution (rpm) from the times its cycle ended: revolutions
    counted by the cycle numbers over the time between rows, 60 (n_i - n_(i-1)) /
    (t_i - t_(i-1)), so a row that is missing cannot halve it (without `cycle`: one
    revolution a row). The first row takes the second's value (it has no start on record).
    The instantaneous speed_rpm swings with every firing; this is what a test means by "the
    speed" (what a tachometer averaging over a revolution shows)."""
    t = np.asarray(t_s, float)
    d = np.diff(t)
    if not d.size:
        return np.full(t.shape, np.nan)
    n = np.diff(np.asarray(cycle, float)) if cycle is not None else np.ones_like(d)
    v = np.where(d > 0, 60.0 * n / np.where(d > 0, d, 1.0), np.nan)
    return np.r_[v[0], v]


class _Events:
    """Events split by scenario, with cached masks for fnmatch patterns on code."""

    def __init__(self, events: pd.DataFrame):
        self.g = _Grouped(events)
        self.code, self.source, self.state = (self._strings(c) for c in ("code", "source", "state"))
        self.on = np.isin(self.state, _ON_STATES)
        self.codes = sorted(set(self.code.tolist()))
        self._masks = {}

    def _strings(self, name: str) -> np.ndarray:
        if self.g.empty or name not in self.g.df.columns:
            return np.full(len(self.g.t), "", dtype=object)
        v = self.g.column(name, dtype=object)
        return np.array(["" if x is None or x is pd.NA or (isinstance(x, float) and math.isnan(x)) else str(x)
                         for x in v], dtype=object)

    def matching(self, pattern: str) -> np.ndarray:
        """Mask of events whose code matches `pattern` and whose state is "on" or ""."""
        if pattern not in self._masks:
            hit = [c for c in self.codes if fnmatchcase(c, pattern)]
            self._masks[pattern] = np.isin(self.code, hit) & self.on
        return self._masks[pattern]

    def anchor_mask(self, after: str) -> np.ndarray | None:
        what, arg = _parse_after(after)
        if what == "start":
            return None
        key = "@" + after
        if key not in self._masks:
            if what == "event":
                self._masks[key] = self.matching(arg)
            else:
                m = (self.source == "scenario") & (self.state == "on")
                self._masks[key] = m & (self.code == arg) if what == "fault_class" else m
        return self._masks[key]

    def first(self, scenario: str, mask: np.ndarray, t_from: float = -math.inf):
        """Index (into the sorted table) of the first masked event at or after t_from."""
        s = self.g.of(scenario)
        idx = np.flatnonzero(mask[s] & (self.g.t[s] >= t_from - TOL_S))
        return s.start + int(idx[0]) if len(idx) else None


def _anchor_missing(after: str) -> str:
    what, arg = _parse_after(after)
    if what == "fault":
        return "no fault in this scenario (after = 'fault')"
    if what == "fault_class":
        return f"no {arg} fault in this scenario (after = {after!r})"
    return f"no event matching {arg!r} in this scenario (after = {after!r})"


def _band_text(r: Requirement) -> str:
    lo = "(-inf" if r.min is None else f"[{_g(r.min)}"
    hi = "inf)" if r.max is None else f"{_g(r.max)}]"
    return f"{lo}, {hi}"


# --- judging ---------------------------------------------------------------------------


def _judge_signal(r: Requirement, sig: _Signals, scenario: str, a: float, e: float):
    """(verdict, margin, t_s, message) of a signal kind on one scenario's window [a, e]."""
    table, cols = sig.resolve(r.signal)
    if table is None:
        return "error", math.nan, math.nan, f"signal: unknown signal {r.signal!r} (known: {_known(sig.known, r.signal)})"
    s = table.of(scenario)
    t_all = table.t[s]
    i0 = int(np.searchsorted(t_all, a - TOL_S, side="left"))
    i1 = int(np.searchsorted(t_all, e + TOL_S, side="right"))
    if i1 <= i0:
        return "skipped", math.nan, math.nan, f"no samples of {r.signal} in [{_num(a)}, {_num(e)}] s"
    t = t_all[i0:i1]
    x = np.column_stack([sig.column(table, c)[s][i0:i1] for c in cols])
    b = band_margin(x, r.min, r.max)
    u, band = r.unit(), _band_text(r)
    unit = f" {u}" if u else ""
    if r.kind == "always":
        m, iw, ib = always_margin(b)
        msg = f"{r.signal} min margin {_num(m)}{unit} at {_num(t[iw])} s"
        if ib is None:
            return "pass", m, float(t[iw]), msg
        return "fail", m, float(t[ib]), msg + f" (first outside {band} at {_num(t[ib])} s)"
    h = held_margin(t, b, r.hold_s) if r.kind == "eventually" else suffix_min(b)
    m, ibest, iok = best_start(t, h, a, r.within_s)
    if ibest < 0:
        return "skipped", math.nan, math.nan, f"no samples of {r.signal} in [{_num(a)}, {_num(a + r.within_s)}] s"
    held = f" (held {_g(r.hold_s)} s)" if r.kind == "eventually" and r.hold_s > 0 else ""
    if r.kind == "eventually":
        if iok is not None:
            return "pass", m, float(t[iok]), f"{r.signal} in {band}{held} from {_num(t[iok])} s, margin {_num(m)}{unit}"
        return "fail", m, float(t[ibest]), (f"{r.signal} not in {band}{held} within {_g(r.within_s)} s of "
                                            f"{_num(a)} s: best margin {_num(m)}{unit} at {_num(t[ibest])} s")
    if iok is not None:
        return "pass", m, float(t[iok]), (f"{r.signal} back in {band} from {_num(t[iok])} s to {_num(t[-1])} s, "
                                          f"margin {_num(m)}{unit}")
    return "fail", m, float(t[ibest]), (f"{r.signal} did not recover into {band} within {_g(r.within_s)} s of "
                                        f"{_num(a)} s: best margin {_num(m)}{unit} from {_num(t[ibest])} s")


def _judge_event(r: Requirement, ev: _Events, scenario: str, a: float, e: float):
    """(verdict, margin, t_s, message) of an event kind; e is the window end (never) or
    the scenario's end (event_within)."""
    mask = ev.matching(r.event)
    if r.kind == "never":
        s = ev.g.of(scenario)
        t = ev.g.t[s]
        hit = np.flatnonzero(mask[s] & (t >= a - TOL_S) & (t <= e + TOL_S))
        if not len(hit):
            return "pass", math.inf, math.nan, f"no {r.event} in [{_num(a)}, {_num(e)}] s"
        i = s.start + int(hit[0])
        return "fail", -math.inf, float(ev.g.t[i]), (f"{ev.code[i]} ({ev.source[i]}) at {_num(ev.g.t[i])} s"
                                                      f" ({len(hit)} in [{_num(a)}, {_num(e)}] s)")
    i = ev.first(scenario, mask, a)
    if i is not None and ev.g.t[i] > e + TOL_S:
        i = None
    if i is None:
        return "fail", -math.inf, math.nan, f"{r.event} not raised within {_g(r.within_s)} s of {_num(a)} s"
    t_ev = float(ev.g.t[i])
    margin = r.within_s - (t_ev - a)
    msg = f"{ev.code[i]} at {_num(t_ev)} s, {_num(t_ev - a)} s after {_num(a)} s (limit {_g(r.within_s)} s)"
    if margin >= 0:
        return "pass", margin, t_ev, msg
    return "fail", margin, t_ev, msg + f", {_num(-margin)} s late"


def _scenario_info(scenarios: pd.DataFrame):
    n = len(scenarios)
    col = lambda c, default: scenarios[c].tolist() if c in scenarios.columns else [default] * n
    return zip(col("scenario", ""), col("tags", ""), col("status", "ok"), col("duration_s", math.inf),
               col("failed_t_s", math.nan), col("failed_stage", ""), col("failed_detail", ""))


def _failure_message(status, t, stage, detail) -> str:
    at = f" at {_num(float(t))} s" if t is not None and not pd.isna(t) else ""
    parts = [str(p) for p in (stage, detail) if isinstance(p, str) and p]
    return f"scenario {status}{at}" + (": " + ": ".join(parts) if parts else "")


def judge(requirements, scenarios: pd.DataFrame, timeseries: pd.DataFrame, cycles: pd.DataFrame,
          events: pd.DataFrame) -> pd.DataFrame:
    """One row per (selected scenario, requirement), scenarios in table order then
    requirements in the given order; columns COLUMNS. `requirements` are Requirements (or
    TOML tables). A requirement whose signal is in no table gives "error" rows."""
    reqs = [r if isinstance(r, Requirement) else parse_requirement(r) for r in requirements]
    seen = set()
    for r in reqs:
        if r.name in seen:
            raise ValueError(f"name: duplicate requirement {r.name!r}")
        seen.add(r.name)
    sig, ev = _Signals(timeseries, cycles), _Events(events)
    rows = []
    for name, tags, status, duration, failed_t, stage, detail in _scenario_info(scenarios):
        end = float(duration) if duration is not None and not pd.isna(duration) else math.inf
        failed = isinstance(status, str) and status in ("failed", "error")
        for r in reqs:
            if not r.selects(name, tags):
                continue
            what = r.signal if r.kind in SIGNAL_KINDS else r.event
            if failed:
                t_fail = float(failed_t) if failed_t is not None and not pd.isna(failed_t) else math.nan
                out = ("error", math.nan, t_fail, _failure_message(status, failed_t, stage, detail))
            else:
                out = _judge_one(r, sig, ev, name, end)
                if r.known_failure(name):
                    out = _expected_failure(r, *out)
            rows.append((name, r.name, r.kind, what, out[0], out[1], r.unit(), out[2], out[3]))
    df = pd.DataFrame(rows, columns=list(COLUMNS))
    return df.astype({"margin": np.float64, "t_s": np.float64})


def _expected_failure(r: Requirement, verdict, margin, t, message):
    """A verdict where the requirement is known to fail: fail -> xfail, pass -> xpass."""
    if verdict == "fail":
        return "xfail", margin, t, f"known failure ({r.xfail_reason}): {message}"
    if verdict == "pass":
        return "xpass", margin, t, (f"passed where a failure is known ({r.xfail_reason}): remove the "
                                    f"scenario from the requirement's xfail; {message}")
    return verdict, margin, t, message


def _judge_one(r: Requirement, sig: _Signals, ev: _Events, scenario: str, end: float):
    mask = ev.anchor_mask(r.after)
    if mask is None:
        anchor = 0.0
    else:
        i = ev.first(scenario, mask)
        if i is None:
            return "skipped", math.nan, math.nan, _anchor_missing(r.after)
        anchor = float(ev.g.t[i])
    a = anchor + r.from_s
    # events past the scenario's end (a fault scheduled after it) never happened
    e = min(anchor + r.to_s, end) if r.to_s is not None and r.kind != "event_within" else end
    try:
        if r.kind in SIGNAL_KINDS:
            return _judge_signal(r, sig, scenario, a, e)
        return _judge_event(r, ev, scenario, a, e)
    except ValueError as exc:
        return "error", math.nan, math.nan, str(exc)
