"""The HTML report of a judged results directory (`enginesim report DIR`): one
self-contained page (inline CSS, plots as inline base64 PNG, no script, nothing fetched)
that a CI job publishes as an artifact. Sections: the run's summary, pass/fail counts per
requirement, every failed scenario with its violations and plots of the violated signals
(band shaded, violation marked) or its event timeline, the worst margins, and the events
of the failed scenarios."""
from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .. import analysis

from . import plots
from . import AnalysisError
from ..sim.results import final_names
from ..testbench.requirements import VERDICTS, shown_verdicts

MAX_PLOTTED = 40          # failed scenarios with plots; the rest are listed, still by name
MAX_EVENT_ROWS = 400

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 70em; color: #222; }
h1 { font-size: 1.5em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; } h3 { margin-bottom: 0.3em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.pass { color: #1a7f37; } .fail { color: #c62828; font-weight: bold; } .error { color: #000; font-weight: bold; }
.skipped { color: #777; } img { max-width: 100%; height: auto; display: block; margin: 0.4em 0; }
.note { color: #555; font-size: 0.9em; }
"""


def _e(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _num(x, unit="") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, (float, np.floating)) and math.isinf(x):
        return "+inf" if x > 0 else "-inf"
    if isinstance(x, (float, np.floating)):
        x = f"{x:.4g}"
    return f"{x} {unit}".strip()


def _table(df: pd.DataFrame, numeric=(), classes=None) -> str:
    """An HTML table of df (escaped); `classes`: column whose value is also the cell's class."""
    if not len(df):
        return '<p class="note">(none)</p>'
    head = "".join(f"<th>{_e(c)}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False):
        cells = []
        for c, v in zip(df.columns, row):
            cls = "num" if c in numeric else (str(v) if c == classes else "")
            attr = f' class="{_e(cls)}"' if cls else ""
            cells.append(f"<td{attr}>{_e(_num(v) if c in numeric else v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _img(fig, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{plots.png_base64(fig)}">'


def failed_scenarios(results) -> list[str]:
    """Scenarios (run order) with a failed or erroring requirement (an unexpected pass of a
    known failure, xpass, included) or a failed simulation."""
    v = analysis.scenario_verdicts(results)
    return [n for n, k in v.items() if k in ("fail", "xpass", "error")]


def _bands(t) -> dict:
    c = analysis.campaign_of(t)
    return {} if c is None else {r.name: (r.min, r.max) for r in c.requirements}


def _failure_section(t, name: str, bands: dict, plot: bool, ended: dict) -> str:
    """`ended`: {code column: name} of the modes the scenario ended in."""
    sc = t.scenarios[t.scenarios.scenario == name].iloc[0]
    v = t.verdicts[(t.verdicts.scenario == name) & t.verdicts.verdict.isin(["fail", "xpass", "error"])]
    out = [f'<h3 id="{_e(name)}">{_e(name)}</h3>']
    if ended:
        out.append(f'<p class="note">ended in {_e(", ".join(f"{c} {n}" for c, n in ended.items()))}</p>')
    if sc.status != "ok":
        out.append(f'<p class="error">simulation {_e(sc.status)} at {_e(_num(sc.failed_t_s, "s"))}: '
                   f"{_e(sc.failed_stage)}: {_e(sc.failed_detail)}</p>")
    out.append(_table(pd.DataFrame({"requirement": v.requirement, "verdict": v.verdict, "kind": v.kind,
                                    "signal": v.signal, "margin": [_num(m, u) for m, u in zip(v.margin, v.unit)],
                                    "t_s": v.t_s, "message": v.message}), numeric=("t_s",), classes="verdict"))
    if not plot:
        return "\n".join(out)
    signal_rows = v[v.kind.isin(["always", "eventually", "recovers"])].drop_duplicates("signal").head(3)
    if len(signal_rows):
        sigs = list(signal_rows.signal)
        fig = plots.traces(t, sigs, scenarios=[name], bands={r.signal: bands.get(r.requirement, (None, None))
                                                             for r in signal_rows.itertuples()},
                           title=f"{name}: violated signals")
        for ax, r in zip(fig.axes, signal_rows.itertuples()):
            if np.isfinite(r.t_s):
                ax.axvline(r.t_s, color="tab:red", ls="--", lw=1.0)
        out.append(_img(fig, f"{name}: {', '.join(sigs)}"))
    if len(v) > len(v[v.kind.isin(["always", "eventually", "recovers"])]) or sc.status != "ok":
        out.append(_img(plots.event_timeline(t, scenarios=[name], title=f"{name}: events"), f"{name}: events"))
    return "\n".join(out)


def render(results, n_worst: int = 15) -> str:
    """The report of a judged results directory, as one HTML string."""
    t = analysis.tables(results)
    if not len(t.verdicts) and t.path is not None and not (t.path / "verdicts.parquet").is_file():
        raise AnalysisError(f"{t.path}: not judged (no verdicts.parquet); run enginesim judge first")
    m = t.manifest
    sc, v = t.scenarios, t.verdicts
    failed = failed_scenarios(t)
    status = sc.status.value_counts().to_dict()
    counts = v.verdict.value_counts().to_dict() if len(v) else {}
    title = f"enginesim report: {m.get('campaign') or (t.path.name if t.path else 'results')}"
    summary = pd.DataFrame({"": ["campaign", "file", "engines", "git revision", "dt / ECS period", "mode",
                                 "scenarios", "verdicts", "wall time", "exit code", "ended"],
                            "value": [m.get("campaign"), m.get("campaign_file"),
                                      ", ".join(m.get("engines", {}) or [str(m.get("engine", "?"))]),
                                      str(m.get("git_revision"))[:12], f"{m.get('dt_s')} s / {m.get('ecs_period_s')} s",
                                      m.get("mode"),
                                      f"{len(sc)}: " + ", ".join(f"{k} {status.get(k, 0)}"
                                                                 for k in ("ok", "failed", "error")),
                                      ", ".join(f"{k} {counts.get(k, 0)}" for k in shown_verdicts(counts)),
                                      _num(float(m.get("wall_s", math.nan)), "s"), m.get("exit_code"), m.get("ended")]})
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{_e(title)}</title>\n"
             f"<style>{_CSS}</style>\n</head>\n<body>\n<h1>{_e(title)}</h1>",
             "<h2>Summary</h2>", _table(summary),
             "<h2>Requirements</h2>", _table(_requirement_counts(v), numeric=VERDICTS),
             f"<h2>Failures ({len(failed)})</h2>"]
    if failed:
        parts.append("<p>" + ", ".join(f'<a href="#{_e(n)}">{_e(n)}</a>' for n in failed) + "</p>")
        if len(failed) > MAX_PLOTTED:
            parts.append(f'<p class="note">plots for the first {MAX_PLOTTED}; the others are listed without</p>')
        bands = _bands(t)
        ends = final_names(t.timeseries)
        parts += [_failure_section(t, n, bands, plot=i < MAX_PLOTTED, ended=ends.get(n, {}))
                  for i, n in enumerate(failed)]
    else:
        parts.append('<p class="pass">every requirement passes</p>')
    w = _worst(v, n_worst)
    parts += [f"<h2>Worst margins ({len(w)})</h2>", _table(w, numeric=("t_s",), classes="verdict")]
    if len(v):
        parts.append(_img(plots.margin_distribution(t), "margin distribution per requirement"))
    parts += _events_section(t, failed)
    parts.append("</body>\n</html>\n")
    return "\n".join(parts)


def _requirement_counts(v: pd.DataFrame) -> pd.DataFrame:
    from ..testbench.runner import counts
    return counts(v)


def _worst(v: pd.DataFrame, n: int) -> pd.DataFrame:
    from ..testbench.runner import worst
    w = worst(v, n)
    return pd.DataFrame({"scenario": w.scenario, "requirement": w.requirement, "verdict": w.verdict,
                         "margin": [_num(x, u) for x, u in zip(w.margin, w.unit)], "t_s": w.t_s,
                         "message": w.message})


def _events_section(t, failed) -> list[str]:
    ev = t.events
    out = ["<h2>Events</h2>"]
    if not len(ev):
        return out + ['<p class="note">(none)</p>']
    per_code = ev[ev.state != "off"].groupby("code").scenario.agg(["count", "nunique"]).reset_index()
    per_code.columns = ["code", "occurrences", "scenarios"]
    out += ["<h3>All scenarios, per event code</h3>", _table(per_code, numeric=("occurrences", "scenarios"))]
    if failed:
        f = ev[ev.scenario.isin(failed)]
        out += [f"<h3>Events of the failed scenarios ({len(f)})</h3>",
                _table(f[["scenario", "t_s", "source", "code", "state", "detail"]].head(MAX_EVENT_ROWS),
                       numeric=("t_s",))]
        if len(f) > MAX_EVENT_ROWS:
            out.append(f'<p class="note">first {MAX_EVENT_ROWS} of {len(f)} rows</p>')
    return out


def write(results, out=None) -> Path:
    """Write the report (default DIR/report.html); returns its path."""
    t = analysis.tables(results)
    if out is None and t.path is None:
        raise AnalysisError("report: results in memory have no directory; give out=FILE")
    path = Path(out) if out is not None else t.path / "report.html"
    text = render(t)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path
