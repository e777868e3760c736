"""Plots of results (matplotlib). Every function takes results (a results directory's path,
`es.open_results`, `es.simulate` output or an `analysis.Tables`) and, where it says so, a
DataFrame instead, and returns a `matplotlib.figure.Figure`.

Figures are built with the object API (`Figure()`, not `pyplot`): they never open a window
nor need a GUI backend, nothing has to be closed, and saving one renders with Agg. In a
notebook, `%matplotlib inline` shows a returned figure as the cell's value; elsewhere
`save(fig, "x.png")`.

- `traces`: time traces of one or more signals for many scenarios, coloured by a sweep
  parameter, the verdict, or a mapping.
- `pmax_per_revolution`: per-cylinder firing pressure per revolution (paper figs 10, 12).
- `p_phi`, `p_v`: cylinder pressure over crank angle and over volume, from the
  crank-angle resolved records of an `es.Window`.
- `margin_heatmap`, `metric_heatmap`: a requirement's margin, or any per-scenario metric,
  over two sweep axes; `metric_vs`: metrics against one sweep axis, a line per group.
- `margin_distribution`: the margins of each requirement, passes and failures.
- `event_timeline`: faults, alarms, commands and modes per scenario over time.
"""
from __future__ import annotations

import base64
import io
import math
from fnmatch import fnmatchcase

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from .. import analysis
from . import AnalysisError, Tables
from ..units import unit_of

VERDICT_COLORS = {"pass": "tab:green", "fail": "tab:red", "error": "black", "skipped": "tab:gray",
                  "xfail": "tab:orange", "xpass": "tab:purple", "none": "tab:blue"}
_MAX_LEGEND = 12


def _tables(data) -> Tables:
    """Tables of `data`; a DataFrame is taken as a timeseries table (scenario, t_s, ...)."""
    if isinstance(data, pd.DataFrame):
        if "scenario" not in data.columns or "t_s" not in data.columns:
            raise AnalysisError("expected a table with scenario and t_s columns")
        names = list(dict.fromkeys(data.scenario))
        empty = pd.DataFrame(columns=["scenario", "t_s"])
        return Tables(scenarios=pd.DataFrame({"scenario": names, "status": "ok"}), timeseries=data, cycles=empty,
                      events=pd.DataFrame(columns=["scenario", "t_s", "source", "code", "state", "detail"]),
                      crank=empty, verdicts=pd.DataFrame(columns=list(analysis.VERDICT_COLUMNS)), manifest={})
    return analysis.tables(data)


def save(fig: Figure, path, dpi: int = 100) -> None:
    """Write the figure (PNG, or the format of the file name's suffix)."""
    fig.savefig(path, dpi=dpi)


def png_base64(fig: Figure, dpi: int = 80) -> str:
    """The figure as a base64 PNG (for an inline <img src="data:image/png;base64,...">)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _label(signal: str) -> str:
    unit = unit_of(signal)
    return f"{signal} ({unit})" if unit else signal


# ------------------------------------------------------------------------------ colours

def _colors(t: Tables, names, color_by):
    """(colour per scenario, legend handles or None, (norm, cmap, label) for a colorbar or
    None). color_by: None, "verdict", a parameter column, or {scenario: value}."""
    if color_by is None:
        cyc = [f"C{i % 10}" for i in range(len(names))]
        legend = [Line2D([], [], color=c, label=n) for c, n in zip(cyc, names)] if len(names) <= _MAX_LEGEND else None
        return dict(zip(names, cyc)), legend, None
    if isinstance(color_by, str) and color_by == "verdict":
        v = analysis.scenario_verdicts(t)
        cols = {n: VERDICT_COLORS[v.get(n, "none")] for n in names}
        present = list(dict.fromkeys(v.get(n, "none") for n in names))
        return cols, [Line2D([], [], color=VERDICT_COLORS[k], label=k) for k in present], None
    if isinstance(color_by, dict):
        values, label = {n: color_by.get(n) for n in names}, "value"
    else:
        p = analysis.parameters(t)
        if color_by not in p.columns:
            raise AnalysisError(f"color_by: unknown parameter {color_by!r} (known: verdict, "
                                f"{', '.join(analysis.sweep_axes(p) or list(p.columns))})")
        values, label = dict(zip(p.scenario, p[color_by])), color_by
    vals = [values[n] for n in names]
    numeric = all(isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
                  and not pd.isna(x) for x in vals)
    # a few integers (CCM modules, cylinders, seeds) read better as a legend than a colour bar
    few_ints = all(isinstance(x, (int, np.integer)) for x in vals) and len(set(vals)) <= 10
    if numeric and not few_ints:
        cmap = colormaps["viridis"]
        lo, hi = float(min(vals)), float(max(vals))
        norm = Normalize(lo, hi if hi > lo else lo + 1.0)
        return {n: cmap(norm(float(v))) for n, v in zip(names, vals)}, None, (norm, cmap, label)
    cats = list(dict.fromkeys(str(x) for x in vals))
    cc = {c: f"C{i % 10}" for i, c in enumerate(cats)}
    return ({n: cc[str(v)] for n, v in zip(names, vals)},
            [Line2D([], [], color=cc[c], label=f"{label} = {c}") for c in cats], None)


# ------------------------------------------------------------------------------ time traces

def traces(data, signals, *, scenarios=None, color_by=None, t_range=None, bands=None, title=None) -> Figure:
    """Overlaid time traces: one axes per signal (stacked, shared time axis), one line per
    scenario on each. `data`: results, or a timeseries DataFrame. `signals`: a name or a
    list (timeseries columns, cycle columns per revolution, `speed_cycle_rpm`,
    `pmax_spread_bar`); a `*` pattern (`p_cyl_bar_*`) draws every match, one line per
    scenario and column. `scenarios`: fnmatch patterns (default all). `color_by`: None (one
    colour per scenario), "verdict" (worst verdict of each scenario), a sweep parameter
    (`initial.crank_deg`, `faults[0].ccm`, ...: a colour bar or a legend) or a
    {scenario: value} mapping. `bands`: {signal: (min, max)} shaded (a requirement's band).
    An integer-coded signal (`ecs_mode`, `fuel_mode`) has its codes' names as y tick labels.
    Lines carry the scenario name as gid."""
    t = _tables(data)
    signals = [signals] if isinstance(signals, str) else list(signals)
    if not signals:
        raise AnalysisError("signal: no signal given")
    names = t.scenario_names(scenarios)
    colors, legend, bar = _colors(t, names, color_by)
    fig = Figure(figsize=(9, 2.4 * len(signals) + 0.8), layout="constrained")
    axes = fig.subplots(len(signals), 1, sharex=True, squeeze=False)[:, 0]
    for ax, sig in zip(axes, signals):
        for n in names:
            s = analysis.series(t, n, sig)
            if t_range is not None:
                s = s[(s.t_s >= t_range[0]) & (s.t_s <= t_range[1])]
            for col in s.columns[1:]:
                (line,) = ax.plot(s.t_s, s[col], color=colors[n], lw=1.0, label=n if col == sig else f"{n}: {col}")
                line.set_gid(n)
        lo, hi = (bands or {}).get(sig, (None, None))
        if lo is not None or hi is not None:
            y0, y1 = ax.get_ylim()
            ax.axhspan(lo if lo is not None else min(y0, hi), hi if hi is not None else max(y1, lo),
                       color="tab:green", alpha=0.12, lw=0)
        named = analysis.code_names(t, sig)
        if named:       # an integer code (ECS mode, fuel mode): its names on the axis
            ax.set_yticks(list(named), labels=[f"{n} ({c})" for c, n in named.items()])
        ax.set_ylabel(_label(sig))
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    if t_range is not None:
        axes[-1].set_xlim(*t_range)
    if legend:
        axes[0].legend(handles=legend, fontsize="small", loc="best")
    if bar is not None:
        fig.colorbar(ScalarMappable(norm=bar[0], cmap=bar[1]), ax=list(axes), label=bar[2])
    if title:
        fig.suptitle(title)
    return fig


def pmax_per_revolution(data, scenario: str, *, cylinders=None, mean: bool = False, t_range=None,
                        title=None) -> Figure:
    """Firing pressure per revolution of each cylinder (as the ECS's signal processor
    reports it) against time: one line per cylinder (`cylinders`, 1-based; default all),
    plus the mean over them with `mean=True` (the paper's fig 10 shows the mean of six)."""
    t = _tables(data)
    name = t.scenario_names(scenario)[0]
    cy = t.cycles[t.cycles.scenario == name]
    cols = sorted((c for c in t.cycles.columns if c.startswith("pmax_bar_")), key=lambda c: int(c.rsplit("_", 1)[1]))
    if cylinders is not None:
        cols = [f"pmax_bar_{i}" for i in cylinders]
        missing = [c for c in cols if c not in t.cycles.columns]
        if missing:
            raise AnalysisError(f"cylinders: no {missing[0]} in the cycles table")
    if t_range is not None:
        cy = cy[(cy.t_s >= t_range[0]) & (cy.t_s <= t_range[1])]
    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.subplots()
    for c in cols:
        ax.plot(cy.t_s, cy[c], lw=1.0, marker=".", ms=3, label=f"cyl {c.rsplit('_', 1)[1]}")
    if mean:
        ax.plot(cy.t_s, cy[cols].mean(axis=1), color="black", lw=2.0, label="mean")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("pmax (bar)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", ncol=min(len(cols) + mean, 7), loc="lower right")
    ax.set_title(title or f"{name}: firing pressure per revolution")
    return fig


# ------------------------------------------------------------------------------ crank-angle resolved

def _crank_rows(data, scenario, window):
    crank = data if isinstance(data, pd.DataFrame) else _tables(data).crank
    if not len(crank):
        raise AnalysisError("crank: no crank-angle resolved records (run es.simulate with windows=[es.Window(...)])")
    names = list(dict.fromkeys(crank.scenario))
    name = scenario if scenario is not None else names[0]
    if name not in names:
        raise AnalysisError(f"scenario: no crank-angle records for {name!r} (known: {', '.join(names[:8])})")
    rows = crank[(crank.scenario == name) & (crank.window == window)]
    if not len(rows):
        raise AnalysisError(f"window: scenario {name!r} has no window {window}")
    return name, rows.sort_values("step")


def _cylinders(rows, prefix, cylinders):
    cols = sorted((c for c in rows.columns if c.startswith(prefix)), key=lambda c: int(c.rsplit("_", 1)[1]))
    if not cols:
        raise AnalysisError(f"crank: the window did not record {prefix.rstrip('_')}")
    if cylinders is not None:
        want = [f"{prefix}{i}" for i in cylinders]
        bad = [c for c in want if c not in cols]
        if bad:
            raise AnalysisError(f"cylinders: no {bad[0]} in the window")
        cols = want
    return cols


def _firing_angles(data, name, engine):
    """Each cylinder's TDC crank angle (deg) from scenario `name`'s engine file (or
    `engine`: a name, path or EngineSpec), or None where it is unknown."""
    if engine is None and not isinstance(data, pd.DataFrame):
        t = _tables(data)
        sc = t.scenarios[t.scenarios.scenario == name]
        engine = sc.engine.iloc[0] if "engine" in sc.columns and len(sc) else t.manifest.get("engine")
    if engine is None:
        return None
    from ..catalog import load_engine
    from ..spec import EngineFileError
    try:
        spec = engine if hasattr(engine, "geometry") else load_engine(engine)
    except (EngineFileError, OSError):
        return None     # an engine file that is not bundled and not where it was
    return np.asarray(spec.geometry.firing_angles_deg, float)


def p_phi(data, scenario: str | None = None, *, window: int = 0, cylinders=None, engine=None,
          title=None) -> Figure:
    """Cylinder pressure over crank angle from a crank-angle resolved window: one line per
    cylinder, each against the angle from its own TDC (-180..180 deg, firing angles from
    the engine file) so the cylinders overlay; against the absolute crank angle (cylinder
    1 TDC at 0) when the engine is unknown (a bare crank DataFrame and no `engine`).
    `data`: results or the crank DataFrame. A line breaks where the angle wraps, so several
    revolutions overlay."""
    name, rows = _crank_rows(data, scenario, window)
    cols = _cylinders(rows, "p_cyl_bar_", cylinders)
    if "crank_deg" not in rows.columns:
        raise AnalysisError("crank: the window did not record crank_deg")
    firing = _firing_angles(data, name, engine)
    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.subplots()
    phi0 = rows.crank_deg.to_numpy(float)
    for c in cols:
        i = int(c.rsplit("_", 1)[1])
        phi = (phi0 - firing[i - 1] + 180.0) % 360.0 - 180.0 if firing is not None else phi0
        y = rows[c].to_numpy(float).copy()
        wrap = np.flatnonzero(np.diff(phi) < 0) + 1
        ax.plot(np.insert(phi, wrap, np.nan), np.insert(y, wrap, np.nan), lw=1.0, label=f"cyl {i}")
    ax.set_xlabel("crank angle from TDC (deg)" if firing is not None else "crank angle (deg, cylinder 1 TDC at 0)")
    ax.set_ylabel("p_cyl (bar)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(title or f"{name}: p(phi), window {window}")
    return fig


def p_v(data, scenario: str | None = None, *, window: int = 0, cylinders=None, log: bool = False,
        title=None) -> Figure:
    """Indicator (p-V) diagram from a crank-angle resolved window that recorded `p_cyl_bar`
    and `v_cyl_l`: one closed loop per cylinder and revolution, one line per cylinder;
    `log=True` for log-log axes (compression and expansion then look straight)."""
    name, rows = _crank_rows(data, scenario, window)
    cols = _cylinders(rows, "p_cyl_bar_", cylinders)
    vols = {c: c.replace("p_cyl_bar_", "v_cyl_l_") for c in cols}
    if any(v not in rows.columns for v in vols.values()):
        raise AnalysisError("crank: the window did not record v_cyl_l (es.Window(signals=(..., 'v_cyl_l')))")
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    for c in cols:
        ax.plot(rows[vols[c]], rows[c], lw=1.0, label=f"cyl {c.rsplit('_', 1)[1]}")
    if log:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel("V_cyl (l)")
    ax.set_ylabel("p_cyl (bar)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(title or f"{name}: p-V, window {window}")
    return fig


# ------------------------------------------------------------------------------ margins

def _requirement_rows(t: Tables, requirement):
    """The verdict rows of the requirements matching `requirement` (a name or an fnmatch
    pattern: `x*_start_settles` joins the per-engine requirements of one kind)."""
    v = t.verdicts
    if not len(v):
        raise AnalysisError("verdicts: the results were not judged (no verdicts.parquet)")
    known = list(dict.fromkeys(v.requirement))
    hit = [r for r in known if fnmatchcase(r, requirement)]
    if not hit:
        raise AnalysisError(f"requirement: unknown requirement {requirement!r} (known: {', '.join(known)})")
    return v[v.requirement.isin(hit)]


def _grid(p: pd.DataFrame, values: pd.DataFrame, value: str, x: str, y: str, agg: str) -> pd.DataFrame:
    """`values` (scenario, value) over the parameters x and y of `p`: rows the sorted values
    of y, columns those of x, of the scenarios in `values` (a start sweep's angles are no
    axis of a CCM requirement); cells the `agg` over the scenarios at that point."""
    for axis in (x, y):
        if axis not in p.columns:
            raise AnalysisError(f"axis: unknown parameter {axis!r} (sweep axes: "
                                f"{', '.join(analysis.sweep_axes(p)) or 'none'})")
    j = values[["scenario", value]].merge(p[["scenario"] + list(dict.fromkeys([x, y]))], on="scenario")
    j[value] = j[value].astype(float)
    xs, ys = (sorted(j[a].dropna().unique(), key=_sort_key) for a in (x, y))
    return j.groupby([y, x])[value].agg(agg).unstack(x).reindex(index=ys, columns=xs)


def margin_grid(data, requirement: str, x: str, y: str, agg: str = "min") -> pd.DataFrame:
    """The margin of `requirement` (a name or pattern) over two sweep parameters: rows the
    values of `y`, columns those of `x` (sorted), cells the `agg` ("min", "mean", "max")
    over the scenarios at that point (other axes, seeds); NaN where none was judged."""
    t = _tables(data)
    return _grid(analysis.parameters(t), _requirement_rows(t, requirement), "margin", x, y, agg)


def _sort_key(v):
    return (0, float(v), "") if isinstance(v, (int, float, np.integer, np.floating)) else (1, 0.0, str(v))


def _heatmap(g: pd.DataFrame, x: str, y: str, label: str, title: str, centred: bool) -> Figure:
    """One cell per grid point (image shape len(index) x len(columns)), annotated; with
    `centred` a red-to-green scale centred on 0 (a margin), else viridis."""
    m = g.to_numpy(float)
    finite = m[np.isfinite(m)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (-1.0, 1.0)
    span = max(abs(lo), abs(hi), 1e-12)
    shown = np.where(np.isposinf(m), span, np.where(np.isneginf(m), -span, m))     # +-inf at the scale's ends
    if centred:
        norm, cmap = TwoSlopeNorm(0.0, vmin=lo if lo < 0 else -span, vmax=hi if hi > 0 else span), "RdYlGn"
    else:
        norm, cmap = Normalize(lo, hi if hi > lo else lo + 1.0), "viridis"
    fig = Figure(figsize=(max(5.0, 0.6 * m.shape[1] + 3), max(3.0, 0.45 * m.shape[0] + 1.8)), layout="constrained")
    ax = fig.subplots()
    im = ax.imshow(np.ma.masked_invalid(shown), cmap=cmap, norm=norm, aspect="auto", origin="lower",
                   interpolation="nearest")
    ax.set_xticks(range(m.shape[1]), [_fmt_tick(v) for v in g.columns], rotation=90 if m.shape[1] > 12 else 0)
    ax.set_yticks(range(m.shape[0]), [_fmt_tick(v) for v in g.index])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    if m.size <= 400:
        for (r, c), v in np.ndenumerate(m):
            if not np.isnan(v):
                ax.text(c, r, _fmt_margin(v), ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label=label)
    ax.set_title(title)
    return fig


def margin_heatmap(data, requirement: str, x: str, y: str, *, agg: str = "min", title=None) -> Figure:
    """Heatmap of a requirement's margin over two sweep axes (e.g. `initial.crank_deg` x
    `engine` with `requirement="x*_start_settles"`, or `faults[0].ccm` x
    `initial.speed_rpm`): one cell per grid point (the image has shape len(y values) x
    len(x values)), red where it fails, green where it passes, the colour scale centred on
    0; cells annotated with the margin, blank where not judged."""
    t = _tables(data)
    rows = _requirement_rows(t, requirement)
    g = _grid(analysis.parameters(t), rows, "margin", x, y, agg)
    unit = rows.unit.iloc[0] if len(rows) else ""
    return _heatmap(g, x, y, f"margin ({unit})" if unit else "margin", title or f"{requirement}: {agg} margin",
                    centred=True)


def metric_heatmap(df: pd.DataFrame, value: str, x: str, y: str, *, agg: str = "mean", title=None) -> Figure:
    """Heatmap of a per-scenario metric (a column of `df`, e.g. `analysis.start_metrics`
    joined with `analysis.parameters`) over two of its columns: one cell per grid point."""
    for c in (value, x, y, "scenario"):
        if c not in df.columns:
            raise AnalysisError(f"column: no {c!r} in the table (columns: {', '.join(map(str, df.columns))})")
    g = _grid(df.drop(columns=[value]), df, value, x, y, agg)
    return _heatmap(g, x, y, _label(value), title or f"{value} ({agg})", centred=False)


def metric_vs(df: pd.DataFrame, x: str, y, *, by=None, title=None) -> Figure:
    """Per-scenario metrics against a sweep parameter: one axes per metric in `y` (a column
    or a list), one line per group of `by` (a column or a list of columns; one line if
    None), points sorted by `x`. E.g. time to setpoint and overshoot against the start angle
    per engine, or speed drop and rail dip against the CCM module per engine and load."""
    ys = [y] if isinstance(y, str) else list(y)
    keys = [] if by is None else ([by] if isinstance(by, str) else list(by))
    for c in [x, *ys, *keys]:
        if c not in df.columns:
            raise AnalysisError(f"column: no {c!r} in the table (columns: {', '.join(map(str, df.columns))})")
    groups = list(df.groupby(keys, sort=True, dropna=False)) if keys else [((), df)]
    fig = Figure(figsize=(8, 2.6 * len(ys) + 0.6), layout="constrained")
    axes = fig.subplots(len(ys), 1, sharex=True, squeeze=False)[:, 0]
    for ax, col in zip(axes, ys):
        for key, g in groups:
            g = g.sort_values(x, key=lambda s: s.map(_sort_key))
            key = key if isinstance(key, tuple) else (key,)
            label = ", ".join(f"{k}={_fmt_tick(v)}" for k, v in zip(keys, key)) or col
            ax.plot([_fmt_tick(v) if not isinstance(v, (int, float, np.integer, np.floating)) else v
                     for v in g[x]], g[col].astype(float), marker="o", ms=3, lw=1.0, label=label)
        ax.set_ylabel(_label(col))
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(x)
    if len(df) and all(isinstance(v, (int, np.integer)) for v in df[x].dropna()):
        axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))     # CCM 1, 2, ... not 1.2
    if keys:
        axes[0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def _fmt_tick(v) -> str:
    if isinstance(v, (float, np.floating)) and float(v).is_integer():
        return str(int(v))
    return str(v)


def _fmt_margin(v: float) -> str:
    if math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:.3g}"


def margin_distribution(data, *, requirements=None, bins: int = 20, title=None) -> Figure:
    """Per requirement (`requirements`: fnmatch patterns, default all judged) one axes with
    the histogram of its finite margins, passes and failures stacked, and a line at 0;
    the title counts the verdicts and the infinite margins (event kinds)."""
    t = _tables(data)
    v = t.verdicts
    if not len(v):
        raise AnalysisError("verdicts: the results were not judged (no verdicts.parquet)")
    known = list(dict.fromkeys(v.requirement))
    if requirements is None:
        reqs = known
    else:
        pats = [requirements] if isinstance(requirements, str) else list(requirements)
        reqs = [r for r in known if any(fnmatchcase(r, p) for p in pats)]
        if not reqs:
            raise AnalysisError(f"requirement: {', '.join(pats)} matches no requirement (known: {', '.join(known)})")
    ncol = min(3, len(reqs))
    nrow = -(-len(reqs) // ncol)
    fig = Figure(figsize=(4.2 * ncol, 2.8 * nrow), layout="constrained")
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    for ax, r in zip(axes, reqs):
        rows = v[v.requirement == r]
        m = rows.margin.astype(float)
        fin = np.isfinite(m)
        data_by = [m[fin & (rows.verdict == k)].to_numpy() for k in ("pass", "fail")]
        if fin.any():
            ax.hist(data_by, bins=bins, stacked=True, color=[VERDICT_COLORS["pass"], VERDICT_COLORS["fail"]],
                    label=["pass", "fail"])
        ax.axvline(0.0, color="black", lw=0.8)
        c = rows.verdict.value_counts().to_dict()
        extra = f", {int((~fin & m.notna()).sum())} inf" if (~fin & m.notna()).any() else ""
        ax.set_title(f"{r}\npass {c.get('pass', 0)}, fail {c.get('fail', 0)}{extra}", fontsize="small")
        unit = rows.unit.iloc[0] if len(rows) else ""
        ax.set_xlabel(f"margin ({unit})" if unit else "margin")
    for ax in axes[len(reqs):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return fig


# ------------------------------------------------------------------------------ events

def event_timeline(data, *, scenarios=None, codes=None, t_range=None, title=None) -> Figure:
    """Per scenario one row: events with an on and an off (faults, alarms, relief valves)
    as bars from on to off (or the scenario's end), the others (commands, mode changes,
    a failure) as markers; one colour per event code. `codes`: fnmatch patterns (default
    every code). The y tick labels are the scenario names, first at the top."""
    t = _tables(data)
    names = t.scenario_names(scenarios)
    ev = t.events[t.events.scenario.isin(names)]
    if codes is not None:
        pats = [codes] if isinstance(codes, str) else list(codes)
        ev = ev[[any(fnmatchcase(c, p) for p in pats) for c in ev.code]]
    ends = dict(zip(t.scenarios.scenario, t.scenarios.duration_s)) if "duration_s" in t.scenarios else {}
    code_list = list(dict.fromkeys(ev.code))
    color = {c: f"C{i % 10}" for i, c in enumerate(code_list)}
    # rows shrink past 60 scenarios, so that a whole nightly campaign still fits one image
    fig = Figure(figsize=(10, 1.6 + 0.45 * min(len(names), 60) + 0.15 * max(len(names) - 60, 0)),
                 layout="constrained")
    ax = fig.subplots()
    for row, n in enumerate(names):
        y = len(names) - 1 - row
        e = ev[ev.scenario == n]
        end = float(ends.get(n, e.t_s.max() if len(e) else 0.0))
        # one lane per on/off code, so a fault and the alarms it raises do not hide each other
        lanes = list(dict.fromkeys(e.code[e.state == "on"]))
        h = 0.8 / max(len(lanes), 1)

        def bar(code, t0, t1):
            y0 = y + 0.4 - h * (lanes.index(code) + 1)
            ax.broken_barh([(t0, max(t1 - t0, 1e-3))], (y0, h * 0.9), color=color[code], alpha=0.75)
        open_at = {}
        for r in e.itertuples(index=False):
            if r.state == "on":
                open_at.setdefault(r.code, r.t_s)
            elif r.state == "off" and r.code in open_at:
                bar(r.code, open_at.pop(r.code), r.t_s)
            else:
                ax.plot([r.t_s], [y], marker="x" if r.code == "scenario_failed" else "|", ms=10, mew=2,
                        color=color[r.code], ls="none")
        for code, t0 in open_at.items():
            bar(code, t0, end)
    ax.set_yticks(range(len(names)), list(reversed(names)), fontsize="medium" if len(names) <= 60 else 5)
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.set_xlabel("t (s)")
    if t_range is not None:
        ax.set_xlim(*t_range)
    ax.grid(axis="x", alpha=0.3)
    if code_list:
        ax.legend(handles=[Line2D([], [], color=color[c], lw=6, label=c) for c in code_list], fontsize="small",
                  loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(title or "events")
    return fig


__all__ = ["traces", "pmax_per_revolution", "p_phi", "p_v", "margin_heatmap", "margin_grid", "metric_heatmap",
           "metric_vs", "margin_distribution", "event_timeline", "save", "png_base64", "VERDICT_COLORS"]
