"""Batched falsification of a campaign's requirements (`enginesim fuzz`), ARCH-COMP style:
draw fault scenarios a whole batch at a time, steer the draws toward lower requirement
margins, stop at the first violation, shrink it, and write it as a replay campaign file.

Each scenario of the campaign is an operating point (engine, initial condition, commands,
load, duration); the fuzzer gives it faults drawn from `enginesim.testing.FaultSpace` in
place of its own and judges it against the requirements that select that scenario. The
search (an evolutionary method): the first batch is random; each later one is a quarter
random and three quarters mutations of the lowest-margin scenarios so far (a fault
redrawn, an onset moved, a fault added or dropped). Margins of different units are
compared as fractions of the requirement's own scale (`_scale`). Every batch of an engine
is padded to one shape, so the whole search runs through one compiled program per engine.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import tomli_w

from .campaign import Campaign, CampaignError, Entry, nondefault_fields, scenario_to_table
from ..ecs.controllers import ControllerSpec
from ..ecs.reference import ECSSettings
from .requirements import Requirement, judge
from .runner import load_under_test
from ..sim.scenario import Scenario
from ..testing.space import FaultSpace
from ..jaxmode import entry


@dataclass(frozen=True)
class Candidate:
    base: Entry
    scenario: Scenario


@dataclass
class FuzzReport:
    """falsified: a requirement was violated; simulations: spent in the search (the
    shrinking's are `shrink_simulations`); first_falsified: simulations up to and with the
    batch that first violated one (None if none did); worst: per requirement, the lowest
    margin found and its scenario; history: one row per simulated scenario."""
    campaign: str
    budget: int
    falsified: bool
    simulations: int
    first_falsified: int | None
    wall_s: float
    worst: pd.DataFrame
    history: pd.DataFrame
    errors: int = 0
    requirement: Requirement | None = None
    counterexample: Scenario | None = None
    shrunk: Scenario | None = None
    margin: float | None = None
    shrink_simulations: int = 0
    shrink_wall_s: float = 0.0
    engine: str | None = None
    settings: object = field(default=None, repr=False)
    ecs: ECSSettings = ECSSettings()
    controller: ControllerSpec | None = None     # what ran, for the replay file
    mode: str = "fused"

    def summary(self) -> str:
        lines = [f"fuzz {self.campaign}: {self.simulations} simulations of {self.budget} in {self.wall_s:.1f} s, "
                 + (f"FALSIFIED after {self.first_falsified}" if self.falsified else "not falsified")
                 + (f", {self.errors} numerical errors" if self.errors else "")]
        if self.falsified:
            lines.append(f"  {self.requirement.name}: margin {self.margin:.4g} {self.requirement.unit()} with "
                         f"{len(self.counterexample.faults)} fault(s), shrunk to {len(self.shrunk.faults)} in "
                         f"{self.shrink_simulations} simulations ({self.shrink_wall_s:.1f} s)")
            lines += [f"    {f!r}" for f in self.shrunk.faults]
        lines.append("  worst margins:")
        for r in self.worst.itertuples():
            lines.append(f"    {r.requirement:32} {r.margin:10.4g} {r.unit:5} {r.scenario}")
        return "\n".join(lines)

    def replay_toml(self) -> str:
        """A campaign file with the shrunk scenario and the violated requirement alone."""
        s = self.settings
        doc = {"campaign": {"name": f"replay_{self.requirement.name}", "engine": self.engine, "dt_s": s.dt_s,
                            "ecs_period_s": s.ecs_period_s, "record_hz": s.record_hz, "mode": self.mode,
                            "dtype": s.dtype, "description": f"found by enginesim fuzz {self.campaign}: "
                            f"{self.requirement.name} margin {self.margin:.6g} {self.requirement.unit()}"}}
        if self.controller is not None and self.controller.kind != "reference":
            doc["controller"] = self.controller.table()
        elif self.controller is not None and self.controller.settings_dict:
            doc["ecs"] = self.controller.settings_dict
        elif self.ecs != ECSSettings():
            doc["ecs"] = nondefault_fields(self.ecs)
        doc["scenario"] = [scenario_to_table(self.shrunk)]
        req = dataclasses.replace(self.requirement, scenarios=(self.shrunk.name,), tags=())
        doc["requirement"] = [nondefault_fields(req) | {"name": req.name, "kind": req.kind}]
        return tomli_w.dumps(doc)


def _scale(r: Requirement) -> float:
    """A requirement's natural size, to compare margins of different units: the band's
    width, else its bound's magnitude; for event kinds the deadline; at least 1e-9."""
    if r.kind in ("never", "event_within"):
        return max(r.within_s or 1.0, 1e-9)
    bounds = [b for b in (r.min, r.max) if b is not None]
    size = abs(bounds[1] - bounds[0]) if len(bounds) == 2 else abs(bounds[0])
    return max(size, 1e-9) if size > 0 else 1.0


class Falsifier:
    """The search over one campaign; `fuzz()` runs it."""

    def __init__(self, campaign: Campaign, *, batch: int = 32, seed: int = 0, max_faults: int = 3,
                 kinds=None, t_min_s: float = 1.0, controller=None, controller_settings=()):
        self.campaign, self.batch = campaign, batch
        self.rng = np.random.default_rng(seed)
        self.bases = [e for e in campaign.entries
                      if any(r.selects(e.scenario.name, e.scenario.tags) for r in campaign.requirements)]
        if not self.bases:
            raise CampaignError(f"{campaign.source}: no scenario is selected by a requirement: nothing to falsify")
        self.specs = campaign.engines()
        # the ECS under test, loaded and tried once (every problem is one line, before any search)
        self.under = load_under_test(campaign, self.specs, controller=controller, settings=controller_settings)
        self.spaces = {}
        for e in self.bases:
            key = (e.engine, e.scenario.duration_s)
            if key not in self.spaces:
                spec = self.specs[e.engine]
                self.spaces[key] = FaultSpace(spec, duration_s=e.scenario.duration_s, max_faults=max_faults,
                                              kinds=kinds, t_min_s=min(t_min_s, e.scenario.duration_s),
                                              t_max_s=max(min(t_min_s, e.scenario.duration_s),
                                                          e.scenario.duration_s - 5.0))
        longest = max(len(e.scenario.commands) for e in self.bases)
        # every space pads to the same shape: one compiled program per engine
        self.shape = next(iter(self.spaces.values())).shape(rows=batch, command_rows=max(8, -(-longest // 8) * 8))
        self.n = 0

    def space(self, e: Entry) -> FaultSpace:
        return self.spaces[e.engine, e.scenario.duration_s]

    def pick(self, d):
        return d.value(int(self.rng.integers(d.size)))

    def _named(self, e: Entry, faults, seed=None) -> Candidate:
        self.n += 1
        sc = dataclasses.replace(e.scenario, name=f"fuzz{self.n:06d}", faults=tuple(faults),
                                 seed=e.scenario.seed if seed is None else seed)
        return Candidate(e, sc)

    def random(self) -> Candidate:
        e = self.bases[int(self.rng.integers(len(self.bases)))]
        sp = self.space(e)
        n = int(self.rng.integers(1, sp.max_faults + 1))
        return self._named(e, [sp.fault(self.pick) for _ in range(n)])

    def mutate(self, c: Candidate) -> Candidate:
        sp, faults = self.space(c.base), list(c.scenario.faults)
        op = self.rng.choice(["redraw", "shift", "add", "drop"] if faults else ["add"])
        i = int(self.rng.integers(len(faults))) if faults else 0
        if op == "add" and len(faults) < sp.max_faults:
            faults.append(sp.fault(self.pick))
        elif op == "drop" and len(faults) > 1:
            faults.pop(i)
        elif op == "shift":
            f = faults[i]
            t = float(np.clip(round(f.t_on_s + self.rng.choice([-2, -1, -0.5, -0.1, 0.1, 0.5, 1, 2]), 1),
                              sp.t_min_s, sp.t_max_s))
            faults[i] = dataclasses.replace(f, t_on_s=t, t_off_s=f.t_off_s - f.t_on_s + t)
        else:
            faults[i] = sp.fault(self.pick, type(faults[i]).__name__ if self.rng.random() < 0.5 else None)
        return self._named(c.base, faults)

    # --- evaluation
    def evaluate(self, cands: list[Candidate]) -> pd.DataFrame:
        """Simulate and judge; one row per candidate: objective (lowest margin / scale),
        its requirement and raw margin, plus the candidate."""
        from ..sim import simulate
        s = self.campaign.settings
        rows = []
        for engine in dict.fromkeys(c.base.engine for c in cands):
            group = [c for c in cands if c.base.engine == engine]
            spec = self.specs[engine]
            for k in range(0, len(group), self.batch):
                part = group[k:k + self.batch]
                res = simulate(spec, [c.scenario for c in part], dt_s=s.dt_s, ecs_period_s=s.ecs_period_s,
                               record_hz=s.record_hz, mode=self.under.mode, dtype=s.dtype, shape=self.shape,
                               controller=self.under.controllers[engine])
                tables = {n: res.table(n) for n in ("scenarios", "timeseries", "cycles", "events")}
                rows += self._judge(part, tables)
        return pd.DataFrame(rows)

    def _judge(self, part, tables):
        out = []
        for c in part:
            # known failures (xfail) are the campaign's bookkeeping: the search counts every violation
            reqs = [dataclasses.replace(r, scenarios=(c.scenario.name,), tags=(), xfail=(), xfail_reason="")
                    for r in self.campaign.requirements if r.selects(c.base.scenario.name, c.base.scenario.tags)]
            one = {n: t[t.scenario == c.scenario.name] for n, t in tables.items()}
            v = judge(reqs, one["scenarios"], one["timeseries"], one["cycles"], one["events"])
            by = {r.name: r for r in reqs}
            v = v[v.verdict.isin(["pass", "fail"]) & np.isfinite(v.margin)]
            error = bool((one["scenarios"].status != "ok").any())
            if len(v):
                obj = v.margin.to_numpy() / np.array([_scale(by[n]) for n in v.requirement])
                j = int(np.argmin(obj))
                row = dict(objective=float(obj[j]), requirement=v.requirement.iloc[j], margin=float(v.margin.iloc[j]),
                           unit=v.unit.iloc[j], margins=dict(zip(v.requirement, v.margin)))
            else:
                row = dict(objective=math.inf, requirement=None, margin=math.nan, unit="", margins={})
            out.append(row | dict(scenario=c.scenario.name, base=c.base.scenario.name, faults=len(c.scenario.faults),
                                  error=error, candidate=c))
        return out


@entry
def fuzz(campaign: Campaign, budget: int, *, batch: int | None = None, seed: int | None = None,
         max_faults: int | None = None, kinds=None, shrink_rounds: int = 12, progress=None, controller=None,
         controller_settings=()) -> FuzzReport:
    """Search until a requirement fails or `budget` simulations are spent; shrink the
    first violation. batch, seed, max_faults, kinds: None takes the campaign's [fuzz]
    table (kinds: all the engine has). `controller`, `controller_settings`: the ECS
    under test over the campaign's (as `run_campaign`). `progress(done, budget,
    best_objective)` after every batch."""
    f = campaign.fuzz
    batch = f.batch if batch is None else batch
    seed = f.seed if seed is None else seed
    max_faults = f.max_faults if max_faults is None else max_faults
    kinds = (tuple(f.kinds) or None) if kinds is None else kinds
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"budget: expected a positive number of simulations, got {budget!r}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch: expected a positive integer, got {batch!r}")
    fz = Falsifier(campaign, batch=min(batch, budget), seed=seed, max_faults=max_faults, kinds=kinds,
                   controller=controller, controller_settings=controller_settings)
    t0 = time.perf_counter()
    seen, first = [], None
    while sum(len(h) for h in seen) < budget and first is None:
        left = budget - sum(len(h) for h in seen)
        size = min(fz.batch, left)
        if not seen:
            cands = [fz.random() for _ in range(size)]
        else:
            pool = pd.concat(seen, ignore_index=True).sort_values("objective", kind="stable")
            elite = pool.candidate.tolist()[:max(2, fz.batch // 4)]
            n_rand = max(1, size // 4)
            cands = [fz.random() for _ in range(n_rand)]
            cands += [fz.mutate(elite[int(fz.rng.integers(len(elite)))]) for _ in range(size - n_rand)]
        h = fz.evaluate(cands)
        seen.append(h)
        done = sum(len(x) for x in seen)
        if (h.objective < 0).any():
            first = done
        if progress:
            progress(done, budget, float(pd.concat(seen).objective.min()))
    wall = time.perf_counter() - t0
    history = pd.concat(seen, ignore_index=True)
    report = FuzzReport(campaign=campaign.name, budget=budget, falsified=first is not None,
                        simulations=len(history), first_falsified=first, wall_s=wall,
                        worst=_worst(history), history=history.drop(columns=["candidate", "margins"]),
                        errors=int(history.error.sum()), settings=campaign.settings, ecs=campaign.ecs,
                        controller=fz.under.spec, mode=fz.under.mode)
    if first is not None:
        hit = history[history.objective < 0].sort_values(["faults", "objective"], kind="stable").iloc[0]
        req = next(r for r in campaign.requirements if r.name == hit.requirement)
        t1 = time.perf_counter()
        shrunk, margin, spent = shrink(fz, hit.candidate, req, hit.margin, rounds=shrink_rounds)
        report.requirement, report.counterexample = req, hit.candidate.scenario
        report.shrunk = dataclasses.replace(shrunk.scenario, name=f"{hit.base}_{req.name}"[:128])
        report.margin, report.shrink_simulations = margin, spent
        report.shrink_wall_s = time.perf_counter() - t1
        report.engine = hit.candidate.base.engine
    return report


def _worst(history: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for h in history.itertuples():
        for name, m in h.margins.items():
            rows.append((name, m, h.scenario))
    df = pd.DataFrame(rows, columns=["requirement", "margin", "scenario"])
    if df.empty:
        return df.assign(unit=[])
    df = df.sort_values("margin", kind="stable").drop_duplicates("requirement")
    units = dict(zip(history.requirement, history.unit))
    return df.assign(unit=[units.get(n, "") for n in df.requirement]).reset_index(drop=True)


# ------------------------------------------------------------------------------ shrinking

def _simpler(sp: FaultSpace, f):
    """Simpler versions of one fault: the earliest onset, halfway there, permanent, a
    rounder value (0.1 s grid; values to one significant digit, then 0)."""
    out = []
    length = f.t_off_s - f.t_on_s
    for t in (sp.t_min_s, round(sp.t_min_s + (f.t_on_s - sp.t_min_s) / 2, 1)):
        if t < f.t_on_s:
            out.append(dataclasses.replace(f, t_on_s=t, t_off_s=t + length if math.isfinite(length) else math.inf))
    if math.isfinite(f.t_off_s):
        out.append(dataclasses.replace(f, t_off_s=math.inf))
    for key in ("value", "scale"):
        v = getattr(f, key, None)
        if v is None:
            continue
        simple = 1.0 if key == "scale" else 0.0
        rounder = float(f"{v:.1g}")
        for w in (simple, rounder):
            if w != v and (key != "scale" or w > 0):
                out.append(dataclasses.replace(f, **{key: w}))
    return out


def shrink(fz: Falsifier, cand: Candidate, req: Requirement, margin: float, rounds: int = 12):
    """Greedy delta debugging: every simpler variant (one fault dropped, one fault made
    simpler, seed 0) runs as one batch; the first in that order that still violates `req`
    is kept; until none does. Returns (candidate, its margin, simulations spent)."""
    spent = 0
    for _ in range(rounds):
        faults = list(cand.scenario.faults)
        sp = fz.space(cand.base)
        variants = [faults[:i] + faults[i + 1:] for i in range(len(faults))] if len(faults) > 1 else []
        variants += [faults[:i] + [g] + faults[i + 1:] for i, f in enumerate(faults) for g in _simpler(sp, f)]
        cands = [fz._named(cand.base, v, seed=cand.scenario.seed) for v in variants]
        if cand.scenario.seed != 0:
            cands.append(fz._named(cand.base, faults, seed=0))
        if not cands:
            break
        h = fz.evaluate(cands)
        spent += len(h)
        still = [(c, m[req.name]) for c, m in zip(h.candidate, h.margins) if m.get(req.name, math.inf) < 0]
        if not still:
            break
        cand, margin = still[0]
    return cand, margin, spent


# ------------------------------------------------------------------------------ output

def write_report(report: FuzzReport, out) -> list:
    """out/fuzz.json (the figures), out/history.parquet (every simulated scenario) and, if
    falsified, out/replay.toml; each written atomically. Returns the paths."""
    import json
    from pathlib import Path

    from ..sim.resultfiles import write_atomic, write_parquet
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"campaign": report.campaign, "budget": report.budget, "falsified": report.falsified,
               "simulations": report.simulations, "first_falsified": report.first_falsified,
               "wall_s": round(report.wall_s, 3), "errors": report.errors,
               "worst": report.worst.to_dict(orient="records")}
    paths = []
    if report.falsified:
        summary |= {"requirement": report.requirement.name, "margin": report.margin,
                    "faults_before": len(report.counterexample.faults), "faults_after": len(report.shrunk.faults),
                    "shrink_simulations": report.shrink_simulations, "shrink_wall_s": round(report.shrink_wall_s, 3),
                    "shrunk": scenario_to_table(report.shrunk)}
        write_atomic(out / "replay.toml", report.replay_toml().encode())
        paths.append(out / "replay.toml")
    write_parquet(report.history, out / "history.parquet")
    write_atomic(out / "fuzz.json", json.dumps(summary, indent=1, default=str).encode())
    return paths + [out / "history.parquet", out / "fuzz.json"]
