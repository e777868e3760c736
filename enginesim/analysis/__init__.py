"""Tables derived from results for plots, notebooks and the HTML report: pure functions,
pandas in and pandas out (no JAX, no matplotlib).

- `tables(results)`: the result tables of a results directory, a path, `es.open_results`
  or `es.simulate` output, with `verdicts` (empty when the results were never judged).
- `parameters(results)`: per scenario its definition flattened to the campaign's sweep
  paths (`initial.crank_deg`, `faults[0].ccm`, `load.scale`, `commands[0].speed_setpoint_rpm`,
  `engine`, ...), so a sweep axis is a column; `sweep_axes` names those that vary.
- `series(tables, scenario, signal)`: a signal of one scenario over time, for timeseries and
  cycle columns and the derived `speed_cycle_rpm`, `pmax_spread_bar`, `imep_spread_bar`;
  `code_names(tables, signal)`: the names of an integer-coded one's codes (`ecs_mode`).
- `scenario_verdicts`, `worst_scenarios`: one verdict per scenario, the worst ones first.
- `start_metrics`, `dropout_metrics`: what a start sweep and a CCM dropout sweep are judged
  by (time to setpoint and overshoot; speed drop and rail dip).
- `scale_times`: a campaign file with every time scaled, to run it small (notebook tests).
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

import numpy as np
import pandas as pd

from ..testbench.requirements import DERIVED_CYCLE_SIGNALS, revolution_speed

VERDICT_COLUMNS = ("scenario", "requirement", "kind", "signal", "verdict", "margin", "unit", "t_s", "message")
# worst first: a scenario's verdict is the worst of its requirements' (and "error" if it
# failed); an unexpected pass (xpass) fails a campaign as a failure does, a known failure
# (xfail) ranks below them and above a requirement not judged (skipped)
VERDICT_RANK = {"error": 0, "fail": 1, "xpass": 2, "xfail": 3, "skipped": 4, "pass": 5}
DERIVED = ("speed_cycle_rpm",) + tuple(d for d in DERIVED_CYCLE_SIGNALS if d != "speed_cycle_rpm")  # shown in this order
_KEYS = {"scenario", "t_s", "cycle"}


class AnalysisError(ValueError):
    """Bad input to a plot or a derived table (an unknown scenario, signal, requirement or
    sweep axis; not a results directory): one line naming it."""


@dataclass(frozen=True)
class Tables:
    """The tables of one run, read once. `path` is the results directory (None for results
    still in memory)."""
    scenarios: pd.DataFrame
    timeseries: pd.DataFrame
    cycles: pd.DataFrame
    events: pd.DataFrame
    crank: pd.DataFrame
    verdicts: pd.DataFrame
    manifest: dict
    path: Path | None = None
    definitions: tuple = ()     # the runs' es.Scenario objects where known, else ()
    cache: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)   # derived tables

    @property
    def names(self) -> list[str]:
        return list(self.scenarios.scenario)

    def scenario_names(self, patterns=None) -> list[str]:
        """Scenarios matching any of the fnmatch patterns (all when None), in run order;
        AnalysisError naming a pattern that matches none."""
        return match_scenarios(self.names, patterns)

    def signals(self) -> list[str]:
        """Every signal `series` knows: timeseries columns, cycle columns, derived ones."""
        ts = [c for c in self.timeseries.columns if c not in _KEYS]
        cy = [c for c in self.cycles.columns if c not in _KEYS]
        return ts + cy + [d for d in DERIVED if _derived_sources(self.cycles, d)]


def match_scenarios(names, patterns=None) -> list[str]:
    """The names matching any of the fnmatch patterns (all when None), in the order of
    `names`; AnalysisError naming a pattern that matches none."""
    names = list(names)
    if patterns is None:
        return names
    if isinstance(patterns, str):
        patterns = [patterns]
    out = set()
    for p in patterns:
        hit = [n for n in names if fnmatchcase(n, p)]
        if not hit:
            raise AnalysisError(f"scenario: no scenario matches {p!r} (known: {_some(names)})")
        out.update(hit)
    return [n for n in names if n in out]


def _some(names, n=8) -> str:
    names = list(names)
    return ", ".join(names[:n]) + (f", ... ({len(names)} in all)" if len(names) > n else "")


def tables(results) -> Tables:
    """Tables of `results`: a `Tables` (returned as is), a path to a results directory, or
    an `es.open_results` / `es.simulate` object."""
    if isinstance(results, Tables):
        return results
    from ..sim.resultfiles import read_parquet
    from ..sim.results import open_results
    if isinstance(results, (str, Path)):
        p = Path(results)
        if not (p / "manifest.json").is_file():
            raise AnalysisError(f"{p}: not a results directory (no manifest.json)")
        results = open_results(p)
    path = getattr(results, "path", None)
    v = path / "verdicts.parquet" if path is not None else None
    verdicts = read_parquet(v) if v is not None and v.is_file() else pd.DataFrame(columns=list(VERDICT_COLUMNS))
    batch = getattr(results, "batch", None)
    return Tables(scenarios=results.scenarios(), timeseries=results.timeseries(), cycles=results.cycles(),
                  events=results.events(), crank=results.crank(), verdicts=verdicts, manifest=results.manifest(),
                  path=path, definitions=tuple(batch.scenarios) if batch is not None else ())


# ------------------------------------------------------------------------------ sweep parameters

def _flatten(value, prefix: str, out: dict) -> None:
    if dataclasses.is_dataclass(value):
        if prefix.startswith("faults["):
            out[f"{prefix}.kind"] = type(value).__name__
        for f in dataclasses.fields(value):
            _flatten(getattr(value, f.name), f"{prefix}.{f.name}" if prefix else f.name, out)
    elif prefix in ("commands", "faults") and isinstance(value, (tuple, list)):
        for i, v in enumerate(value):
            _flatten(v, f"{prefix}[{i}]", out)
    elif isinstance(value, dict):       # a fault as stored in scenarios.parquet (JSON)
        for k, v in value.items():
            _flatten(v, f"{prefix}.{k}", out)
    else:
        # tuples (tags, per-cylinder offsets) as text: a column of scalars groups and sorts
        out[prefix] = ",".join(map(str, value)) if isinstance(value, (tuple, list)) else value


def campaign_of(results):
    """The campaign stored with a results directory (its campaign.toml, parsed), or None
    (results of `es.simulate`, or a campaign whose engine file has moved)."""
    t = tables(results)
    if t.path is None or not (t.path / "campaign.toml").is_file():
        return None
    from ..testbench.campaign import CampaignError, parse_campaign
    from ..spec import EngineFileError
    src = t.path / "campaign.toml"
    try:
        return parse_campaign(src.read_text(), source=str(src), base=Path(t.manifest.get("campaign_file", src)).parent)
    except (CampaignError, EngineFileError, OSError):
        return None


def _definitions(t: Tables) -> list:
    """The runs' scenario objects: in memory, or parsed from the stored campaign.toml."""
    if t.definitions:
        return list(t.definitions)
    c = campaign_of(t)
    return [] if c is None else [(e.scenario, e.engine) for e in c.entries]


def parameters(results) -> pd.DataFrame:
    """One row per scenario (run order): `scenario`, `status`, `engine` and the scenario's
    definition flattened to the campaign's sweep paths (`duration_s`, `initial.crank_deg`,
    `initial.speed_rpm`, `load.scale`, `seed`, `commands[0].speed_setpoint_rpm`,
    `faults[0].kind`, `faults[0].ccm`, `faults[0].t_on_s`, ...). Without the definitions
    (results written by `es.simulate` and moved), the scenario table's columns with the
    faults JSON flattened the same way."""
    t = tables(results)
    if "parameters" not in t.cache:     # parsing a large campaign file takes a second
        t.cache["parameters"] = _parameters(t)
    return t.cache["parameters"].copy()


def _parameters(t: Tables) -> pd.DataFrame:
    sc = t.scenarios
    defs = _definitions(t)
    rows = []
    if defs:
        by_name = {}
        for d in defs:
            s, engine = d if isinstance(d, tuple) else (d, None)
            row = {}
            _flatten(s, "", row)
            row.pop("name", None)
            if engine is not None:
                row["engine"] = Path(engine).stem if engine.endswith(".toml") else engine
            by_name[s.name] = row
        rows = [by_name.get(n, {}) for n in sc.scenario]
    else:
        named = {"duration_s": "duration_s", "crank_deg": "initial.crank_deg", "speed_rpm": "initial.speed_rpm",
                 "seed": "seed", "tags": "tags"}
        for r in sc.itertuples(index=False):
            row = {path: getattr(r, col) for col, path in named.items() if hasattr(r, col)}
            for i, f in enumerate(json.loads(getattr(r, "faults", "[]") or "[]")):
                _flatten(f, f"faults[{i}]", row)
            rows.append(row)
    p = pd.DataFrame(rows, index=sc.index)
    p = p.drop(columns=[c for c in p.columns if p[c].isna().all()])     # fields no scenario sets
    for c in p.columns:     # integers (a CCM, a seed) stay integers where other scenarios lack the key
        v = [r[c] for r in rows if r.get(c) is not None]
        if v and all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in v):
            p[c] = p[c].astype("Int64")
    base = {"scenario": sc.scenario, "status": sc.status}
    if "engine" in sc.columns:
        base["engine"] = sc.engine
    elif "engine" not in p.columns:
        base["engine"] = t.manifest.get("engine")
    return pd.concat([pd.DataFrame(base), p.drop(columns=[c for c in base if c in p.columns])],
                     axis=1).reset_index(drop=True)


def sweep_axes(params: pd.DataFrame) -> list[str]:
    """The parameter columns that vary between scenarios (candidate sweep axes)."""
    skip = {"scenario", "status", "tags"}
    return [c for c in params.columns if c not in skip and params[c].astype(str).nunique() > 1]


# ------------------------------------------------------------------------------ signals

def _derived_sources(cycles: pd.DataFrame, name: str) -> list[str]:
    if name == "speed_cycle_rpm":
        return ["t_s"] if "t_s" in cycles.columns else []
    base = name.replace("_spread", "")
    return [c for c in cycles.columns if re.fullmatch(re.escape(base) + r"_\d+", c)]


def code_names(results, signal: str) -> dict:
    """{code: name} of an integer-coded timeseries signal (`ecs_mode`, `fuel_mode`) as its
    `<signal>_name` column pairs them in these results; {} for any other signal (or a
    controller that names no codes)."""
    from ..sim.schema import NAME_SUFFIX
    ts = tables(results).timeseries
    if signal + NAME_SUFFIX not in ts.columns or not len(ts):
        return {}
    pairs = ts[[signal, signal + NAME_SUFFIX]].drop_duplicates()
    return {int(c): str(n) for c, n in sorted(zip(pairs[signal], pairs[signal + NAME_SUFFIX]))}


def series(results, scenario: str, signal: str) -> pd.DataFrame:
    """`t_s` and the signal's columns for one scenario: a timeseries column, a cycle column
    (per revolution), a derived per-revolution signal, or a `*` pattern over the columns of
    one table (`p_cyl_bar_*`, `pmax_bar_*`). AnalysisError for an unknown signal."""
    t = tables(results)
    for table in (t.timeseries, t.cycles):
        cols = [c for c in table.columns if c not in _KEYS and fnmatchcase(c, signal)]
        if cols:
            rows = table[table.scenario == scenario]
            return rows[["t_s"] + cols].reset_index(drop=True)
    src = _derived_sources(t.cycles, signal) if signal in DERIVED else []
    if src:
        rows = t.cycles[t.cycles.scenario == scenario]
        if signal == "speed_cycle_rpm":
            v = revolution_speed(rows.t_s.to_numpy(), rows.cycle.to_numpy() if "cycle" in rows else None)
        else:
            m = rows[src].to_numpy(float)
            v = m.max(axis=1) - m.min(axis=1) if len(m) else np.zeros(0)
        return pd.DataFrame({"t_s": rows.t_s.to_numpy(float), signal: v})
    raise AnalysisError(f"signal: unknown signal {signal!r} (known: {_some(t.signals(), 12)})")


# ------------------------------------------------------------------------------ verdicts

def scenario_verdicts(results) -> pd.Series:
    """Per scenario (run order) the worst verdict of its requirements: error (also when the
    simulation failed), fail, xpass, xfail, skipped, pass; "none" where it has no verdict."""
    t = tables(results)
    v = t.verdicts
    rank = v.verdict.map(VERDICT_RANK).groupby(v.scenario).min() if len(v) else pd.Series(dtype=float)
    inverse = {r: k for k, r in VERDICT_RANK.items()}
    out = pd.Series([inverse.get(rank.get(n), "none") if n in rank.index else "none" for n in t.names],
                    index=t.names, name="verdict")
    out[list(t.scenarios.scenario[t.scenarios.status != "ok"])] = "error"
    return out


def worst_scenarios(results, n: int = 5) -> pd.DataFrame:
    """The n scenarios closest to (or furthest past) violating a requirement: errors, then
    failures, then the rest, each ranked by its lowest relative margin, the margin over the
    largest finite |margin| of that requirement in the run (so requirements in rpm, bar and
    s compare, and a requirement every scenario meets by the same margin ranks none first).
    One row per scenario: scenario, verdict, requirement, signal, margin, relative_margin,
    unit, t_s, message."""
    t = tables(results)
    cols = ["scenario", "verdict", "requirement", "signal", "margin", "relative_margin", "unit", "t_s", "message"]
    v = t.verdicts.copy()
    if not len(v):
        return pd.DataFrame(columns=cols)
    m = v.margin.astype(float)
    scale = m.where(np.isfinite(m)).abs().groupby(v.requirement).transform("max")
    v["relative_margin"] = np.where(np.isfinite(m), m / scale.where(scale > 0, 1.0), np.sign(m))
    v["rank"] = v.verdict.map(VERDICT_RANK)
    v = v.sort_values(["rank", "relative_margin"], kind="stable", na_position="first").drop_duplicates("scenario")
    return v[cols].head(n).reset_index(drop=True)


# ------------------------------------------------------------------------------ sweep metrics

def revolution_mean(t_s: np.ndarray, speed_rpm: np.ndarray, rpm: float) -> np.ndarray:
    """Trailing mean of the crank speed over one revolution at `rpm` (60/rpm seconds), at
    every sample: the speed a tachometer shows, without the firing ripple of the
    instantaneous `speed_rpm`. Needs no complete revolution on record (the per-revolution
    `speed_cycle_rpm` does), so it works on short runs too."""
    t, v = np.asarray(t_s, float), np.asarray(speed_rpm, float)
    if not len(t) or not rpm > 0:
        return np.full(len(t), np.nan)
    c = np.r_[0.0, np.cumsum(v)]
    lo = np.searchsorted(t, t - 60.0 / rpm, side="right")
    i = np.arange(len(t))
    return (c[i + 1] - c[lo]) / (i + 1 - lo)


def start_metrics(results, band_rpm: float = 1.0, setpoint_rpm: float | None = None) -> pd.DataFrame:
    """Per scenario with a start command: `setpoint_rpm` (its first speed setpoint, unless
    given), `t_first_injection_s` (first inj_ms_1 above 0.5 ms), `t_setpoint_s` (first time
    the crank speed reaches the setpoint), `peak_rpm` (highest crank speed, with its firing
    ripple), `overshoot_rpm` and `overshoot_pct` (highest one-revolution mean speed above
    the setpoint, `revolution_mean`) and `t_settled_s` (from when that mean stays within
    +-band of the setpoint to the end; NaN if it is outside at the end)."""
    t = tables(results)
    p = parameters(t)
    starts = [c for c in p.columns if re.fullmatch(r"commands\[\d+\]\.start", c)]
    rows = []
    for _, r in p.iterrows():
        if not any(r.get(c) is True for c in starts):
            continue
        sp = setpoint_rpm if setpoint_rpm is not None else _first_setpoint(r)
        ts = t.timeseries[t.timeseries.scenario == r.scenario]
        tt, v = ts.t_s.to_numpy(float), ts.speed_rpm.to_numpy(float)
        mean = revolution_mean(tt, v, sp)
        inj = ts.inj_ms_1.to_numpy(float) if "inj_ms_1" in ts else np.zeros(len(tt))
        outside = np.flatnonzero(np.abs(mean - sp) > band_rpm)
        settled = (math.nan if not len(tt) or (len(outside) and outside[-1] == len(tt) - 1)
                   else float(tt[outside[-1] + 1]) if len(outside) else float(tt[0]))
        peak = float(np.max(mean)) if len(mean) else math.nan
        rows.append({"scenario": r.scenario, "setpoint_rpm": sp, "t_first_injection_s": _first(tt, inj > 0.5),
                     "t_setpoint_s": _first(tt, v >= sp), "peak_rpm": float(v.max()) if len(v) else math.nan,
                     "overshoot_rpm": peak - sp, "overshoot_pct": 100.0 * (peak - sp) / sp, "t_settled_s": settled})
    return pd.DataFrame(rows, columns=["scenario", "setpoint_rpm", "t_first_injection_s", "t_setpoint_s", "peak_rpm",
                                       "overshoot_rpm", "overshoot_pct", "t_settled_s"])


def _first_setpoint(row) -> float:
    for i in range(64):
        k = f"commands[{i}].speed_setpoint_rpm"
        if k not in row:
            break
        if row[k] is not None and not pd.isna(row[k]):
            return float(row[k])
    return math.nan


def _first(t: np.ndarray, mask: np.ndarray) -> float:
    i = np.flatnonzero(mask)
    return float(t[i[0]]) if len(i) else math.nan


def dropout_metrics(results, kind: str = "CCMDropout", before_s: float = 2.0, band_rpm: float = 1.0) -> pd.DataFrame:
    """Per scenario whose first fault is of `kind` (default a CCM dropout): `module` (its
    ccm, if any), `speed_rpm` (initial), `engine`, `t_on_s`/`t_off_s`, the mean crank speed,
    rail pressure and fuel command over `before_s` before the fault (`speed_before_rpm`,
    `rail_before_bar`, `fuel_before_pct`), the lowest one-revolution mean speed and rail
    pressure from its onset to one revolution after its end (`speed_min_rpm`,
    `rail_min_bar`), the drops (`speed_drop_rpm`, `rail_dip_bar`) and the mean fuel command
    while it is on (`fuel_during_pct`); `recovery_s`: from the onset until the
    one-revolution mean speed is back within +-band of the speed before and stays there
    while the fault lasts (NaN if it does not)."""
    t = tables(results)
    p = parameters(t)
    if "faults[0].kind" not in p.columns:
        return pd.DataFrame(columns=_DROPOUT)
    rows = []
    for _, r in p[p["faults[0].kind"] == kind].iterrows():
        end = float(r.duration_s)
        on, off = float(r["faults[0].t_on_s"]), r.get("faults[0].t_off_s")
        off = end if off is None or pd.isna(off) or not np.isfinite(float(off)) else min(float(off), end)
        ts = t.timeseries[t.timeseries.scenario == r.scenario]
        tt, v, rail = (ts[c].to_numpy(float) for c in ("t_s", "speed_rpm", "rail_p_bar"))
        fuel = ts.fuel_cmd_pct.to_numpy(float) if "fuel_cmd_pct" in ts else np.full(len(tt), np.nan)
        pre = (tt >= on - before_s) & (tt < on)
        before = _mean(v[pre])
        rev_s = 60.0 / before if before > 0 else 0.0
        felt = (tt >= on) & (tt <= off + rev_s)     # the revolution after t_off still felt the fault
        mean = revolution_mean(tt, v, before) if before > 0 else np.full(len(tt), np.nan)
        during = np.flatnonzero((tt >= on) & (tt <= off))
        away = during[np.abs(mean[during] - before) > band_rpm] if len(during) else during
        recovery = (math.nan if not len(during) or (len(away) and away[-1] == during[-1])
                    else float(tt[away[-1] + 1]) - on if len(away) else 0.0)
        row = {"scenario": r.scenario, "module": r.get("faults[0].ccm"), "speed_rpm": r.get("initial.speed_rpm"),
               "engine": r.get("engine"), "t_on_s": on, "t_off_s": off, "speed_before_rpm": before,
               "speed_min_rpm": _min(mean[felt]), "recovery_s": recovery,
               "rail_before_bar": _mean(rail[pre]), "rail_min_bar": _min(rail[felt]),
               "fuel_before_pct": _mean(fuel[pre]), "fuel_during_pct": _mean(fuel[(tt >= on) & (tt <= off)])}
        row["speed_drop_rpm"] = row["speed_before_rpm"] - row["speed_min_rpm"]
        row["rail_dip_bar"] = row["rail_before_bar"] - row["rail_min_bar"]
        rows.append(row)
    return pd.DataFrame(rows, columns=_DROPOUT)


_DROPOUT = ["scenario", "module", "speed_rpm", "engine", "t_on_s", "t_off_s", "speed_before_rpm", "speed_min_rpm",
            "speed_drop_rpm", "recovery_s", "rail_before_bar", "rail_min_bar", "rail_dip_bar", "fuel_before_pct",
            "fuel_during_pct"]


def _mean(x) -> float:
    return float(np.mean(x)) if len(x) else math.nan


def _min(x) -> float:
    return float(np.min(x)) if len(x) else math.nan


# ------------------------------------------------------------------------------ quick runs

_TIME_KEY = re.compile(r"\b(duration_s|t_s|t_on_s|t_off_s|within_s|from_s|to_s|hold_s)(\s*=\s*)"
                       r"(-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)")


def scale_times(text: str, factor: float) -> str:
    """A campaign file's text with every scenario and requirement time (`duration_s`,
    `t_s`, `t_on_s`, `t_off_s`, `within_s`, `from_s`, `to_s`, `hold_s`) multiplied by
    `factor`; the plant step, ECS period and record rate stay. The physics does not scale,
    so the verdicts of a shortened run mean nothing: it is for running a notebook or a
    report end to end in seconds."""
    if not factor > 0:
        raise AnalysisError(f"scale_times: factor must be positive, got {factor!r}")
    return _TIME_KEY.sub(lambda m: f"{m[1]}{m[2]}{float(m[3]) * factor:.6g}", text)
