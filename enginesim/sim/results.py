"""Results of a run: tables built from the decimated records (`timeseries`, `cycles`,
`events`, `scenarios`, `crank`), written to and read back from a results directory
(docs/results-format.md). Every file is written atomically (`resultfiles`);
`manifest.json` goes last, so a directory with a manifest is complete."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .records import CYCLE_VALUES, signal_order
from .resultfiles import (git_revision, package_versions, read_json, read_legend, read_parquet, read_timeseries,
                          write_atomic, write_parquet)
from .schema import (COLUMN_TYPES, CRANK_KEYS, CYCLE_KEYS, EVENT_COLUMNS, NAME_SUFFIX, NAMED_CODES, RAILS,
                     SCENARIO_COLUMNS, TABLES, TIMESERIES_KEYS)

# records that are not timeseries columns
_NOT_SIGNALS = {"alarms", "relief_open", "failed"}
SCENARIOS_PER_FILE = 64


@dataclasses.dataclass(frozen=True)
class Failure:
    """A scenario stopped: its state went non-finite or unphysical (status "failed", the
    pipeline stage named), or its controller stopped it (status "error", stage
    "controller": a command that was not finite, or the controller's own report)."""
    t_s: float
    stage: str
    detail: str
    status: str = "failed"


def scenario_row(sc, failure: Failure | None = None) -> dict:
    """The scenarios table's row (SCENARIO_COLUMNS) of es.Scenario `sc`; status "ok" unless
    it has a `failure`."""
    return {"scenario": sc.name, "duration_s": sc.duration_s, "crank_deg": sc.initial.crank_deg,
            "speed_rpm": sc.initial.speed_rpm, "seed": sc.seed, "n_faults": len(sc.faults),
            "tags": ",".join(sc.tags), "status": failure.status if failure else "ok",
            "failed_t_s": failure.t_s if failure else math.nan, "failed_stage": failure.stage if failure else "",
            "failed_detail": failure.detail if failure else ""}


def manifest_common(dt_s: float, scenarios) -> dict:
    """What every manifest.json holds (a simulate run's and a campaign's): complete, the
    package versions and git revision, the plant step, and the scenarios' seeds and count."""
    return {"complete": True, "versions": package_versions(), "git_revision": git_revision(), "dt_s": dt_s,
            "seeds": {s.name: s.seed for s in scenarios}, "scenarios": len(scenarios)}


def empty_frame(columns, dtype="float64") -> pd.DataFrame:
    """A table with these columns and no rows, each column of its type (`schema.COLUMN_TYPES`;
    `dtype`, the run's, for the signals), so that its Parquet file has typed columns, not nulls."""
    return pd.DataFrame({c: pd.Series([], dtype=COLUMN_TYPES.get(c, dtype)) for c in columns})


def code_legend(controller) -> dict:
    """{code column: {code: name}} of the status codes a controller names
    (`schema.NAMED_CODES`: `ecs_mode` by its `mode_names`, `fuel_mode` by its
    `fuel_mode_names`); a code it declares no names for is left out."""
    out = {}
    for column, attr in NAMED_CODES.items():
        names = getattr(controller, attr, None) or {}
        if names:
            out[column] = {int(k): str(v) for k, v in dict(names).items()}
    return out


def with_names(frame: pd.DataFrame, legend: dict) -> pd.DataFrame:
    """`frame` with a `<code>_name` column right after each code column of `legend` that it
    has ({code column: {code: name}}): a categorical (an Arrow dictionary column) whose
    categories are the legend's names in code order, so every part of a dataset has the
    same; a code the legend lacks is named by its number, a missing one (NaN) by none."""
    if not any(code in frame.columns and code + NAME_SUFFIX not in frame.columns for code in legend):
        return frame
    return pd.DataFrame(named_columns(dict(frame.items()), legend), index=frame.index)


def named_columns(columns: dict, legend: dict) -> dict:
    """`with_names` on {column: values}: the same columns, each code column of `legend`
    followed by its `<code>_name` categorical. A chunk's table is built from this in one
    go (a frame built, widened and reordered copied every column twice)."""
    out = {}
    for col, v in columns.items():
        out[col] = v
        names = legend.get(col)
        if names is None or col + NAME_SUFFIX in columns:
            continue
        v = np.asarray(v)
        finite = np.isfinite(v) if v.dtype.kind == "f" else np.ones(v.shape, bool)
        ints = np.where(finite, v, 0).astype(np.int64)
        label = {**names, **{int(k): str(int(k)) for k in np.unique(ints[finite]) if int(k) not in names}}
        cats = list(dict.fromkeys([names[k] for k in sorted(names)] + [label[k] for k in sorted(label)]))
        keys = np.array(sorted(label), np.int64)
        index = np.array([cats.index(label[k]) for k in keys], np.int64)
        where = index[np.searchsorted(keys, ints)] if len(v) else np.zeros(0, np.int64)
        out[col + NAME_SUFFIX] = pd.Categorical.from_codes(np.where(finite, where, -1), categories=cats)  # no code: no name
    return out


def final_names(timeseries: pd.DataFrame) -> dict:
    """{scenario: {code column: name}}: the names of the integer-coded columns (`ecs_mode`,
    `fuel_mode`: their `<code>_name` columns) at each scenario's last row, the modes it
    ended in; {} per scenario where the controller names no codes."""
    cols = [c for c in NAMED_CODES if c + NAME_SUFFIX in timeseries.columns]
    if not len(timeseries):
        return {}
    last = timeseries.groupby("scenario", sort=False, observed=True).tail(1)
    return {r[0]: {c: str(v) for c, v in zip(cols, r[1:])}
            for r in last[["scenario", *(c + NAME_SUFFIX for c in cols)]].itertuples(index=False)}


class _Tables:
    """The table API shared by fresh and stored results."""

    def scenarios(self) -> pd.DataFrame:
        return self.table("scenarios")

    def timeseries(self) -> pd.DataFrame:
        """scenario, t_s, one column per signal (per cylinder/pump: `<name>_<i>`), each
        scenario up to its own duration (or its failure)."""
        return self.table("timeseries")

    def cycles(self) -> pd.DataFrame:
        """Per scenario and revolution: as the ECS's signal processor reports them
        pmax_bar_<i>, pmax_deg_<i>, imep_bar_<i>; from the plant fuel_g_<i> (injected, gas
        admitted), burned_g_<i>, air_g_<i> (fresh air trapped at closing), lambda_<i> and
        exh_out_t_c_<i> (mass-mean exhaust valve outflow temperature) and wall_heat_kj_<i>
        (heat lost to the walls)."""
        return self.table("cycles")

    def events(self) -> pd.DataFrame:
        """scenario, t_s, source (scenario, rcs, ecs, plant, driver), code, state (on/off
        or empty), detail; in time order per scenario."""
        return self.table("events")

    def crank(self) -> pd.DataFrame:
        """Crank-angle resolved records of the requested windows: scenario, window, step,
        t_s and the window's signals at every plant step."""
        return self.table("crank")

    @property
    def failed(self) -> list[str]:
        """The scenarios that were stopped: the plant went wrong (status failed) or the
        controller stopped them (status error)."""
        s = self.scenarios()
        return list(s.scenario[s.status != "ok"])

    def write(self, path) -> Path:
        """Write the results directory; returns its path."""
        out = Path(path)
        streamed = getattr(getattr(self, "sink", None), "out", None)
        if streamed is None or streamed.resolve() != out.resolve():
            (out / "timeseries").mkdir(parents=True, exist_ok=True)
            ts = self.timeseries()
            names = list(self.scenarios().scenario)
            for old in (out / "timeseries").glob("part-*.parquet"):
                old.unlink()
            for k in range(0, max(len(names), 1), SCENARIOS_PER_FILE):
                part = ts[ts.scenario.isin(names[k:k + SCENARIOS_PER_FILE])]
                write_parquet(part, out / "timeseries" / f"part-{k // SCENARIOS_PER_FILE:05d}.parquet",
                              legend=self.legend())
        for name in TABLES:
            # the cycles table of a long run is written a group of scenarios at a time
            streamed = name == "cycles" and hasattr(self, "_cycles_parts") and name not in self._cache
            write_parquet(self._cycles_parts() if streamed else self.table(name), out / f"{name}.parquet")
        write_atomic(out / "manifest.json", json.dumps(self.manifest(), indent=2, default=str).encode())
        return out


def column_names(name: str, width: int | None) -> list[str]:
    """A record's timeseries columns: `name`, or `name_<i>` (1-based) per cylinder/pump."""
    return [name] if width is None else [f"{name}_{j + 1}" for j in range(width)]


def timeseries_columns(shapes: dict) -> list[str]:
    """The timeseries columns of per-scenario record shapes {name: shape}, in table order."""
    out = []
    for k in signal_order(shapes):
        if k not in _NOT_SIGNALS:
            out += column_names(k, shapes[k][0] if len(shapes[k]) else None)
    return out


class RecordSink:
    """Takes a run's records chunk by chunk, so memory does not grow with the horizon: the
    timeseries rows of each chunk are kept as one frame, or, with `out`, written at once as
    a Parquet part under out/timeseries/ and dropped; the ECS mode/alarm and relief-valve
    flags become event rows at their edges, carried across chunks. Rows after a scenario's
    duration or its failure are not kept."""

    def __init__(self, names, duration_s, alarm_names=(), mode_names=None, out=None, part="part", legend=None):
        """`legend`: {code column: {code: name}} (`code_legend`): a name column beside each."""
        self.names, self.duration_s = tuple(names), np.asarray(duration_s, float)
        self.alarm_names, self.mode_names = tuple(alarm_names), dict(mode_names or {})
        self.legend = dict(legend or {})
        self.scenario_dtype = pd.CategoricalDtype(self.names)     # validated once, not per chunk
        self.out = Path(out) if out is not None else None
        self.part = part
        self.frames, self.event_rows, self.parts = [], [], 0
        n = len(self.names)
        self.last_mode = np.full(n, np.iinfo(np.int64).min)
        self.last_alarms, self.last_relief = None, np.zeros((n, len(RAILS)), bool)
        if self.out is not None:
            (self.out / "timeseries").mkdir(parents=True, exist_ok=True)
            for old in (self.out / "timeseries").glob(f"{part}-*.parquet"):
                old.unlink()

    def add(self, t_s, records, offset=0):
        """t_s (T,), records {name: (B, T, ...)} for this chunk of the B real scenarios from
        `offset` on (a sub-batch)."""
        dur = self.duration_s[offset:offset + records["failed"].shape[0]]
        keep = (t_s[None, :] <= dur[:, None] + 1e-9) & ~np.asarray(records["failed"], bool)
        cols = {}
        for k in signal_order(records):
            v = records[k]
            if k not in _NOT_SIGNALS:
                names = column_names(k, None if v.ndim == 2 else v.shape[2])
                cols.update({c: v if v.ndim == 2 else v[:, :, j] for j, c in enumerate(names)})
        rows = np.nonzero(keep)
        frame = pd.DataFrame(named_columns({"scenario": pd.Categorical.from_codes(rows[0] + offset,
                                                                                  dtype=self.scenario_dtype),
                                            "t_s": t_s[rows[1]], **{k: v[rows] for k, v in cols.items()}}, self.legend))
        if self.out is not None:
            write_parquet(frame.assign(scenario=frame.scenario.astype(str)),
                          self.out / "timeseries" / f"{self.part}-{self.parts:05d}.parquet", legend=self.legend)
        else:
            self.frames.append(frame)
        self.parts += 1
        self._edges(t_s, records, keep, offset)

    def _edges(self, t_s, records, keep, offset):
        """Event rows where the ECS mode, an alarm or a relief valve changes between kept
        records (or from the chunk before), in the order (scenario, mode/alarms/relief,
        record, flag), for the whole chunk at once (a loop over the scenarios is slow
        enough to show in a fused run's time)."""
        rows = slice(offset, offset + keep.shape[0])
        on_off = lambda v: "on" if v else "off"
        # per kind: source, code of flag j, state and detail of a value, flags (B, T, N), their last values
        kinds = []
        if "ecs_mode" in records:
            kinds.append(("ecs", lambda j: "mode", lambda v: "", lambda v: self.mode_names.get(int(v), str(int(v))),
                          np.asarray(records["ecs_mode"], np.int64)[:, :, None], self.last_mode[:, None]))
        if "alarms" in records:
            a = np.asarray(records["alarms"], bool)
            if self.last_alarms is None:
                self.last_alarms = np.zeros((len(self.names), a.shape[2]), bool)
            kinds.append(("ecs", lambda j: self.alarm_names[j] if j < len(self.alarm_names) else f"alarm_{j}",
                          on_off, lambda v: "", a, self.last_alarms))
        kinds.append(("plant", lambda j: f"relief_valve_{RAILS[j]}_rail", on_off, lambda v: "",
                      np.asarray(records["relief_open"], bool).reshape(*keep.shape, -1), self.last_relief))
        found = []
        for k, (*_, flags, last) in enumerate(kinds):
            b, r, j, after = _changes(flags, keep, last[rows])
            last[rows] = after          # a view of the sink's own array (last_mode's too)
            found.append(np.stack([b, np.full_like(b, k), r, j]))
        found = np.concatenate(found, axis=1)
        for b, k, r, j in found[:, np.lexsort(found[::-1])].T:
            source, code, state, detail, flags, _ = kinds[k]
            v = flags[b, r, j]
            self.event_rows.append({"scenario": self.names[b + offset], "t_s": float(t_s[r]), "source": source,
                                    "code": code(j), "state": state(v), "detail": detail(v)})

    def timeseries(self) -> pd.DataFrame:
        if self.out is not None:
            return read_timeseries(self.out / "timeseries", self.names)
        if not self.frames:
            return empty_frame(TIMESERIES_KEYS)
        df = pd.concat(self.frames, ignore_index=True)
        df = df.sort_values(["scenario", "t_s"], kind="stable").reset_index(drop=True)
        df["scenario"] = df.scenario.astype(str)
        for code in self.legend:        # parts that named codes the legend lacks: categories differ
            if code + NAME_SUFFIX in df.columns and not isinstance(df[code + NAME_SUFFIX].dtype, pd.CategoricalDtype):
                df[code + NAME_SUFFIX] = df[code + NAME_SUFFIX].astype("category")
        return df


class Results(_Tables):
    """A run: its records as taken by a `RecordSink`, per scenario its complete cycles
    (cycle numbers, (N, C, 4) pmax bar, pmax deg, IMEP bar, completion time), failures,
    crank-angle window buffers and the controller's alarm and mode names."""

    def __init__(self, spec, batch, sink: RecordSink, *, dt_s, cycles, failures=None, windows=(), alarm_names=(),
                 mode_names=None, run=None, campaign=None):
        self.spec, self.batch, self.sink, self.dt_s = spec, batch, sink, dt_s
        self.failures = failures or {}
        self.cycle_rows = cycles
        self.windows = list(windows)
        self.alarm_names, self.mode_names = tuple(alarm_names), dict(mode_names or {})
        self.run, self.campaign = dict(run or {}), campaign
        self._cache = {}

    @property
    def names(self):
        return self.batch.names

    def legend(self) -> dict:
        """{code column: {code: name}} of the timeseries' integer-coded columns."""
        return dict(self.sink.legend)

    def table(self, name: str) -> pd.DataFrame:
        """One table by name ("scenarios", "timeseries", "cycles", "events", "crank"), a copy."""
        if name not in self._cache:
            self._cache[name] = getattr(self, f"_build_{name}")()
        return self._cache[name].copy()

    def _end(self, b):
        """Last recorded time of scenario b: its duration, or where it failed."""
        end = float(self.batch.duration_s[b])
        f = self.failures.get(self.names[b])
        return min(end, f.t_s) if f else end

    def _build_scenarios(self):
        return pd.DataFrame([scenario_row(x, self.failures.get(x.name)) for x in self.batch.scenarios],
                            columns=list(SCENARIO_COLUMNS))

    def _build_timeseries(self):
        return self.sink.timeseries()

    def _build_cycles(self):
        return pd.concat(list(self._cycles_parts()), ignore_index=True)

    def _cycles_parts(self):
        """The cycles table in row groups of SCENARIOS_PER_FILE scenarios."""
        for k in range(0, max(len(self.names), 1), SCENARIOS_PER_FILE):
            yield self._cycle_frame(range(k, min(k + SCENARIOS_PER_FILE, len(self.names))))

    def _cycle_frame(self, scenarios):
        cols = list(CYCLE_KEYS) + [f"{k}_{j + 1}" for k in CYCLE_VALUES
                                               for j in range(self.spec.n_cyl)]
        frames = [] if len(scenarios) else [empty_frame(cols, self.run.get("dtype", "float64"))]
        for b in scenarios:
            name = self.names[b]
            ns, v = self.cycle_rows[b]       # the run's dtype, as the timeseries' signals
            # when the last cylinder completed it (a time: float64, as the timeseries' t_s)
            t = v[:, :, -1].max(axis=1).astype(np.float64) if len(ns) else np.zeros(0)
            keep = t <= self._end(b) + 1e-9
            data = {"scenario": name, "cycle": ns[keep], "t_s": t[keep]}
            for i, k in enumerate(CYCLE_VALUES):
                data.update({f"{k}_{j + 1}": v[keep, j, i] for j in range(self.spec.n_cyl)})
            frames.append(pd.DataFrame(data, columns=cols))
        return pd.concat(frames, ignore_index=True)

    def _build_events(self):
        rows = []
        add = lambda name, t, source, code, state="", detail="": rows.append(
            {"scenario": name, "t_s": float(t), "source": source, "code": code, "state": state, "detail": detail})
        for b, sc in enumerate(self.batch.scenarios):
            end = self._end(b)
            for f in sc.faults:
                add(sc.name, f.t_on_s, "scenario", type(f).__name__, "on", _describe(f))
                if math.isfinite(getattr(f, "t_off_s", math.inf)) and f.t_off_s <= end:
                    add(sc.name, f.t_off_s, "scenario", type(f).__name__, "off", _describe(f))
            for c in sc.commands:
                if c.t_s <= end:
                    add(sc.name, c.t_s, "rcs", "command", "", _describe(c, skip=("t_s",)))
            if sc.name in self.failures:
                f = self.failures[sc.name]
                add(sc.name, f.t_s, "driver", "scenario_failed", "on", f"{f.stage}: {f.detail}")
        rows += self.sink.event_rows
        df = pd.DataFrame(rows, columns=list(EVENT_COLUMNS))
        order = {n: i for i, n in enumerate(self.names)}
        return (df.assign(_o=df.scenario.map(order)).sort_values(["_o", "t_s"], kind="stable")
                .drop(columns="_o").reset_index(drop=True))

    def _build_crank(self):
        frames = []
        for k, (w, buf) in enumerate(self.windows):
            start = round(w.t_on_s / self.dt_s)
            steps = start + 1 + np.arange(buf.shape[1])
            cols, i = {}, 0
            one = _signal_widths(self.spec)
            for sig in w.signals:
                n = one[sig]
                names = [sig] if n == 1 else [f"{sig}_{j + 1}" for j in range(n)]
                for j, col in enumerate(names):
                    cols[col] = buf[:, :, i + j]
                i += n
            for b, name in enumerate(self.names):
                if w.scenarios is not None and name not in w.scenarios:
                    continue
                keep = steps * self.dt_s <= self._end(b) + 1e-9
                frames.append(pd.DataFrame({"scenario": name, "window": k, "step": steps[keep],
                                            "t_s": steps[keep] * self.dt_s, **{c: v[b, keep] for c, v in cols.items()}}))
        if not frames:
            return empty_frame(CRANK_KEYS)
        return pd.concat(frames, ignore_index=True)

    def manifest(self) -> dict:
        return {**manifest_common(self.dt_s, self.batch.scenarios), "campaign": self.campaign,
                "engine": self.spec.name, "engine_hash": self.spec.digest(), **self.run,
                "failed": sorted(self.failures), "alarm_names": list(self.alarm_names),
                "windows": [dataclasses.asdict(w) for w, _ in self.windows]}


def _signal_widths(spec) -> dict:
    c = spec.n_cyl
    return {"crank_deg": 1, "speed_rpm": 1, "rail_p_bar": 1, "p_cyl_bar": c, "v_cyl_l": c, "t_cyl_k": c,
            "heat_rate_kw": c}


def _changes(flags, keep, last):
    """Where kept records change. flags (B, T, N), keep (B, T), last (B, N) the flags
    before the chunk: (b, r, j) of each flag that differs at a kept record from the kept
    record before it (or from `last`), row-major; and the flags after the chunk."""
    b_n, t_n = keep.shape
    upto = np.maximum.accumulate(np.where(keep, np.arange(t_n), -1), axis=1)   # last kept at or before r
    before = np.concatenate([np.full((b_n, 1), -1), upto[:, :-1]], axis=1)
    prev = np.take_along_axis(flags, np.maximum(before, 0)[:, :, None], axis=1)
    prev = np.where((before >= 0)[:, :, None], prev, last[:, None, :])
    b, r, j = np.nonzero((flags != prev) & keep[:, :, None])
    seen = upto[:, -1] >= 0
    after = np.array(last, copy=True)
    after[seen] = flags[seen, upto[seen, -1]]
    return b, r, j, after


def _describe(obj, skip=("t_on_s", "t_off_s")) -> str:
    return ", ".join(f"{f.name}={getattr(obj, f.name)}" for f in dataclasses.fields(obj)
                     if f.name not in skip and getattr(obj, f.name) is not None)


class StoredResults(_Tables):
    """A results directory read back (`es.open_results`)."""

    def __init__(self, path):
        self.path = Path(path)
        m = self.path / "manifest.json"
        if not m.is_file():
            raise FileNotFoundError(f"{self.path}: not a complete results directory (no manifest.json)")
        self._manifest = read_json(m)

    def manifest(self) -> dict:
        return dict(self._manifest)

    def legend(self) -> dict:
        """{code column: {code: name}} of the timeseries' integer-coded columns, as stored."""
        return read_legend(self.path / "timeseries")

    def table(self, name: str) -> pd.DataFrame:
        """One table by name ("scenarios", "timeseries", "cycles", "events", "crank"), read."""
        if name == "timeseries":
            return read_timeseries(self.path / "timeseries", list(self.scenarios().scenario))
        return read_parquet(self.path / f"{name}.parquet")


def open_results(path) -> StoredResults:
    return StoredResults(path)
