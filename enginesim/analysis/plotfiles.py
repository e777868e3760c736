"""`enginesim plot DIR`: the plots of `enginesim.plots` written as PNG files. Every input
is checked before anything is drawn, so bad input writes nothing."""
from __future__ import annotations

import re
from fnmatch import fnmatchcase
from pathlib import Path

from .. import analysis

from . import plots
from . import AnalysisError


def _file_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", text.replace("*", "all")).strip("_") or "plot"


def write_plots(results, out=None, *, scenarios=None, signals=(), color_by=None, pmax=False, timeline=False,
                margins=False, heatmaps=(), dpi: int = 100) -> list[Path]:
    """Write PNGs into `out` (default DIR/plots): one `<signal>.png` per signal with the
    selected scenarios overlaid, `pmax_<scenario>.png` per selected scenario (`pmax`),
    `timeline.png`, `margins.png` and `heatmap_<requirement>.png` per (requirement, x, y)
    in `heatmaps`. Returns the paths written."""
    t = analysis.tables(results)
    names = t.scenario_names(scenarios)
    known = t.signals()
    for s in signals:
        if not any(fnmatchcase(k, s) for k in known):
            raise AnalysisError(f"signal: unknown signal {s!r} (known: {', '.join(known[:12])}, ...)")
    if color_by not in (None, "verdict"):
        p = analysis.parameters(t)
        if color_by not in p.columns:
            raise AnalysisError(f"--color-by: unknown parameter {color_by!r} (known: verdict, "
                                f"{', '.join(analysis.sweep_axes(p) or list(p.columns))})")
    if (margins or heatmaps) and not len(t.verdicts):
        raise AnalysisError(f"{t.path}: not judged (no verdicts); margins and heatmaps need verdicts.parquet")
    for req, x, y in heatmaps:
        plots.margin_grid(t, req, x, y)           # checks the requirement and the axes
    out = Path(out) if out is not None else (t.path / "plots")
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def put(fig, name):
        path = out / f"{_file_name(name)}.png"
        plots.save(fig, path, dpi=dpi)
        written.append(path)

    for s in signals:
        put(plots.traces(t, s, scenarios=names, color_by=color_by), s)
    if pmax:
        for n in names:
            put(plots.pmax_per_revolution(t, n), f"pmax_{n}")
    if timeline:
        put(plots.event_timeline(t, scenarios=names), "timeline")
    if margins:
        put(plots.margin_distribution(t), "margins")
    for req, x, y in heatmaps:
        put(plots.margin_heatmap(t, req, x, y), f"heatmap_{req}")
    return written
