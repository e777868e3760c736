"""A controller's commands held to the interface, in both modes: every field's name, shape
and kind at the first call (one error naming the field; a float of another width is
cast), a non-finite command later as that scenario's error (the batch goes on, bit for
bit), and the protocol itself (init, step, its return)."""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import enginesim as es
from enginesim import plant
from enginesim.sim.commands import CommandFrame, first_bad
from enginesim.ecs import ReferenceECS
from enginesim.ecs.protocol import ControllerError
from helpers import Wrapping

WARM = [es.Scenario(name=f"w{i}", duration_s=0.3, initial=es.Initial(speed_rpm=80.0),
                    commands=[es.Command(t_s=0.0, speed_setpoint_rpm=80.0)]) for i in range(4)]


@pytest.fixture(scope="module")
def frame(x62):
    tpl = plant.stack([plant.nominal_inputs(x62, fcv_pct=0.0)] * 3)
    return tpl, CommandFrame.of(tpl)


def test_commands_merge_from_a_frame_its_fields_or_flat_names(frame):
    tpl, f = frame
    load = np.full(3, 0.7, np.float32)
    dur = np.full((3, 6, 2), 0.02)                     # float64 into a float32 run: cast
    a = f.merge(tpl, {"inj_dur": dur, "fcv_pct": np.full((3, 2), 40.0, np.float32)}, load, xp=np)
    assert a.inj_dur.dtype == np.float32 and np.all(a.inj_dur == np.float32(0.02))
    assert np.all(a.fcv_pct == 40.0) and np.all(a.load_scale == np.float32(0.7)) and np.all(a.hold_speed == 0.0)
    b = f.merge(tpl, {f"inj_dur_{c}_{i}": np.full(3, 0.02) for c in range(1, 7) for i in (1, 2)}
                | {"fcv_pct_1": np.full(3, 40.0), "fcv_pct_2": np.full(3, 40.0)}, load, xp=np)
    for k in ("inj_dur", "fcv_pct", "evo", "sa_enable"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    # flat names in part: the rest of the field from the nominal frame
    c = f.merge(tpl, {"inj_dur_3_1": np.full(3, 0.01)}, load, xp=np)
    assert c.inj_dur[0, 2, 0] == np.float32(0.01) and c.inj_dur[0, 2, 1] == 0.0 and c.inj_dur[0, 0, 0] == 0.0
    assert f.column_names()[:3] == ["inj_soi_1_1", "inj_soi_1_2", "inj_soi_2_1"]


@pytest.mark.parametrize("cmd, words", [
    ({"fcv_pct": np.zeros((3, 7))}, ("'fcv_pct'", "shape (3, 7)", "expected (3, 2)")),
    ({"fcv_pct": np.zeros((3, 2), np.int64)}, ("'fcv_pct'", "expected floats", "integer")),
    ({"sa_enable": np.zeros((3, 6), bool)}, ("'sa_enable'", "bool")),
    ({"fcv_pct_3": np.zeros(3)}, ("unknown command 'fcv_pct_3'",)),
    ({"inj_dur_1_1": np.zeros((3, 1))}, ("'inj_dur_1_1'", "shape (3, 1)", "expected (3,)")),
    ({"load_scale": np.zeros(3)}, ("'load_scale'", "set by the driver")),
    ({"fcv_pct": np.zeros((3, 2)), "fcv_pct_1": np.zeros(3)}, ("'fcv_pct' given both whole and as 'fcv_pct_1'",)),
    (None, ("PlantInputs or a dict", "NoneType")),
])
def test_a_command_of_the_wrong_name_shape_or_kind_is_one_error_naming_it(frame, cmd, words):
    tpl, f = frame
    with pytest.raises(ControllerError) as e:
        f.merge(tpl, cmd, np.ones(3, np.float32), xp=np)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_first_bad_names_each_rows_first_non_finite_column(frame):
    tpl, f = frame
    names = f.column_names()
    fcv = np.array(tpl.fcv_pct)
    fcv[1, 1] = np.nan
    dur = np.array(tpl.inj_dur)
    dur[2, 3, 0] = np.inf
    dur[2, 5, 1] = np.nan
    cmd = dataclasses.replace(tpl, fcv_pct=fcv, inj_dur=dur)
    bad = first_bad(cmd, np)
    assert bad[0] == 0 and names[bad[1] - 1] == "fcv_pct_2" and names[bad[2] - 1] == "inj_dur_4_1"
    np.testing.assert_array_equal(np.asarray(first_bad(jax_tree(cmd))), bad)


def jax_tree(t):
    import jax
    return jax.tree.map(jnp.asarray, t)


class Wrong(Wrapping):
    """The reference ECS with one command replaced by `make(cmd) -> value` (a fused or a
    host-mode controller, by `fusable`)."""

    def __init__(self, inner, field, make, fusable=True):
        super().__init__(inner)
        self.field, self.make, self.fusable = field, make, fusable

    def step(self, state, sensors, t_s):
        state, cmd = self.inner.step(state, sensors, t_s)
        new = {f.name: getattr(cmd, f.name) for f in dataclasses.fields(cmd)}
        new[self.field] = self.make(cmd)
        new.pop("load_scale"), new.pop("hold_speed")
        return state, new


@pytest.mark.parametrize("mode", ["fused", "host"])
def test_wrong_command_shapes_are_refused_at_the_first_call_in_either_mode(x62, mode):
    """The hostile case: FCV commands of shape (B, 7) for two pumps once wrote the extra
    columns into the neighbouring fields in host mode (load scale, servo oil, gas)."""
    ecs = ReferenceECS(x62, plant.make_params(x62))
    bad = Wrong(ecs, "fcv_pct", lambda c: jnp.zeros((c.fcv_pct.shape[0], 7), c.fcv_pct.dtype) + 1e3,
                fusable=mode == "fused")
    with pytest.raises(ControllerError, match=r"command 'fcv_pct': shape \(\d+, 7\), expected \(\d+, 2\)"):
        es.simulate(x62, WARM[:2], controller=bad, mode=mode, devices=1)


@pytest.mark.parametrize("mode", ["fused", "host"])
def test_float64_commands_in_a_float32_run_are_cast(x62, mode):
    ecs = ReferenceECS(x62, plant.make_params(x62))
    wide = Wrong(ecs, "fcv_pct", lambda c: np.asarray(c.fcv_pct).astype(np.float64) if mode == "host"
                 else c.fcv_pct.astype(jnp.float64), fusable=mode == "fused")
    same = Wrong(ecs, "fcv_pct", lambda c: c.fcv_pct, fusable=mode == "fused")
    a = es.simulate(x62, WARM[:2], controller=wide, mode=mode, devices=1).timeseries()
    b = es.simulate(x62, WARM[:2], controller=same, mode=mode, devices=1).timeseries()
    pd.testing.assert_frame_equal(a, b, check_exact=True)


@pytest.mark.parametrize("controller, words", [
    (object(), ("object has no init(engine, batch_size)",)),
    (type("NoStep", (), {"init": lambda self, e, b: None})(), ("NoStep has no step(state, sensors, t_s)",)),
    (type("BadNames", (), {"init": lambda self, e, b: None, "step": lambda self, s, x, t: (s, {}),
                           "alarm_names": "overspeed"})(), ("alarm_names must be a sequence of names",)),
])
def test_an_object_that_is_no_controller_is_one_error(x62, controller, words):
    with pytest.raises(ControllerError) as e:
        es.simulate(x62, WARM[:2], controller=controller, mode="host")
    for w in words:
        assert w in str(e.value)


class NumPyOnly:
    """A controller in plain NumPy (no `fusable`): fine in host mode, not traceable."""

    def __init__(self, result=None):
        self.result = result

    def init(self, engine, b):
        return np.zeros(b)

    def step(self, state, sensors, t_s):
        speed = np.asarray(sensors["values"])[:, 0]           # a NumPy call on a tracer fails
        if self.result == "none":
            return None
        return state, {"fcv_pct": np.full((speed.shape[0], 2), 50.0)}


def test_step_that_returns_no_pair_and_numpy_code_in_fused_mode_are_one_error_each(x62):
    with pytest.raises(ControllerError, match=r"step must return \(state, commands\), got NoneType"):
        es.simulate(x62, WARM[:2], controller=NumPyOnly("none"), mode="host")
    with pytest.raises(ControllerError, match="NumPyOnly.step is not pure JAX.*run it in host mode"):
        es.simulate(x62, WARM[:2], controller=NumPyOnly(), mode="fused")
    assert set(es.simulate(x62, WARM[:2], controller=NumPyOnly(), mode="host").scenarios().status) == {"ok"}


@pytest.mark.parametrize("dtype", ["int8", "float16", "nonsense"])
def test_a_dtype_that_is_no_run_dtype_is_one_error(x62, dtype):
    with pytest.raises(es.ScenarioError, match="dtype: expected one of float32, float64"):
        es.simulate(x62, WARM[:2], dtype=dtype)


class LateNaN(Wrapping):
    """The reference ECS on NumPy (host mode, not fusable), except that row `row` gets a
    NaN inj_dur for cylinder 2 from t_s on."""

    def __init__(self, inner, row, t_s):
        super().__init__(inner)
        self.row, self.t_s = row, t_s

    def step(self, state, sensors, t_s):
        state, cmd = self.inner.step(state, sensors, t_s)
        dur = np.array(cmd.inj_dur)
        if t_s >= self.t_s:
            dur[self.row, 1, :] = np.nan
        return state, dataclasses.replace(cmd, inj_dur=dur)


def test_a_nan_command_later_in_host_mode_stops_that_scenario_as_an_error_naming_the_field(x62):
    ecs = ReferenceECS(x62, plant.make_params(x62))
    scs = [dataclasses.replace(s, duration_s=1.0) for s in WARM]
    res = es.simulate(x62, scs, controller=LateNaN(ecs, row=1, t_s=0.5), mode="host", record_hz=20)
    s = res.scenarios().set_index("scenario")
    assert list(s.status) == ["ok", "error", "ok", "ok"]
    assert s.loc["w1", "failed_detail"] == "command inj_dur_2_1 is not finite"
    assert s.loc["w1", "failed_stage"] == "controller" and s.loc["w1", "failed_t_s"] == pytest.approx(0.5)
    ts = res.timeseries()
    assert ts[ts.scenario == "w1"].t_s.max() < 0.5
    ref = es.simulate(x62, scs, controller=LateNaN(ecs, row=1, t_s=99.0), mode="host", record_hz=20).timeseries()
    keep = lambda t: t[t.scenario != "w1"].reset_index(drop=True)
    pd.testing.assert_frame_equal(keep(ts), keep(ref), check_exact=True)
    ev = res.events()
    assert ev[(ev.scenario == "w1") & (ev.code == "scenario_failed")].detail.tolist() == [
        "controller: command inj_dur_2_1 is not finite"]
