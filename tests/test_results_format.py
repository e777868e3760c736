"""The results directory as docs/results-format.md and the README describe it: every table's
columns and units as documented (both ways, `<name>_<i>` per cylinder), every file and JSON
key described, the signals in the run's dtype, typed columns in a table without rows, the
ECS and fuel mode codes with their names beside them and their legend in the schema, and
the README's reading examples (pandas, duckdb, polars) run against a results directory.
One campaign run (tests/sweep_results.py's tiny sweep, shared with the plot and report
tests) and the golden directory's crank window; nothing else is simulated."""
import glob
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from enginesim.ecs.dualfuel import FUEL_MODE_NAMES
from enginesim.ecs.sequence import MODE_NAMES
from enginesim.sim.records import RESOLVED_SIGNALS
from enginesim.sim.resultfiles import read_legend
from enginesim.sim.results import code_legend, with_names

from sweep_results import tiny_results

ROOT = Path(__file__).parents[1]
DOC = (ROOT / "docs" / "results-format.md").read_text()
GOLDEN_CRANK = ROOT / "tests" / "data" / "golden" / "fused" / "crank.parquet"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


def sections(text: str) -> dict:
    """{heading: body} of the doc's `## ` sections."""
    parts = re.split(r"^## (.+)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def documented(section: str) -> dict:
    """{column pattern (a regex): unit} of the first `| column | unit | meaning |` table."""
    out, inside = {}, False
    for line in section.splitlines():
        if line.startswith("| column | unit |"):
            inside = True
            continue
        if inside and line.startswith("|---"):
            continue
        if inside and not line.startswith("|"):
            break
        if inside:
            cells = [c.strip() for c in line.strip("|").split("|")]
            for name in re.findall(r"`([^`]+)`", cells[0]):
                out[re.escape(name).replace(re.escape("<i>"), r"\d+")] = cells[1]
    return out


def match(columns, doc: dict, where: str):
    """Every written column is documented once, with its unit; returns the patterns seen."""
    seen = set()
    for c, unit in columns.items():
        hits = [p for p in doc if re.fullmatch(p, c)]
        assert len(hits) == 1, f"{where}: column {c!r} documented {len(hits)} times"
        assert doc[hits[0]] == unit, f"{where}: {c}: the doc says unit {doc[hits[0]]!r}, the file {unit!r}"
        seen.add(hits[0])
    return seen


def units(path) -> dict:
    """{column: unit} as the Parquet file's field metadata has them."""
    schema = pq.read_schema(path)
    return {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}


TABLES = {"scenarios": "scenarios.parquet", "cycles": "cycles.parquet", "events": "events.parquet",
          "verdicts": "verdicts.parquet", "timeseries": "timeseries/*.parquet"}


def test_every_table_and_column_written_is_documented_with_its_unit_and_back(tiny):
    docs = sections(DOC)
    for table, pattern in TABLES.items():
        doc = documented(docs[pattern.split("*")[0] if table == "timeseries" else pattern])
        assert doc, table
        path = sorted(glob.glob(str(tiny / pattern)))[0]
        seen = match(units(path), doc, table)
        assert seen == set(doc), f"{table}: documented but not written: {sorted(set(doc) - seen)}"
    # crank: the keys always (a campaign records no window), the signals those a window
    # recorded (the golden run's: crank_deg, p_cyl_bar, v_cyl_l); the doc lists every one
    doc = documented(docs["crank.parquet"])
    seen = match(units(tiny / "crank.parquet"), doc, "crank") | match(units(GOLDEN_CRANK), doc, "crank")
    assert {"scenario", "window", "step", "t_s", "crank_deg", r"p_cyl_bar_\d+", r"v_cyl_l_\d+"} <= seen
    assert {p.removesuffix(r"_\d+") for p in doc} - {"scenario", "window", "step", "t_s"} == set(RESOLVED_SIGNALS)


def test_every_file_and_json_key_is_described(tiny):
    docs = sections(DOC)
    files = set(re.findall(r"^\| `([^`]+)` \|", DOC.split("## ")[0], flags=re.M))
    written = {p.name + ("/" if p.is_dir() else "") for p in tiny.iterdir()}
    assert {f.replace("<hash>/", "") for f in files} == written
    named = lambda heading: set(re.findall(r"`([^`]+)`", docs[heading]))
    assert set(json.loads((tiny / "manifest.json").read_text())) <= named("manifest.json")
    assert set(json.loads((tiny / "run.json").read_text())) <= named("run.json")
    done = json.loads(next((tiny / "batches").glob("*/done.json")).read_text())
    assert set(done) <= named("batches/")
    batch = next((tiny / "batches").iterdir())
    assert {p.name for p in batch.iterdir()} <= named("batches/") | {"done.json"}
    assert all(f"`{p.name}`" in docs["batches/"] for p in batch.iterdir())


def test_signals_are_in_the_run_dtype_in_the_timeseries_and_the_cycles(tiny):
    assert json.loads((tiny / "manifest.json").read_text())["dtype"] == "float32"
    for path in (next((tiny / "timeseries").glob("*.parquet")), tiny / "cycles.parquet"):
        schema = pq.read_schema(path)
        u = units(path)
        signals = [f for f in schema if u[f.name] not in ("", "s", "code", "count")]
        assert signals and all(f.type == pa.float32() for f in signals), [(f.name, f.type) for f in signals]
        assert schema.field("t_s").type == pa.float64()


def test_a_table_without_rows_keeps_its_typed_columns(tiny):
    crank = pq.read_schema(tiny / "crank.parquet")
    assert pq.read_metadata(tiny / "crank.parquet").num_rows == 0
    assert [(f.name, str(f.type)) for f in crank] == [("scenario", "large_string"), ("window", "int64"),
                                                       ("step", "int64"), ("t_s", "double")]


def test_mode_codes_stay_integers_and_their_names_travel_beside_them(tiny):
    part = next((tiny / "timeseries").glob("*.parquet"))
    schema = pq.read_schema(part)
    for code, names in (("ecs_mode", MODE_NAMES), ("fuel_mode", FUEL_MODE_NAMES)):
        assert pa.types.is_integer(schema.field(code).type)
        assert pa.types.is_dictionary(schema.field(code + "_name").type)
        assert schema.names.index(code + "_name") == schema.names.index(code) + 1
        assert read_legend(part)[code] == names == read_legend(tiny / "timeseries")[code]
        assert json.loads(schema.metadata[b"enginesim"])["codes"][code] == {str(k): v for k, v in names.items()}
    ts = pd.read_parquet(tiny / "timeseries")
    assert isinstance(ts.ecs_mode_name.dtype, pd.CategoricalDtype)
    assert (ts.ecs_mode_name.astype(str) == ts.ecs_mode.map(MODE_NAMES)).all()
    assert (ts.fuel_mode_name.astype(str) == ts.fuel_mode.map(FUEL_MODE_NAMES)).all()
    assert {"starting_air", "running"} <= set(ts.ecs_mode_name)
    # the legend of the docs is the reference ECS's
    for code, name in {**MODE_NAMES}.items():
        assert f"| {code} | `{name}` |" in DOC


def test_show_the_report_and_plots_name_the_modes(tiny):
    import matplotlib
    matplotlib.use("Agg")
    from enginesim.analysis import plots, report
    from enginesim.testbench.summary import show
    ts = pd.read_parquet(tiny / "timeseries")
    last = ts.sort_values("t_s").groupby("scenario").tail(1)
    text = show(tiny)
    line = next(x for x in text.splitlines() if x.startswith("ended in: "))
    running, diesel = int((last.ecs_mode_name == "running").sum()), int((last.fuel_mode_name == "diesel").sum())
    assert running and f"ecs_mode running {running}" in line and f"fuel_mode diesel {diesel}" in line
    html = report.render(tiny)
    assert "ended in ecs_mode " in html
    fig = plots.traces(tiny, "ecs_mode")
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert "running (3)" in labels and "starting_air (1)" in labels


class _Bare:
    """A controller that declares no mode names."""


def test_a_controller_without_named_codes_gets_no_name_column():
    frame = pd.DataFrame({"scenario": ["a", "a"], "t_s": [0.1, 0.2], "ecs_mode": np.int32([3, 4])})
    assert code_legend(_Bare()) == {}
    assert list(with_names(frame, code_legend(_Bare())).columns) == ["scenario", "t_s", "ecs_mode"]
    # no ecs_mode recorded: no name column, whatever the controller names
    legend = {"ecs_mode": MODE_NAMES}
    assert list(with_names(frame.drop(columns="ecs_mode"), legend).columns) == ["scenario", "t_s"]
    named = with_names(frame.assign(ecs_mode=np.int32([3, 9])), legend)
    assert list(named.ecs_mode_name.astype(str)) == ["running", "9"]     # a code the legend lacks


def readme_reading_block() -> str:
    """The README's code block under "## Reading results"."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Reading results", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)


def test_the_readme_reading_examples_run_against_a_results_directory(tiny, tmp_path, monkeypatch):
    code = readme_reading_block()
    for lib in ("pandas", "duckdb", "polars"):
        assert lib in code
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "smoke").symlink_to(tiny)
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(code, "README.md", "exec"), ns)
    assert len(ns["ts"]) == len(pd.read_parquet(tiny / "timeseries")) and "ecs_mode_name" in ns["ts"]
    verdicts = pd.read_parquet(tiny / "verdicts.parquet")
    assert len(ns["worst"]) == verdicts.requirement.nunique()
    got = ns["worst"].set_index("requirement").iloc[:, 0].sort_index()
    np.testing.assert_array_equal(got.to_numpy(), verdicts.groupby("requirement").margin.min().sort_index().to_numpy())
    cycles = pd.read_parquet(tiny / "cycles.parquet")
    assert ns["cy"].height == len(cycles[cycles.cycle > 2]) > 0
