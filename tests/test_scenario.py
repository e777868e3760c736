"""The scenario model: validation errors naming scenario and field, packing into plant
fault slots with the right (0-based) targets, fixed shapes that reuse one program."""
import math

import jax
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import enginesim as es
from enginesim import plant
from enginesim.sim.faults import (ActuatorFault, BusLoss, CCMDropout, GasSupplyTrip, LoadStep, PumpFailure,
                                  SensorFault)
from enginesim.plant import fault_table as codes


def test_faults_pack_into_plant_slots(x62, params32):
    sc = es.Scenario(
        name="mixed", duration_s=40.0, initial=es.Initial(crank_deg=212.0),
        commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0),
                  es.Command(t_s=20.0, fuel_mode="gas", soi_offsets_deg=(1, 0, 0, 0, 0, -1))],
        faults=[CCMDropout(ccm=2, t_on_s=20.0, t_off_s=30.0),
                SensorFault("rail_p_b", "offset", 5.0, 9.0, value=30.0),
                ActuatorFault("injector", (3, 2), "stuck_open", 10.0),
                ActuatorFault("exhaust_valve", 4, "stuck", 1.0, 2.0, value=0.25),
                ActuatorFault("fcv", 2, "short_circuit", 3.0),
                PumpFailure(pump=1, t_on_s=4.0), GasSupplyTrip(t_on_s=25.0),
                LoadStep(t_on_s=30.0, scale=1.2), BusLoss(12.0, 15.0)], seed=42)
    b = es.make_batch(x62, params32, [sc])
    f = jax.tree.map(lambda a: np.asarray(a)[0], b.scen.faults)
    layout = {g: off for g, off, _ in params32.act_layout}
    want = [(codes.CCM_DROPOUT, 1, 20.0, 30.0, 0.0),
            (codes.SENSOR_OFFSET, list(x62.sensor_names).index("rail_p_b"), 5.0, 9.0, 30.0),
            (codes.ACT_STUCK, layout["injector"] + 2 * 2 + 1, 10.0, math.inf, 1.0),
            (codes.ACT_STUCK, layout["exhaust_valve"] + 3, 1.0, 2.0, 0.25),
            (codes.ACT_SHORT_CIRCUIT, layout["fcv"] + 1, 3.0, math.inf, 0.0),
            (codes.PUMP_FAILURE, 0, 4.0, math.inf, 0.0), (codes.GAS_TRIP, 0, 25.0, math.inf, 0.0),
            (codes.LOAD_SCALE, 0, 30.0, math.inf, 1.2)]
    got = list(zip(f.kind.tolist(), f.target.tolist(), f.t_on.tolist(), f.t_off.tolist(), f.value.tolist()))
    for g, w in zip(got[:8], want):
        assert g[:2] == w[:2] and g[2:] == pytest.approx(w[2:], rel=1e-6)
    assert f.kind.shape == (8,) and np.all(f.kind[8:] == codes.NONE)
    assert int(b.scen.seed[0]) == 42
    np.testing.assert_array_equal(b.bus_loss[0], [[12.0, 15.0]])
    assert b.commands.t_s[0, :3].tolist() == [0.0, 20.0, math.inf]
    assert b.commands.values["fuel_mode"][0, 1] == 1.0 and math.isnan(b.commands.values["fuel_mode"][0, 0])
    assert b.commands.soi_offsets_deg[0, 1].tolist() == [1, 0, 0, 0, 0, -1]
    assert float(b.state.crank[0]) == pytest.approx(math.radians(212.0))


def _scenario(**kw):
    base = dict(name="s1", duration_s=10.0)
    base.update(kw)
    return es.Scenario(**base)


BAD = [
    (dict(name="bad name/with slash"), "name:"),
    (dict(duration_s=-1.0), "duration_s: must be > 0"),
    (dict(duration_s=float("nan")), "duration_s: expected a number"),
    (dict(initial=es.Initial(crank_deg=400.0)), "initial.crank_deg"),
    (dict(initial=es.Initial(speed_rpm=-5.0)), "initial.speed_rpm"),
    (dict(seed=-1), "seed:"),
    (dict(load=es.Load(scale=0.0)), "load.scale"),
    (dict(commands=[es.Command(t_s=5.0), es.Command(t_s=1.0)]), "commands[1].t_s: commands must be in time order"),
    (dict(commands=[es.Command(t_s=11.0)]), "commands[0].t_s"),
    (dict(commands=[es.Command(t_s=0.0, speed_setpoint_rpm=float("nan"))]), "commands[0].speed_setpoint_rpm"),
    (dict(commands=[es.Command(t_s=0.0, fuel_mode="steam")]), "commands[0].fuel_mode"),
    (dict(commands=[es.Command(t_s=0.0, soi_offsets_deg=(1.0, 2.0))]), "commands[0].soi_offsets_deg: expected 6"),
    (dict(faults=[CCMDropout(ccm=7, t_on_s=1.0)]), "faults[0] (CCMDropout).ccm: CCM 7 does not exist"),
    (dict(faults=[CCMDropout(ccm=2, t_on_s=5.0, t_off_s=4.0)]), "faults[0] (CCMDropout).t_off_s: must be after"),
    (dict(faults=[CCMDropout(ccm=2, t_on_s=11.0)]), "t_on_s: after the end of the scenario"),
    (dict(faults=[SensorFault("speed_z", "loss", 1.0)]), "faults[0] (SensorFault).sensor: unknown sensor 'speed_z'"),
    (dict(faults=[SensorFault("speed_a", "broken", 1.0)]), "faults[0] (SensorFault).mode"),
    (dict(faults=[ActuatorFault("injector", 3, "stuck_open", 1.0)]), "index: injector faults take (cylinder, injector)"),
    (dict(faults=[ActuatorFault("injector", (3, 3), "stuck_open", 1.0)]), "index[1]: injector of the cylinder 3 does not exist"),
    (dict(faults=[ActuatorFault("fcv", 3, "stuck", 1.0, value=0.5)]), "index: pump 3 does not exist"),
    (dict(faults=[ActuatorFault("exhaust_valve", 1, "stuck", 1.0, value=2.0)]), "value: a stuck position"),
    (dict(faults=[PumpFailure(pump=0, t_on_s=1.0)]), "pump: pump 0 does not exist"),
    (dict(faults=["ccm 2 off"]), "faults[0]: expected an es.faults fault"),
]


@pytest.mark.parametrize("kw,expected", BAD, ids=[b[1][:40] for b in BAD])
def test_invalid_scenarios_name_scenario_and_field(x62, kw, expected):
    sc = _scenario(**kw)
    with pytest.raises(es.ScenarioError) as ei:
        sc.validate(x62)
    msg = str(ei.value)
    assert msg.startswith(f"scenario {sc.name!r}: ") and "\n" not in msg
    assert expected in msg


def test_batch_params_equal_each_scenarios_own(x62, params32):
    """make_batch builds the feedback and noise once and stacks repeated initial states by
    index: the batch must hold, leaf for leaf and bit for bit, what `plant.scenario_params`
    and `plant.init_state` give each scenario alone, in scenario order."""
    scs = [es.Scenario(name=f"s{i}", duration_s=2.0, seed=100 + i,
                       initial=es.Initial(speed_rpm=(0.0, 60.0)[i % 2], crank_deg=(0.0, 90.0)[i % 2]),
                       faults=[SensorFault("rail_p_a", "offset", 0.1 * i, value=2.0)] * (i % 2))
           for i in range(6)]
    b = es.make_batch(x62, params32, scs)
    for i, s in enumerate(scs):
        slots = [row for f in s.faults for row in f.slots(x62)]
        own = plant.scenario_params(x62, params32, seed=s.seed, faults=slots, n_slots=b.scen.faults.kind.shape[1],
                                    n_windows=b.scen.table.n_windows)
        state = plant.init_state(params32, crank_deg=s.initial.crank_deg, speed_rpm=s.initial.speed_rpm)
        for got, want in zip(jax.tree.leaves((b.scen, b.state)), jax.tree.leaves((own, state))):
            got, want = np.asarray(got)[i], np.asarray(want)
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(got, want)
    # rows of one repeated tree are copies, not views of one another
    stacked = plant.stack([b.scen, b.scen])
    stacked.fb_rise[0] += 1.0
    assert not np.array_equal(stacked.fb_rise[0], stacked.fb_rise[1])


def test_diesel_engine_rejects_gas(x92):
    for kw in (dict(faults=[GasSupplyTrip(t_on_s=1.0)]), dict(commands=[es.Command(t_s=0.0, fuel_mode="gas")]),
               dict(faults=[ActuatorFault("gas_valve", 1, "stuck_open", 1.0)])):
        with pytest.raises(es.ScenarioError, match="gas"):
            _scenario(**kw).validate(x92)


def test_batch_rejects_duplicates_and_overflow(x62, params32):
    with pytest.raises(es.ScenarioError, match="duplicate scenario name"):
        es.make_batch(x62, params32, [_scenario(), _scenario()])
    many = _scenario(faults=[CCMDropout(ccm=1, t_on_s=float(i)) for i in range(3)])
    with pytest.raises(es.ScenarioError, match="2 fault slots"):
        es.make_batch(x62, params32, [many], shape=es.BatchShape(fault_slots=2))


def test_equal_shape_batches_reuse_one_program_and_faults_act(x62, params32):
    """Two batches of different content, same size: one compile. CCM 2 off from the start
    keeps cylinder 2's exhaust valve shut while the healthy scenario's valve opens."""
    a = [_scenario(name="ccm2", initial=es.Initial(speed_rpm=97.0), faults=[CCMDropout(ccm=2, t_on_s=0.0)]),
         _scenario(name="ok", initial=es.Initial(speed_rpm=97.0))]
    b = [_scenario(name="x", initial=es.Initial(crank_deg=100.0), faults=[SensorFault("speed_a", "loss", 0.1)]),
         _scenario(name="y", seed=3, commands=[es.Command(t_s=1.0, stop=True)])]
    inputs = plant.stack([plant.nominal_inputs(x62, hold_speed=True)] * 2)
    outs = []
    for scenarios in (a, b):
        batch = es.make_batch(x62, params32, scenarios)
        assert jax.tree.structure(batch.scen) == jax.tree.structure(es.make_batch(x62, params32, a).scen)
        outs.append(plant.run_chunk_batch(params32, batch.scen, batch.state, inputs, None,
                                          n_records=35, every=10, control=None))
        if scenarios is a:
            size = plant.run_chunk_batch._cache_size()
    assert plant.run_chunk_batch._cache_size() == size
    rec = outs[0][1]
    assert np.all(np.asarray(rec.ev_lift)[0, :, 1] == 0.0)
    assert np.any(np.asarray(rec.ev_lift)[1, :, 1] > 0.0)


def slot_active(f, t, kind, n):
    """Reference: match every slot against every target (the step's former method)."""
    hit = (f.kind == kind)[:, None] & (t >= f.t_on)[:, None] & (t < f.t_off)[:, None] \
        & (f.target[:, None] == np.arange(n)[None, :])
    last = np.max(np.where(hit, np.arange(hit.shape[0])[:, None], -1), axis=0)
    return hit.any(axis=0), np.where(hit.any(axis=0), np.asarray(f.value)[np.clip(last, 0, None)], 0.0)


fault_rows = st.lists(st.tuples(st.sampled_from([plant.fault_table.CCM_DROPOUT, plant.fault_table.SENSOR_LOSS,
                                                 plant.fault_table.SENSOR_OFFSET, plant.fault_table.ACT_STUCK]),
                                st.integers(0, 3), st.floats(0.0, 5.0), st.floats(0.1, 5.0), st.floats(-5.0, 5.0)),
                      max_size=8)


@given(rows=fault_rows, t=st.floats(0.0, 11.0))
def test_fault_table_equals_matching_every_slot(x62, params32, rows, t):
    """The per-kind tables the step reads give the same masks and values as matching
    every slot against every target (a later slot wins where two overlap), for the parts
    the table holds; it holds those the step reads. Segment 0, before the first break,
    is a row of zeros (the step uses zeros there without reading the table)."""
    faults = [(k, tg, on, on + dur, v) for k, tg, on, dur, v in rows]
    w = max(2, plant.fault_table.windows_needed(faults))
    sc = plant.scenario_params(x62, params32, faults=faults, n_windows=w)
    assert not np.any(np.asarray(sc.table.rows)[0])
    counts = plant.fault_table.target_counts(params32)
    for kind in (plant.fault_table.CCM_DROPOUT, plant.fault_table.SENSOR_LOSS, plant.fault_table.SENSOR_OFFSET,
                 plant.fault_table.ACT_STUCK):
        mask, value = sc.table.active(np.float32(t), kind)
        ref_mask, ref_value = slot_active(sc.faults, np.float32(t), kind, counts[kind])
        assert (mask is not None, value is not None) == tuple(p in plant.fault_table.PARTS[kind] for p in "mv")
        if mask is not None:
            np.testing.assert_array_equal(np.asarray(mask), ref_mask)
        if value is not None:
            np.testing.assert_array_equal(np.asarray(value), ref_value.astype(np.float32))


def test_fault_table_rejects_a_window_open_from_minus_infinity(params32):
    """Segment 0 would not be fault-free; scenarios never give one (t_on_s >= 0)."""
    with pytest.raises(ValueError, match="finite"):
        plant.fault_table.fault_table([(plant.fault_table.CCM_DROPOUT, 0, -np.inf, 1.0, 0.0)],
                                 plant.fault_table.target_counts(params32))


drift_rows = st.lists(st.tuples(st.integers(0, 3), st.floats(0.0, 5.0), st.floats(0.1, 5.0), st.floats(-5.0, 5.0)),
                      min_size=1, max_size=6)


@given(rows=drift_rows, t=st.floats(0.0, 11.0))
def test_fault_table_drift_is_the_sum_over_active_windows(x62, params32, rows, t):
    """Drift = sum over the active windows of value x (t - t_on), overlapping ones too; a
    lone window reads value x (t - t_on) in float32 exactly."""
    faults = [(plant.fault_table.SENSOR_DRIFT, tg, on, on + dur, v) for tg, on, dur, v in rows]
    sc = plant.scenario_params(x62, params32, faults=faults, n_windows=6)
    t32 = np.float32(t)
    got = np.asarray(sc.table.drift(t32))
    ref = np.zeros(got.shape)
    for _, tg, on, off, v in faults:
        on, off, v = np.float32(on), np.float32(off), np.float32(v)
        if on <= t32 < off:
            ref[tg] += float(v) * (float(t32) - float(on))
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * (1.0 + np.abs(ref).max()))
    lone = [tg for tg in range(4) if sum(r[0] == tg for r in rows) == 1]
    for _, tg, on, off, v in faults:
        if tg in lone and np.float32(on) <= t32 < np.float32(off):
            assert got[tg] == np.float32(v) * (t32 - np.float32(on))


def test_fault_table_windows_start_at_t_on_and_end_at_t_off_exactly(x62, params32):
    """Eight faults with sixteen distinct start and end times fill the table's breaks; each
    is active from its t_on on and no longer at its t_off, in the step's float32."""
    faults = [(plant.fault_table.SENSOR_LOSS, k, 0.1 + 0.3 * k, 0.25 + 0.3 * k + 2.0, 0.0) for k in range(8)]
    sc = plant.scenario_params(x62, params32, faults=faults)
    assert sc.table.breaks.shape == (16,) and np.isfinite(sc.table.breaks).all()
    for _, k, on, off, _ in faults:
        on, off = np.float32(on), np.float32(off)
        before, at_on = np.nextafter(on, np.float32(0)), on
        last, at_off = np.nextafter(off, np.float32(0)), off
        flags = [bool(sc.table.active(x, plant.fault_table.SENSOR_LOSS)[0][k]) for x in (before, at_on, last, at_off)]
        assert flags == [False, True, True, False]


def test_more_windows_than_the_table_holds_is_an_error(x62, params32):
    three = [(plant.fault_table.CCM_DROPOUT, 1, float(a), float(a) + 0.5, 0.0) for a in range(3)]
    with pytest.raises(ValueError, match="more than 2 faults of one kind on one target"):
        plant.scenario_params(x62, params32, faults=three)
    sc = plant.scenario_params(x62, params32, faults=three, n_windows=3)
    assert [bool(sc.table.active(np.float32(t), plant.fault_table.CCM_DROPOUT)[0][1]) for t in (0.2, 0.7, 1.2, 2.2)] \
        == [True, False, True, True]


def test_fault_table_a_later_overlapping_window_wins(x62, params32):
    rows = [(plant.fault_table.SENSOR_OFFSET, 2, 1.0, 5.0, 3.0), (plant.fault_table.SENSOR_OFFSET, 2, 2.0, 3.0, -7.0)]
    sc = plant.scenario_params(x62, params32, faults=rows)
    got = [float(sc.table.active(np.float32(t), plant.fault_table.SENSOR_OFFSET)[1][2]) for t in (0.5, 1.5, 2.5, 4.0)]
    assert got == [0.0, 3.0, -7.0, 3.0]
    assert [float(slot_active(sc.faults, np.float32(t), plant.fault_table.SENSOR_OFFSET, 43)[1][2])
            for t in (0.5, 1.5, 2.5, 4.0)] == got


def test_the_step_reads_each_fault_from_its_first_step_on_across_chunks(x62, params32):
    """The fault segment the state carries (`PlantState.fault_seg`, set by `plant.prime`
    at each chunk start and by the step for the next one) is the table's segment of the
    step's time at every step, chunk boundaries included: a lost sensor reads invalid from
    the first step at or after t_on to the last before t_off, and a second fault on another
    sensor likewise."""
    k, j = 3, 7
    faults = [(plant.fault_table.SENSOR_LOSS, k, 0.0125, 0.0305, 0.0), (plant.fault_table.SENSOR_LOSS, j, 0.020, 0.022, 0.0)]
    sc = plant.scenario_params(x62, params32, faults=faults)
    state = plant.init_state(params32, speed_rpm=80.0)
    inputs = plant.nominal_inputs(x62)
    rec = plant.rollout(params32, sc, state, inputs, 40, chunk_records=7).records
    steps = np.asarray(rec.step)
    t_next = steps.astype(np.float32) * params32.dt_s          # the time of the next step
    assert np.array_equal(np.asarray(rec.fault_seg), [int(sc.table.segment(t)) for t in t_next])
    t_read = (steps - 1).astype(np.float32) * params32.dt_s    # the time each reading was made at
    for target, (_, _, on, off, _), n_lost in zip((k, j), faults, (18, 2)):
        lost = (t_read >= np.float32(on)) & (t_read < np.float32(off))
        assert abs(int(lost.sum()) - n_lost) <= 1       # steps 13-30; 20-21 (float32 edges)
        np.testing.assert_array_equal(np.asarray(rec.valid)[:, target] == 0.0, lost)
