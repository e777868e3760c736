"""The files of a results directory, read and written the one way every part of the package
uses: atomic writes (a temporary name, then a rename), Parquet with each column's unit in its
metadata, the directory's JSON files and the timeseries dataset read back, each failure one
line naming the file (`RunError`), and the provenance a manifest records (package versions,
git revision). docs/results-format.md describes the files."""
from __future__ import annotations

import itertools
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..units import unit_of


class RunError(ValueError):
    """Bad usage of a results directory, or one that cannot be read or written (exit 2):
    one line naming the file."""


def existing_parent(path) -> Path:
    """The path itself if it exists, else its nearest existing ancestor (what a directory
    about to be made will be made in: its free space, its permissions)."""
    up = Path(path)
    while not up.exists():
        up = up.parent
    return up


def read_json(path) -> dict:
    """A results directory's JSON file (manifest, run.json, done.json), or a RunError
    naming it: missing, unreadable, or not a JSON object (a truncated write)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise RunError(f"{path}: corrupt or unreadable ({_first_line(e)})") from None
    if not isinstance(data, dict):
        raise RunError(f"{path}: corrupt (not a JSON object)")
    return data


def read_parquet(path, **kw) -> pd.DataFrame:
    """A results directory's Parquet file (pandas) or dataset (a directory: pyarrow's
    dataset, read whole), or a RunError naming it."""
    path = Path(path)
    if not path.exists():
        raise RunError(f"{path}: missing")
    try:
        return pq.read_table(path, **kw).to_pandas() if path.is_dir() else pd.read_parquet(path, **kw)
    except (OSError, pa.ArrowException, ValueError) as e:
        raise RunError(f"{path}: corrupt or unreadable Parquet ({_first_line(e)})") from None


def read_units(path) -> dict[str, str]:
    """Each column's unit as its Parquet field metadata (`unit`) gives it, for a results
    directory's Parquet file or dataset (a directory); columns without one are left out.
    A RunError naming the file where it is missing or unreadable."""
    import pyarrow.dataset as ds
    path = Path(path)
    if not path.exists():
        raise RunError(f"{path}: missing")
    try:
        schema = ds.dataset(path, format="parquet").schema if path.is_dir() else pq.read_schema(path)
    except (OSError, pa.ArrowException, ValueError) as e:
        raise RunError(f"{path}: corrupt or unreadable Parquet ({_first_line(e)})") from None
    return {f.name: f.metadata[b"unit"].decode() for f in schema if f.metadata and b"unit" in f.metadata}


def _first_line(e) -> str:
    text = str(e).strip()
    return (text.splitlines()[0][:160] if text else type(e).__name__)


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_parquet(df, path: Path, legend: dict | None = None) -> None:
    """Atomically, with each column's unit in its field metadata and all of them, with the
    table's name, in the schema metadata (key "enginesim": "table", "units", and "codes",
    the `legend` {code column: {code: name}} of its integer-coded columns, where given).
    `df`: a DataFrame, or an iterable of DataFrames with the same columns written one row
    group each (memory then holds one of them at a time)."""
    frames = iter([df] if isinstance(df, pd.DataFrame) else df)
    first = next(frames)
    schema = _schema(pa.Table.from_pandas(first, preserve_index=False), path, legend)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with pq.ParquetWriter(tmp, schema) as w:
        for frame in itertools.chain([first], frames):
            w.write_table(pa.Table.from_pandas(frame, preserve_index=False).cast(schema))
    os.replace(tmp, path)


def _schema(table: pa.Table, path: Path, legend=None) -> pa.Schema:
    units = {c: unit_of(c) for c in table.column_names}
    meta = {"table": "timeseries" if path.parent.name == "timeseries" else path.stem,
            "units": {k: v for k, v in units.items() if v}}
    codes = {c: {str(k): v for k, v in sorted(names.items())} for c, names in (legend or {}).items()
             if c in table.column_names}
    if codes:
        meta["codes"] = codes
    return pa.schema([f.with_metadata({"unit": units[f.name]}) if units[f.name] else f for f in table.schema],
                     metadata={**(table.schema.metadata or {}), b"enginesim": json.dumps(meta).encode()})


def read_legend(path) -> dict:
    """{code column: {code: name}} from the schema metadata of a Parquet file, or of a
    dataset directory's first part (the timeseries); {} where it records none."""
    path = Path(path)
    files = sorted(path.glob("*.parquet")) if path.is_dir() else [path]
    if not files:
        return {}
    try:
        meta = pq.read_schema(files[0]).metadata or {}
        codes = json.loads(meta.get(b"enginesim", b"{}")).get("codes", {})
    except (OSError, pa.ArrowException, ValueError) as e:
        raise RunError(f"{files[0]}: corrupt or unreadable Parquet ({_first_line(e)})") from None
    return {c: {int(k): v for k, v in names.items()} for c, names in codes.items()}


def git_revision() -> str | None:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                           text=True, timeout=5)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def package_versions() -> dict:
    import jax

    from .. import __version__
    return {"enginesim": __version__, "jax": jax.__version__, "numpy": np.__version__, "pandas": pd.__version__,
            "pyarrow": pa.__version__}


def dataset_columns(path) -> list[str]:
    """The columns of a Parquet dataset directory (its first part's), [] without parts."""
    files = sorted(Path(path).glob("*.parquet"))
    if not files:
        return []
    try:
        return pq.read_schema(files[0]).names
    except (OSError, pa.ArrowException) as e:
        raise RunError(f"{files[0]}: corrupt or unreadable Parquet ({_first_line(e)})") from None


def read_timeseries(path: Path, names, columns=None) -> pd.DataFrame:
    """The Parquet dataset in scenario order, then time (parts are written chunk by chunk);
    `columns`: only these (scenario and t_s always)."""
    if columns is not None:
        columns = list(dict.fromkeys(["scenario", "t_s", *columns]))
    df = read_parquet(path, columns=columns) if columns is not None else read_parquet(path)
    order = pd.Categorical(df.scenario, categories=list(names), ordered=True)
    return df.assign(_o=order).sort_values(["_o", "t_s"], kind="stable").drop(columns="_o").reset_index(drop=True)
