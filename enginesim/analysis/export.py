"""`enginesim export DIR`: each scenario of a results directory as one MDF4 file (`.mf4`, for
MDF viewers: asammdf's GUI, CANape and others) or as a few CSV files, with the Parquet
tables' values, column names and units as they are. docs/export.md describes the files.
Every input is checked and every table read before anything is written, so bad input
writes nothing; each file is written atomically (a temporary name, then a rename)."""
from __future__ import annotations

import hashlib
import importlib.util
import io
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
import pandas as pd

from . import AnalysisError, match_scenarios
from ..sim.resultfiles import existing_parent, read_json, read_parquet, read_units, write_atomic
from ..sim.schema import NAME_SUFFIX, NAMED_CODES

FORMATS = ("mdf4", "csv")
# the integer codes recorded in the timeseries (schema.NAMED_CODES) and the manifest's
# names for them (`controller_names`): an MDF channel shows the name (a value-to-text
# conversion), so their `<code>_name` columns are not channels of their own
NAME_COLUMNS = {code + NAME_SUFFIX for code in NAMED_CODES}
_SAFE = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]*")


def file_stem(name: str) -> str:
    """A scenario's name as a file name: the name itself where it is at most 100 letters,
    digits, `_`, `-` and `.` (not first); otherwise every run of other characters replaced
    by `_`, cut to 80 characters, and `-` and the first 8 hex digits of the name's SHA-1
    appended, so that two scenarios of a run never share a file."""
    if len(name) <= 100 and _SAFE.fullmatch(name):
        return name
    safe = re.sub(r"[^A-Za-z0-9_.\-]+", "_", name).lstrip(".")[:80]
    return f"{safe}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"


@dataclass(frozen=True)
class ScenarioTables:
    """One scenario's rows of each table (without the `scenario` column), its row of
    scenarios.parquet, and the run's manifest and column units."""
    name: str
    row: dict
    timeseries: pd.DataFrame
    cycles: pd.DataFrame
    crank: pd.DataFrame
    events: pd.DataFrame
    verdicts: pd.DataFrame | None       # None: the results were never judged
    manifest: dict
    units: dict

    def header(self) -> dict:
        """What identifies the scenario's run (the MDF header's properties, the CSV
        header file): campaign, campaign_hash, scenario, seed, scenario_hash, engine,
        engine_hash, status, dtype, enginesim (its version), git_revision; those the
        results do not record are left out."""
        m, r = self.manifest, self.row
        items = {"campaign": m.get("campaign"), "campaign_hash": m.get("campaign_hash"), "scenario": self.name,
                 "seed": r.get("seed"), "scenario_hash": r.get("scenario_hash"),
                 "engine": r.get("engine", m.get("engine")), "engine_hash": r.get("engine_hash", m.get("engine_hash")),
                 "status": r.get("status"), "dtype": m.get("dtype"),
                 "enginesim": (m.get("versions") or {}).get("enginesim"), "git_revision": m.get("git_revision")}
        return {k: str(v) for k, v in items.items() if v is not None and not (isinstance(v, float) and np.isnan(v))}

    def description(self) -> str:
        h = self.header()
        text = f"enginesim results of scenario {self.name}"
        if "campaign" in h:
            text += f" (campaign {h['campaign']})"
        text += f", status {h.get('status', 'unknown')}"
        if self.verdicts is not None:
            counts = self.verdicts.verdict.value_counts()
            text += "; verdicts: " + (", ".join(f"{n} {v}" for v, n in counts.items()) or "none")
        return text


def export(results, fmt: str = "mdf4", out=None, *, scenarios=None) -> list[Path]:
    """Write each selected scenario (fnmatch `scenarios` patterns, default all) of the
    results directory `results` into `out` (default DIR/export): for "mdf4" one
    `<stem>.mf4`, for "csv" `<stem>.<table>.csv` files (`file_stem`). Returns the paths
    written, in run order. AnalysisError or RunError (one line, nothing written) for a
    path that is not a results directory, an unknown format, a pattern that matches no
    scenario, an output that cannot be written, a table that cannot be read, or asammdf
    missing for "mdf4"."""
    path = Path(results)
    if not (path / "manifest.json").is_file():
        raise AnalysisError(f"{path}: not a results directory (no manifest.json)")
    if fmt not in FORMATS:
        raise AnalysisError(f"--format: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    if fmt == "mdf4":
        if importlib.util.find_spec("asammdf") is None:
            raise AnalysisError("--format mdf4: needs asammdf (pip install 'enginesim[mdf]')")
    manifest = read_json(path / "manifest.json")
    sc = read_parquet(path / "scenarios.parquet")
    names = match_scenarios(sc.scenario, scenarios)
    out = Path(out) if out is not None else path / "export"
    if out.exists() and not out.is_dir():
        raise AnalysisError(f"{out}: is a file; --out names the directory to write into")
    up = existing_parent(out)
    if not up.is_dir() or not os.access(up, os.W_OK):
        raise AnalysisError(f"{out}: cannot be written ({up} is {'a file' if not up.is_dir() else 'not writable'})")
    selected = read_scenarios(path, names, sc, manifest)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for s in selected:
        written += write_mdf(s, out / f"{file_stem(s.name)}.mf4") if fmt == "mdf4" else write_csv(s, out)
    return written


def read_scenarios(path: Path, names, scenarios: pd.DataFrame, manifest: dict) -> list[ScenarioTables]:
    """The selected scenarios' rows of every table of the results directory `path`, each
    table read once (of the timeseries dataset only the selected scenarios), sorted by time
    (crank rows by window and step)."""
    keep = [("scenario", "in", list(names))]
    units = {}
    tables = {}
    for table, file in (("timeseries", "timeseries"), ("cycles", "cycles.parquet"), ("crank", "crank.parquet"),
                        ("events", "events.parquet"), ("verdicts", "verdicts.parquet")):
        if table == "verdicts" and not (path / file).is_file():
            continue
        units[table] = read_units(path / file)
        # the timeseries read only for the selected scenarios; the other tables are small
        # (and an empty one has a null-typed scenario column that cannot be filtered)
        df = read_parquet(path / file, filters=keep) if table == "timeseries" else read_parquet(path / file)
        tables[table] = {n: g.drop(columns="scenario").reset_index(drop=True)
                         for n, g in df.groupby(df.scenario.astype(str), sort=False)}, df.columns.drop("scenario")
    rows = {r["scenario"]: r for r in scenarios.to_dict("records")}

    def rows_of(table, name, by):
        groups, columns = tables[table]
        g = groups.get(name, pd.DataFrame(columns=columns))
        return g.sort_values(by, kind="stable").reset_index(drop=True) if by else g

    return [ScenarioTables(name=n, row=rows[n], timeseries=rows_of("timeseries", n, ["t_s"]),
                           cycles=rows_of("cycles", n, ["t_s"]), crank=rows_of("crank", n, ["window", "step"]),
                           events=rows_of("events", n, ["t_s"]),
                           verdicts=rows_of("verdicts", n, None) if "verdicts" in tables else None,
                           manifest=manifest, units=units)
            for n in names]


# ------------------------------------------------------------------------------ MDF4

def channel_groups(s: ScenarioTables) -> list[tuple[str, str, pd.DataFrame, dict]]:
    """The MDF channel groups of a scenario, each (acquisition name, comment, rows with
    `t_s` and the channels, units): `timeseries`, `cycles` (on the cycle time base) and
    one `crank window <i>` per crank-angle window recorded (its plant steps, `step` a
    channel); a table without rows for the scenario gives no group."""
    out = []
    if len(s.timeseries):
        out.append(("timeseries", "the decimated signals (timeseries/)", s.timeseries, s.units["timeseries"]))
    if len(s.cycles):
        out.append(("cycles", "per revolution: the signal processor's and the plant's values (cycles.parquet)",
                    s.cycles, s.units["cycles"]))
    for w, rows in s.crank.groupby("window", sort=True):
        out.append((f"crank window {int(w)}", "every plant step of a crank-angle window (crank.parquet)",
                    rows.drop(columns="window"), s.units["crank"]))
    return out


def mdf_events(s: ScenarioTables) -> list[tuple[float, str, str]]:
    """The MDF events of a scenario, each (t_s, name, comment), in time order: per row of
    events.parquet the name `code`, then ` state` and `: detail` where not empty, and the
    comment its `source`; then per verdict the name `requirement: verdict` and the comment
    `kind signal, margin M unit: message`, at its `t_s`, or at the scenario's end where the
    verdict names no time (a `never` that held)."""
    ev = [(float(r.t_s), f"{r.code}{' ' + r.state if r.state else ''}{': ' + r.detail if r.detail else ''}",
           str(r.source)) for r in s.events.itertuples(index=False)]
    end = float(s.timeseries.t_s.max()) if len(s.timeseries) else float(s.row.get("duration_s", 0.0))
    for r in (s.verdicts.itertuples(index=False) if s.verdicts is not None else ()):
        t = float(r.t_s) if np.isfinite(r.t_s) else end
        ev.append((t, f"{r.requirement}: {r.verdict}", f"{r.kind} {r.signal}, margin {r.margin:g} {r.unit}: {r.message}"))
    return sorted(ev, key=lambda e: e[0])


def header_comment(s: ScenarioTables) -> str:
    """The MDF4 file comment (an `HDcomment` XML): the description, and `header()` as
    common properties with `author` enginesim, `project` the campaign and `subject` the
    scenario (the fields MDF viewers show)."""
    h = s.header()
    root = ET.Element("HDcomment")
    ET.SubElement(root, "TX").text = s.description()
    common = ET.SubElement(root, "common_properties")
    props = {"author": "enginesim", "project": h.get("campaign", ""), "subject": s.name, **h}
    for k, v in props.items():
        ET.SubElement(common, "e", name=k).text = v
    return ET.tostring(root, encoding="unicode")


def write_mdf(s: ScenarioTables, path: Path) -> list[Path]:
    """One scenario as an MDF 4.10 file at `path`: `channel_groups` (master channel `t_s`,
    s; every other column but the mode name columns a channel with its name, dtype and unit, `ecs_mode` and
    `fuel_mode` with their names as a value-to-text conversion), `mdf_events` and
    `header_comment`; the header's start time is the run's start."""
    from asammdf import MDF, Signal
    from asammdf.blocks import v4_constants as v4c
    from asammdf.blocks.v4_blocks import EventBlock
    mdf = MDF(version="4.10")
    mdf.header.comment = header_comment(s)
    if s.manifest.get("started"):
        mdf.header.start_time = datetime.fromisoformat(s.manifest["started"])
    names = s.manifest.get("controller_names") or {}
    for acq_name, comment, rows, units in channel_groups(s):
        t = rows.t_s.to_numpy(np.float64)
        signals = []
        for c in rows.columns.drop(["t_s", *NAME_COLUMNS], errors="ignore"):
            codes = names.get(NAMED_CODES.get(c)) or {}
            conversion = None
            if codes:
                conversion = {"default": b""}
                for i, (k, v) in enumerate(sorted(codes.items(), key=lambda kv: int(kv[0]))):
                    conversion |= {f"val_{i}": int(k), f"text_{i}": str(v).encode()}
            signals.append(Signal(rows[c].to_numpy(), t, unit=units.get(c, ""), name=c, conversion=conversion,
                                  master_metadata=("t_s", v4c.SYNC_TYPE_TIME)))
        mdf.append(signals, acq_name=acq_name, comment=comment, common_timebase=True)
    for t, name, comment in mdf_events(s):
        ev = EventBlock(event_type=v4c.EVENT_TYPE_MARKER, sync_type=v4c.EVENT_SYNC_TYPE_S,
                        range_type=v4c.EVENT_RANGE_TYPE_POINT, cause=v4c.EVENT_CAUSE_TOOL)
        ev.name, ev.comment, ev.value = name, comment, t
        mdf.events.append(ev)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.mf4")
    try:
        saved = mdf.save(tmp, overwrite=True)
        os.replace(saved, path)
    finally:
        mdf.close()
        tmp.unlink(missing_ok=True)
    return [path]


# ------------------------------------------------------------------------------ CSV

def csv_header(name: str, unit: str) -> str:
    """A CSV column's header: `name [unit]`, or the name alone where it has no unit."""
    return f"{name} [{unit}]" if unit else name


def write_csv(s: ScenarioTables, out: Path) -> list[Path]:
    """One scenario as CSV files in `out`, named `<stem>.<table>.csv` (`file_stem`), one
    header row (`csv_header`) and the Parquet values (floats as their shortest repr, so
    they read back exactly): `header` (key, value: `header()`), `timeseries`, `cycles`,
    `crank` (where a window was recorded; `window` a column), `events` and `verdicts`
    (where the results were judged)."""
    stem = file_stem(s.name)
    header = pd.DataFrame(list(s.header().items()), columns=["key", "value"])
    parts = [("header", header, {}), ("timeseries", s.timeseries, s.units["timeseries"]),
             ("cycles", s.cycles, s.units["cycles"])]
    if len(s.crank):
        parts.append(("crank", s.crank, s.units["crank"]))
    parts.append(("events", s.events, s.units["events"]))
    if s.verdicts is not None:
        parts.append(("verdicts", s.verdicts, s.units["verdicts"]))
    written = []
    for table, df, units in parts:
        buf = io.StringIO()
        df.rename(columns={c: csv_header(c, units.get(c, "")) for c in df.columns}).to_csv(buf, index=False,
                                                                                           lineterminator="\n")
        path = out / f"{stem}.{table}.csv"
        write_atomic(path, buf.getvalue().encode())
        written.append(path)
    return written

