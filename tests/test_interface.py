"""The controller interface, generated from the engine file and the code: every name a
controller reads and writes, counted by hand for the x62df, placed where the sensors dict
and PlantInputs hold it, with its unit and range; the CLI's three formats; and
docs/interface.md, which must match what the code generates."""
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from enginesim import cli, plant
from enginesim.sim import example_sensors
from enginesim.ecs.interface import Interface, document, flat_names

DOC = Path(__file__).parents[1] / "docs" / "interface.md"


@pytest.fixture(scope="module")
def iface(x62):
    return Interface(x62)


def test_the_x62df_interface_holds_every_value_once(iface, x62):
    s, c, k = len(x62.sensor_names), x62.n_cyl, x62.ccm.count             # 43 sensor channels, 6, 6
    n_act = c * 2 + c * 2 + c + c + c + c + 2 + 1                            # inj, pilot, ev, gav, sa, lube, fcv, pilot fcv
    assert len(iface.signals) == 2 * s + n_act + 4 * c + 5 + c + 1 + k
    assert len(set(iface.signal_names)) == len(iface.signals)
    # commands: 4 (C, I) and (C, Q) fields of 12, 11 (C,) fields of 6, 2 FCVs, 4 scalars
    assert len(iface.commands) == 4 * 12 + 11 * 6 + 2 + 4 == 120
    assert {"load_scale", "hold_speed"} & {x.field for x in iface.commands} == set()
    by = {x.name: x for x in iface.commands}
    assert by["inj_dur_3_1"].field == "inj_dur" and by["inj_dur_3_1"].index == (2, 0) and by["inj_dur_3_1"].unit == "s"
    assert by["fcv_pct_2"].index == (1,) and by["fcv_pct_2"].unit == "%" and by["fcv_pct_2"].nominal == 0.0
    assert by["gas_p_set"].unit == "Pa" and by["gas_p_set"].nominal == pytest.approx(x62.gas_admission.nominal_p_bar * 1e5)
    assert by["evo_1"].nominal == pytest.approx(np.radians(x62.exhaust_valve.open_deg), rel=1e-6)
    sig = {x.name: x for x in iface.signals}
    assert (sig["speed_a"].unit, sig["speed_a"].lo, sig["speed_a"].hi, sig["speed_a"].valid) == ("rpm", 0.0, 200.0,
                                                                                                  "speed_a_valid")
    assert sig["p_cyl_4"].where == f"values[:, {x62.sensor_names.index('p_cyl_4')}]" and sig["p_cyl_4"].unit == "bar"
    assert sig["exh_t_3"].unit == "degC" and sig["ev_pos_2"].unit == "%"
    assert sig["pmax_bar_2"].rate == "once per revolution" and sig["rcs_start"].rate == "per ECS period"
    assert sig["ccm_alive_6"].where == "ccm_alive[:, 5]" and "diag_pilot_fcv" in sig
    assert flat_names("x", (2, 3))[4] == "x_2_2" and flat_names("y", ()) == ["y"]


def test_read_and_frame_move_between_the_structured_arrays_and_the_flat_names(iface, x62):
    x = example_sensors(x62, plant.make_params(x62), b=3)
    x["values"][:, x62.sensor_names.index("rail_p_b")] = [700.0, 710.0, 720.0]
    x["pmax_bar"][:, 4] = 150.0
    named = iface.read(x)
    assert set(named) == set(iface.signal_names)
    np.testing.assert_array_equal(named["rail_p_b"], [700.0, 710.0, 720.0])
    assert np.all(named["pmax_bar_5"] == 150.0) and np.all(named["bus_ok"] == 1.0)
    assert np.all(np.isnan(named["rcs_speed_setpoint_rpm"])) and np.all(named["ccm_alive_3"])
    assert np.shares_memory(named["speed_a"], x["values"])                     # views, not copies
    f = iface.frame({"inj_dur_2_2": np.full(3, 0.03), "fcv_pct_1": np.full(3, 55.0)})
    assert f["inj_dur"].shape == (3, 6, 2) and f["inj_dur"][0, 1, 1] == 0.03 and f["inj_dur"].sum() == pytest.approx(0.09)
    assert f["fcv_pct"][:, 0].tolist() == [55.0] * 3 and f["fcv_pct"][:, 1].tolist() == [0.0] * 3


@pytest.mark.parametrize("fmt", ["md", "csv", "json"])
def test_enginesim_interface_prints_the_contract(capsys, iface, fmt):
    assert cli.main(["interface", "x62df", "--format", fmt]) == 0
    out = capsys.readouterr().out
    if fmt == "csv":
        df = pd.read_csv(io.StringIO(out))
        assert list(df.name) == list(iface.signal_names) + list(iface.command_names)
        assert set(df.direction) == {"read", "write"}
    elif fmt == "json":
        d = json.loads(out)
        assert [r["name"] for r in d["commands"]] == list(iface.command_names) and d["engine"] == "x62df"
    else:
        assert "| `inj_dur_3_1` | s |" in out and "| `speed_a` | rpm | 0 .. 200 |" in out


def test_the_interface_of_an_engine_file_and_a_bad_name(tmp_path, capsys):
    assert cli.main(["interface", "no_such_engine"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_docs_interface_md_is_what_the_code_generates():
    """Regenerate with `python -m enginesim.ecs.interface docs/interface.md`."""
    assert DOC.read_text() == document(), "docs/interface.md is out of date"
