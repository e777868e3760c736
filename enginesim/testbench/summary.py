"""Reading a judged results directory as text: the run's summary with pass/fail counts per
requirement and the worst margins (`enginesim show`), and the night-to-night comparison
(`enginesim diff OLD NEW`): verdict flips, margins that shrank by more than a tolerance
although they still pass, new errors, wall-time changes."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..ecs.controllers import differences, same_controller
from .requirements import FAILING
from ..sim.resultfiles import dataset_columns, read_json, read_parquet, read_timeseries
from ..sim.results import final_names
from ..sim.schema import NAME_SUFFIX, NAMED_CODES
from .runner import RunError, counts, worst


def _load(path):
    p = Path(path)
    for name in ("manifest.json", "verdicts.parquet", "scenarios.parquet"):
        if not (p / name).is_file():
            raise RunError(f"{p}: not a judged results directory (no {name})")
    return read_json(p / "manifest.json"), read_parquet(p / "scenarios.parquet"), read_parquet(p / "verdicts.parquet")


def _num(x, unit=""):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "+inf" if x > 0 else "-inf"
    return f"{x:.4g}{(' ' + unit) if unit else ''}"


def _controller(c) -> str:
    """One line naming the ECS under test of a manifest."""
    if not c:
        return "unknown"
    what = {"reference": "the reference ECS", "fmu": f"FMU {c.get('fmu')}"}.get(c.get("kind"), c.get("entry"))
    dist = f", {c['distribution']} {c.get('version')}" if c.get("distribution") else ""
    sha = f", sha256 {str(c['sha256'])[:12]}" if c.get("sha256") else ""
    settings = f", settings {json.dumps(c['settings'])}" if c.get("settings") else ""
    return f"{what}{dist}{sha}{settings}"


def table(df: pd.DataFrame) -> str:
    """A plain fixed-width table (no index)."""
    if not len(df):
        return "(none)"
    cells = [[str(c) for c in df.columns]] + [[str(v) for v in row] for row in df.itertuples(index=False)]
    widths = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells)


def requirement_table(verdicts) -> str:
    return table(counts(verdicts))


def show(path, n_worst: int = 10) -> str:
    m, sc, v = _load(path)
    status = sc.status.value_counts().to_dict()
    lines = [f"campaign {m.get('campaign')}  ({m.get('campaign_file')})",
             f"engines {', '.join(m.get('engines', {}) or [m.get('engine', '?')])}  dt {m.get('dt_s')} s  "
             f"mode {m.get('mode')}  git {str(m.get('git_revision'))[:10]}",
             f"controller {_controller(m.get('controller'))}",
             f"scenarios {len(sc)}: " + ", ".join(f"{k} {status.get(k, 0)}" for k in ("ok", "failed", "error")),
             f"wall time {_num(float(m.get('wall_s', 0.0)), 's')}   exit code {m.get('exit_code')}", "",
             "requirements:", requirement_table(v), ""]
    w = worst(v, n_worst)
    lines += [f"worst margins ({len(w)}):",
              table(pd.DataFrame({"scenario": w.scenario, "requirement": w.requirement, "verdict": w.verdict,
                                  "margin": [_num(x, u) for x, u in zip(w.margin, w.unit)],
                                  "t_s": [_num(x) for x in w.t_s]}))]
    ends = _ends(path, list(sc.scenario))
    if ends:
        lines += ["", "ended in: " + "; ".join(f"{code} " + ", ".join(f"{n} {k}" for n, k in tally.items())
                                              for code, tally in _tally(ends).items())]
    bad = sc[sc.status != "ok"]
    if len(bad):
        lines += ["", "failed scenarios:",
                  table(pd.DataFrame({"scenario": bad.scenario, "status": bad.status,
                                      "t_s": [_num(x) for x in bad.failed_t_s],
                                      "stage": bad.failed_stage, "detail": bad.failed_detail}))]
    fails = v[v.verdict.isin(FAILING)]
    if len(fails):
        lines += ["", f"violations ({len(fails)}):"] + [f"  {r.scenario} / {r.requirement}: {r.message}"
                                                       for r in fails.head(50).itertuples()]
    return "\n".join(lines)


def _ends(path, names) -> dict:
    """{scenario: {code column: name}} of the modes each scenario ended in (the timeseries'
    name columns, read alone); {} where the controller names no codes."""
    ts_dir = Path(path) / "timeseries"
    cols = [c for c in dataset_columns(ts_dir) if c.endswith(NAME_SUFFIX) and c[:-len(NAME_SUFFIX)] in NAMED_CODES]
    if not cols:
        return {}
    return final_names(read_timeseries(ts_dir, names, columns=cols))


def _tally(ends: dict) -> dict:
    """{code column: {name: how many scenarios ended in it}}, most first."""
    out = {}
    for named in ends.values():
        for code, name in named.items():
            out.setdefault(code, {}).setdefault(name, 0)
            out[code][name] += 1
    return {code: dict(sorted(t.items(), key=lambda kv: -kv[1])) for code, t in out.items()}


@dataclass(frozen=True)
class Diff:
    flips: pd.DataFrame      # scenario, requirement, old, new, old_margin, new_margin
    eroded: pd.DataFrame     # passing both nights, margin down by more than the tolerance
    new_errors: pd.DataFrame
    added: list
    removed: list
    wall_old_s: float
    wall_new_s: float
    new_checks: pd.DataFrame = None    # (scenario, requirement) judged only in NEW, with verdicts
    dropped_checks: int = 0
    controller: tuple = ()             # what changed in the controller under test (empty: the same)
    controller_new: dict = None        # the new night's controller identity

    @property
    def regressed(self) -> bool:
        new_fails = self.new_checks is not None and (self.new_checks.verdict.isin([*FAILING, "error"])).any()
        # a failure since listed as known (fail -> xfail) is the same defect, now tracked
        worse = (self.flips.new != "pass") & ~((self.flips.old == "fail") & (self.flips.new == "xfail"))
        return bool(len(self.eroded) or len(self.new_errors) or worse.any() or new_fails)

    def report(self) -> str:
        ch = (self.wall_new_s / self.wall_old_s - 1) * 100 if self.wall_old_s > 0 else float("nan")
        c = self.controller_new or {}
        what = c.get("fmu") or c.get("entry") or "unknown"
        lines = ([f"controller CHANGED: {'; '.join(self.controller)}"] if self.controller else
                 [f"controller unchanged: {what}" + (f" (sha256 {str(c.get('sha256'))[:12]})" if c.get("sha256") else "")])
        lines += [f"verdict flips: {len(self.flips)}", table(self.flips), "",
                 f"margins eroded (still passing): {len(self.eroded)}", table(self.eroded), "",
                 f"new errors: {len(self.new_errors)}", table(self.new_errors), "",
                 f"scenarios added {len(self.added)}, removed {len(self.removed)}",
                 f"checks (scenario x requirement) only in the new run: {len(self.new_checks)} "
                 f"({', '.join(f'{k} {v}' for k, v in self.new_checks.verdict.value_counts().items()) or 'none'}); "
                 f"only in the old run: {self.dropped_checks}",
                 f"wall time {self.wall_old_s:.1f} s -> {self.wall_new_s:.1f} s ({ch:+.0f} %)"]
        return "\n".join(lines)


def diff(old, new, tol: float = 0.25, abs_tol: float = 0.0) -> Diff:
    """Compare two judged runs. A margin has eroded when both nights pass and the new
    margin is below old - max(tol x |old|, abs_tol) (in the requirement's unit)."""
    m0, s0, v0 = _load(old)
    m1, s1, v1 = _load(new)
    j = v0.merge(v1, on=["scenario", "requirement"], suffixes=("_old", "_new"))
    flips = j[j.verdict_old != j.verdict_new]
    flips = pd.DataFrame({"scenario": flips.scenario, "requirement": flips.requirement, "old": flips.verdict_old,
                          "new": flips.verdict_new, "old_margin": flips.margin_old, "new_margin": flips.margin_new,
                          "message": flips.message_new}).reset_index(drop=True)
    both = j[(j.verdict_old == "pass") & (j.verdict_new == "pass")]
    a, b = both.margin_old.astype(float).to_numpy(), both.margin_new.astype(float).to_numpy()
    finite = np.isfinite(a) & np.isfinite(b)
    with np.errstate(invalid="ignore"):     # inf margins (never, event kinds) do not erode
        drop = finite & (b < a - np.maximum(tol * np.abs(a), abs_tol))
    e = both[drop]
    eroded = pd.DataFrame({"scenario": e.scenario, "requirement": e.requirement, "old_margin": e.margin_old,
                           "new_margin": e.margin_new, "unit": e.unit_new}).reset_index(drop=True)
    ok_before = set(s0.scenario[s0.status == "ok"]) | (set(s1.scenario) - set(s0.scenario))
    ne = s1[(s1.status != "ok") & s1.scenario.isin(ok_before)]
    new_errors = pd.DataFrame({"scenario": ne.scenario, "status": ne.status, "stage": ne.failed_stage,
                               "detail": ne.failed_detail}).reset_index(drop=True)
    keys = ["scenario", "requirement"]
    new_checks = v1.merge(v0[keys], on=keys, how="left", indicator=True)
    new_checks = new_checks[new_checks._merge == "left_only"].drop(columns="_merge").reset_index(drop=True)
    dropped = len(v0.merge(v1[keys], on=keys, how="left", indicator=True).query("_merge == 'left_only'"))
    return Diff(flips=flips, eroded=eroded, new_errors=new_errors, new_checks=new_checks, dropped_checks=dropped,
                controller=() if same_controller(m0.get("controller"), m1.get("controller")) else
                tuple(differences(m0.get("controller"), m1.get("controller"))), controller_new=m1.get("controller"),
                added=sorted(set(s1.scenario) - set(s0.scenario)), removed=sorted(set(s0.scenario) - set(s1.scenario)),
                wall_old_s=float(m0.get("wall_s", 0.0)), wall_new_s=float(m1.get("wall_s", 0.0)))
