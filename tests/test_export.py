"""`enginesim export`: the MDF4 files read back with asammdf and the CSV files with pandas
hold the Parquet tables' values exactly, with their names and units: the timeseries, the
cycles on their own time base, the crank-angle windows, events and verdicts as MDF events,
the run's identity in the header. Bad input exits 2 with one line and writes nothing."""
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest
from sweep_results import crank_results, tiny_results

from enginesim.analysis.export import file_stem
from enginesim.cli import main

asammdf = pytest.importorskip("asammdf")

# not channels: the keys, and the mode name columns (the code channels' conversions carry the names)
KEYS = {"timeseries": ("scenario", "ecs_mode_name", "fuel_mode_name"), "cycles": ("scenario",),
        "crank": ("scenario", "window")}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    return crank_results(tmp_path_factory)


def parquet(results, table):
    """(rows, {column: unit}) as the Parquet file states them."""
    if table == "timeseries":
        d = ds.dataset(results / "timeseries", format="parquet")
        schema, df = d.schema, d.to_table().to_pandas()
    else:
        schema, df = pq.read_schema(results / f"{table}.parquet"), pd.read_parquet(results / f"{table}.parquet")
    return df, {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}


def groups(mdf):
    return {g.channel_group.acq_name: i for i, g in enumerate(mdf.groups)}


def assert_group(mdf, index, rows, units, skip):
    """The channel group `index` holds `rows` channel for channel (the master `t_s`, then
    the others in the table's order): names, dtypes, units and values exactly (NaN where
    NaN)."""
    rows = rows.sort_values("t_s", kind="stable")
    channels = [c.name for c in mdf.groups[index].channels]
    expected = ["t_s"] + [c for c in rows.columns if c not in (*skip, "t_s")]     # the master first
    assert channels == expected, (channels, expected)
    t = mdf.get("t_s", group=index, raw=True)
    assert t.unit == "s" and np.array_equal(t.samples, rows.t_s.to_numpy(np.float64))
    for c in expected[1:]:
        s = mdf.get(c, group=index, raw=True)
        v = rows[c].to_numpy()
        assert s.samples.dtype == v.dtype, c
        np.testing.assert_array_equal(s.samples, v, err_msg=c)
        np.testing.assert_array_equal(s.timestamps, rows.t_s.to_numpy(np.float64))
        assert s.unit == units[c], (c, s.unit, units[c])


def header_properties(mdf):
    root = ET.fromstring(mdf.header.comment)
    return root.find("TX").text, {e.get("name"): e.text for e in root.iter("e")}


def expected_events(events, verdicts, end):
    ev = [(r.t_s, r.code + (f" {r.state}" if r.state else "") + (f": {r.detail}" if r.detail else ""), r.source)
          for r in events.itertuples()]
    ev += [(r.t_s if np.isfinite(r.t_s) else end, f"{r.requirement}: {r.verdict}",
            f"{r.kind} {r.signal}, margin {r.margin:g} {r.unit}: {r.message}") for r in verdicts.itertuples()]
    return sorted(ev, key=lambda e: e[0])


def test_mdf4_holds_the_parquet_tables(tiny, tmp_path):
    out = tmp_path / "mdf"
    assert main(["export", str(tiny), "--out", str(out)]) == 0
    sc = pd.read_parquet(tiny / "scenarios.parquet")
    ts, ts_units = parquet(tiny, "timeseries")
    cy, cy_units = parquet(tiny, "cycles")
    events, verdicts = pd.read_parquet(tiny / "events.parquet"), pd.read_parquet(tiny / "verdicts.parquet")
    manifest = pd.read_json(tiny / "manifest.json", typ="series")
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{n}.mf4" for n in sc.scenario)
    assert ts_units["rail_p_bar"] == "bar" and ts_units["ecs_mode"] == "code"
    for r in sc.itertuples():
        with asammdf.MDF(out / f"{r.scenario}.mf4") as mdf:
            g = groups(mdf)
            assert set(g) == {"timeseries", "cycles"}          # no crank window in this campaign
            rows = ts[ts.scenario == r.scenario]
            assert len(rows) > 50
            assert_group(mdf, g["timeseries"], rows, ts_units, skip=KEYS["timeseries"])
            assert_group(mdf, g["cycles"], cy[cy.scenario == r.scenario], cy_units, skip=KEYS["cycles"])
            # the ECS mode shows its name in a viewer, its code raw
            names = mdf.get("ecs_mode", group=g["timeseries"]).samples
            assert names[-1] == b"running" and mdf.get("ecs_mode", group=g["timeseries"], raw=True).samples[-1] == 3
            text, props = header_properties(mdf)
            assert props["campaign"] == manifest.campaign == "sweeps_tiny" == props["project"]
            assert props["scenario"] == r.scenario == props["subject"]
            assert props["seed"] == str(r.seed) and props["scenario_hash"] == r.scenario_hash
            assert props["campaign_hash"] == manifest.campaign_hash and props["engine"] == "x62df"
            v = verdicts[verdicts.scenario == r.scenario]
            assert r.scenario in text and ("1 fail" in text) == (v.verdict == "fail").any()
            got = [(e.value, e.name, e.comment) for e in mdf.events]
            assert got == expected_events(events[events.scenario == r.scenario], v, rows.t_s.max())
    with asammdf.MDF(out / "ccm1_60rpm.mf4") as mdf:
        names = [e.name for e in mdf.events]
        assert "CCMDropout on: ccm=1" in names and "rail_floor: fail" in names and "ccm_1_lost off" in names


def test_mdf4_crank_windows_are_their_own_groups(warm, tmp_path):
    out = tmp_path / "mdf"
    assert main(["export", str(warm), "--scenario", "warm_1", "--out", str(out)]) == 0
    assert [p.name for p in out.iterdir()] == ["warm_1.mf4"]
    crank, units = parquet(warm, "crank")
    rows = crank[(crank.scenario == "warm_1") & (crank.window == 0)]
    assert len(rows) == 700 and units["p_cyl_bar_1"] == "bar" and units["v_cyl_l_1"] == "l"
    with asammdf.MDF(out / "warm_1.mf4") as mdf:
        g = groups(mdf)
        assert set(g) == {"timeseries", "crank window 0"}       # 1 s: no complete revolution, no cycles
        assert_group(mdf, g["crank window 0"], rows, units, skip=KEYS["crank"])
        assert mdf.get("crank_deg", group=g["crank window 0"]).samples.dtype == np.float32
        _, props = header_properties(mdf)
        assert props["scenario"] == "warm_1" and props["seed"] == "1" and "scenario_hash" not in props


def read_csv(path):
    """A CSV as written: (rows, {column: unit}) from its `name [unit]` headers."""
    df = pd.read_csv(path, keep_default_na=False, na_values=[""])
    split = [c[:-1].split(" [") if c.endswith("]") else [c, ""] for c in df.columns]
    return df.set_axis([n for n, _ in split], axis=1), {n: u for n, u in split}


@pytest.mark.parametrize("results", ["tiny", "warm"])
def test_csv_holds_the_parquet_tables(results, request, tmp_path):
    d = request.getfixturevalue(results)
    out = tmp_path / "csv"
    assert main(["export", str(d), "--format", "csv", "--out", str(out)]) == 0
    sc = pd.read_parquet(d / "scenarios.parquet")
    tables = {t: parquet(d, t) for t in ("timeseries", "cycles", "crank", "events")}
    if (d / "verdicts.parquet").is_file():
        tables["verdicts"] = parquet(d, "verdicts")
    for name in sc.scenario:
        for table, (df, units) in tables.items():
            rows = df[df.scenario == name].drop(columns="scenario")
            path = out / f"{name}.{table}.csv"
            if table == "crank" and not len(rows):
                assert not path.exists()
                continue
            got, got_units = read_csv(path)
            assert list(got.columns) == list(rows.columns)
            assert got_units == {c: units[c] for c in rows.columns}
            order = {"crank": ["window", "step"], "verdicts": []}.get(table, ["t_s"])    # verdicts as judged
            rows = rows.sort_values(order, kind="stable").reset_index(drop=True) if order else rows
            for c in rows.columns:
                v = rows[c].to_numpy()
                w = got[c].astype(object).where(got[c].notna(), "") if v.dtype == object else got[c]
                w = w.to_numpy().astype(v.dtype)
                np.testing.assert_array_equal(w, v, err_msg=f"{table}.{c}")
        assert (out / f"{name}.verdicts.csv").exists() == ("verdicts" in tables)     # where judged
        header = dict(pd.read_csv(out / f"{name}.header.csv", dtype=str).to_numpy())
        assert header["scenario"] == name and header["seed"] == str(sc.seed[sc.scenario == name].item())
    if results == "tiny":
        assert header["campaign"] == "sweeps_tiny" and header["scenario_hash"] == sc.scenario_hash.iloc[-1]


def test_file_stem_is_safe_deterministic_and_distinct():
    assert file_stem("ccm1_60rpm") == "ccm1_60rpm" and file_stem("a-1.5") == "a-1.5"
    odd = ["a b", "a_b ", "a/b", "../x", "é", "x" * 120, "a:b*c?"]
    stems = [file_stem(n) for n in odd]
    assert stems == [file_stem(n) for n in odd] and len(set(stems + ["a_b"])) == len(odd) + 1
    for s in stems:
        assert s and not s.startswith(".") and len(s) <= 100 and all(c.isascii() and (c.isalnum() or c in "_.-")
                                                                      for c in s)


@pytest.mark.parametrize("args, says", [
    (["{missing}"], "not a results directory"),
    (["{tiny}", "--format", "xls"], "invalid choice: 'xls'"),
    (["{tiny}", "--scenario", "nothing*"], "no scenario matches 'nothing*'"),
    (["{tiny}", "--out", "{file}"], "is a file"),
])
def test_bad_input_exits_2_with_one_line(args, says, tiny, tmp_path, capsys):
    (tmp_path / "file").write_text("")
    out = tmp_path / "out"
    fill = {"missing": tmp_path / "missing", "tiny": tiny, "file": tmp_path / "file"}
    argv = ["export"] + [a.format(**fill) for a in args]
    if "--out" not in argv:
        argv += ["--out", str(out)]
    try:
        code = main(argv)
    except SystemExit as e:       # argparse's error (an unknown --format choice)
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and says in err and len(err.strip().splitlines()) == 1 and not out.exists()


def test_mdf4_without_asammdf_says_how_to_install(tiny, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "asammdf", None)
    assert main(["export", str(tiny), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "pip install 'enginesim[mdf]'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
    assert main(["export", str(tiny), "--format", "csv", "--scenario", "start_000", "--out", str(tmp_path / "out")]) == 0

