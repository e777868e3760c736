"""es.simulate in fused mode with the reference ECS: the paper's start at 212 deg to
36 rpm, a warm engine holding its setpoint, result tables with the docs/design.md names."""
import numpy as np
import pytest

import enginesim as es


@pytest.fixture(scope="module")
def results():
    scenarios = [
        es.Scenario(name="start_212", duration_s=30.0, initial=es.Initial(crank_deg=212.0, speed_rpm=0.0),
                    commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0)]),
        es.Scenario(name="warm97", duration_s=30.0, initial=es.Initial(speed_rpm=97.0),
                    commands=[es.Command(t_s=0.0, speed_setpoint_rpm=97.0)]),
        es.Scenario(name="bus_lost", duration_s=20.0, initial=es.Initial(speed_rpm=97.0),
                    commands=[es.Command(t_s=0.0, speed_setpoint_rpm=97.0),
                              es.Command(t_s=5.0, speed_setpoint_rpm=70.0)],
                    faults=[es.faults.BusLoss(t_on_s=2.0, t_off_s=12.0)]),
    ]
    return es.simulate("x62df", scenarios)


def rev_mean(g, rpm):
    n = g.speed_rpm.values
    k = int(round(60.0 / rpm / 0.01))
    return np.convolve(n, np.ones(k) / k, mode="valid"), g.t_s.values[k - 1:]


def test_start_from_212_deg_to_36_rpm(results):
    """Paper fig. 9: first firing within a few seconds, rail pressure built before the
    first injection, overshoot at most 25 %, settled at 36 +- 1 rpm."""
    g = results.timeseries().query("scenario == 'start_212'")
    inj = g.inj_ms_1.values > 0
    first = np.argmax(inj)
    assert inj.any() and g.t_s.values[first] < 5.0
    assert g.rail_p_bar.values[first] >= 290.0
    assert g.speed_rpm.max() <= 1.25 * 36.0
    avg, t = rev_mean(g, 36.0)
    settled = avg[t > 15.0]
    assert np.all(np.abs(settled - 36.0) < 1.0)


def test_warm_engine_holds_its_setpoint(results):
    g = results.timeseries().query("scenario == 'warm97'")
    avg, t = rev_mean(g, 97.0)
    assert np.all(np.abs(avg[t > 5.0] - 97.0) < 1.5)
    # the rail controller's setpoint, 600-1000 bar with the fuel command (1000 at full load),
    # held within 0.5 % over the pumps' ripple
    assert 900.0 < g.rail_p_bar.values[-500:].mean() < 1005.0


def test_bus_loss_holds_the_last_command_until_the_bus_returns(results):
    g = results.timeseries().query("scenario == 'bus_lost'")
    avg, t = rev_mean(g, 97.0)
    assert np.all(np.abs(avg[(t > 4.0) & (t < 12.0)] - 97.0) < 1.5)     # the 70 rpm order is lost
    assert avg[-1] < 80.0                                                # ... and arrives after 12 s


def test_result_tables_use_the_design_names(results):
    ts = results.timeseries()
    for col in ("scenario", "t_s", "speed_rpm", "crank_deg", "rail_p_bar", "pilot_rail_p_bar", "scav_p_bar",
                "exh_rec_p_bar", "exh_rec_t_c", "tc_speed_rpm", "servo_oil_p_bar", "fuel_cmd_pct", "fcv_pct_1", "fcv_pct_2",
                "torque_ind_knm", "p_cyl_bar_1", "p_cyl_bar_6", "ev_pos_pct_1"):
        assert col in ts.columns, col
    assert ts.groupby("scenario").t_s.max().to_dict() == pytest.approx(
        {"start_212": 30.0, "warm97": 30.0, "bus_lost": 20.0})
    cyc = results.cycles()
    assert {"scenario", "cycle", "pmax_bar_1", "pmax_deg_6", "imep_bar_3"} <= set(cyc.columns)
    warm = cyc[cyc.scenario == "warm97"]
    assert len(warm) > 40 and warm.pmax_bar_1.iloc[-1] > 120.0
    assert list(results.scenarios().scenario) == ["start_212", "warm97", "bus_lost"]


def test_equal_shape_runs_reuse_the_compiled_program():
    from enginesim.sim.fused import fused_chunk as _fused_chunk

    def batch(tag, speed):
        return [es.Scenario(name=f"{tag}{i}", duration_s=1.0, initial=es.Initial(speed_rpm=speed), seed=i,
                            commands=[es.Command(t_s=0.0, speed_setpoint_rpm=speed)]) for i in range(2)]

    a = es.simulate("x62df", batch("a", 97.0), chunk_s=1.0)
    size = _fused_chunk._cache_size()
    b = es.simulate("x62df", batch("b", 60.0), chunk_s=1.0)
    assert _fused_chunk._cache_size() == size
    assert a.timeseries().speed_rpm.mean() > 90.0 and b.timeseries().speed_rpm.mean() < 70.0


@pytest.mark.parametrize("engine", ["x62df", "x92"])
def test_start_succeeds_from_every_15_deg(engine):
    """Issue 4: a start to 37 % of rated speed from every crank angle in 15 deg steps,
    within 1 rpm of it from 8 s (measured: 0.4 rpm at worst, the x92)."""
    spec = es.load_engine(engine)
    sp = 0.37 * spec.engine.rated_speed_rpm
    angles = range(0, 360, 15)
    res = es.simulate(spec, [es.Scenario(name=f"a{a}", duration_s=12.0, initial=es.Initial(crank_deg=float(a)),
                                         commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=sp)])
                             for a in angles])
    ts = res.timeseries()
    for name, g in ts.groupby("scenario"):
        inj = g.inj_ms_1.values > 0
        assert inj.any() and g.t_s.values[np.argmax(inj)] < 5.0, name
        assert g.speed_rpm.max() <= 1.25 * sp, name
        avg, t = rev_mean(g, sp)
        assert np.all(np.abs(avg[t > 8.0] - sp) < 1.0), name


@pytest.fixture(scope="module")
def ccm2():
    sc = es.Scenario(name="ccm2", duration_s=50.0, initial=es.Initial(speed_rpm=60.0),
                     commands=[es.Command(t_s=0.0, speed_setpoint_rpm=60.0)],
                     faults=[es.faults.CCMDropout(ccm=2, t_on_s=20.0, t_off_s=35.0)])
    return es.simulate("x62df", [sc]).timeseries()


def window(g, a, b):
    return g[(g.t_s > a) & (g.t_s <= b)]


def test_ccm2_dropout_rail_dips_and_recovers_under_the_backup(ccm2):
    """Paper fig. 11, at low load: CCM 2 hosts the rail controller and one pump's FCV."""
    before, hit, late = window(ccm2, 10, 20), window(ccm2, 20, 22), window(ccm2, 30, 35)
    assert hit.rail_p_bar.min() < before.rail_p_bar.min() - 10.0
    # no controller for the detection delay: the FCV command holds, then the backup moves it
    assert np.ptp(window(ccm2, 20.02, 20.48).fcv_pct_2) == 0.0
    assert np.ptp(window(ccm2, 20.6, 22.0).fcv_pct_2) > 1.0
    set_bar = 600.0 + 400.0 * late.fuel_cmd_pct.mean() / 100.0
    assert late.rail_p_bar.mean() == pytest.approx(set_bar, rel=0.03)


def test_ccm2_dropout_speed_and_fuel_command(ccm2):
    before, hit, during, after = (window(ccm2, 10, 20), window(ccm2, 20, 23), window(ccm2, 25, 35),
                                  window(ccm2, 42, 50))
    assert hit.speed_rpm.min() < before.speed_rpm.min() - 2.0                 # speed drops ...
    assert during.speed_rpm.mean() == pytest.approx(60.0, abs=1.0)            # ... and recovers
    assert during.fuel_cmd_pct.mean() > before.fuel_cmd_pct.mean() + 3.0      # 5 cylinders carry the load
    assert after.fuel_cmd_pct.mean() == pytest.approx(before.fuel_cmd_pct.mean(), abs=1.5)
    assert after.speed_rpm.mean() == pytest.approx(60.0, abs=1.0)


def test_a_revolution_window_fuels_the_firing_cylinders_alike_after_a_cut_out():
    """speed_window_deg = 360: the governor acts on the mean speed over a revolution. After
    CCM 2's cut-out the speed dips once per revolution, which the fuel must not follow:
    each of the five firing cylinders gets the same fuel per cycle within 2 % (measured
    0.1 %) and the same IMEP within 0.4 bar (measured 0.32: what is left is the gas
    exchange, the cylinders beside the cut one trap different air; the default firing
    interval's window gives 41 % and 3 bar: docs/controllers.md), as before it."""
    from enginesim import plant
    from enginesim.ecs import ReferenceECS
    spec = es.load_engine("x62df")
    sc = es.Scenario(name="cut", duration_s=24.0, initial=es.Initial(speed_rpm=61.0),
                     commands=[es.Command(t_s=0.0, speed_setpoint_rpm=61.0)],
                     faults=[es.faults.CCMDropout(ccm=2, t_on_s=10.0)])
    ecs = ReferenceECS(spec, plant.make_params(spec), 0.01, speed_window_deg=360.0)
    c = es.simulate(spec, [sc], controller=ecs, record_hz=10.0).cycles()
    for (a, b), tol_fuel, firing in (((5.0, 10.0), 0.02, range(1, 7)), ((16.0, 24.0), 0.02, (1, 3, 4, 5, 6))):
        w = c[(c.t_s > a) & (c.t_s <= b)]
        fuel = np.array([w[f"fuel_g_{i}"].mean() for i in firing])
        imep = np.array([w[f"imep_bar_{i}"].mean() for i in firing])
        assert np.ptp(fuel) < tol_fuel * fuel.mean(), (a, fuel)
        assert np.ptp(imep) < 0.4, (a, imep)
    assert c[c.t_s > 16.0].fuel_g_2.max() == 0.0                              # the cut-out cylinder


def test_cylinder_balancing_cuts_the_pmax_spread():
    """Paper fig. 12: 50 % load at 61 rpm (propeller curve x2), cylinders unbalanced by manual
    start-of-injection offsets; balancing cuts the pmax spread by at least 70 % within 60 s."""
    sc = es.Scenario(name="bal", duration_s=85.0, initial=es.Initial(speed_rpm=61.0), load=es.Load(scale=2.0),
                     commands=[es.Command(t_s=0.0, speed_setpoint_rpm=61.0),
                               es.Command(t_s=5.0, soi_offsets_deg=(2.0, -2.0, 0.0, 1.5, -1.5, 0.5)),
                               es.Command(t_s=25.0, balancing=True)])
    res = es.simulate("x62df", [sc])
    c = res.cycles()
    pm = c[[f"pmax_bar_{i}" for i in range(1, 7)]].values
    spread = pm.max(axis=1) - pm.min(axis=1)
    t = c.t_s.values
    unbalanced = spread[(t > 15.0) & (t < 25.0)].mean()
    assert unbalanced > 10.0                                   # the offsets did unbalance it
    assert spread[t > 80.0].max() <= 0.3 * unbalanced
    g = res.timeseries()
    assert g.speed_rpm.values[-500:].mean() == pytest.approx(61.0, abs=1.0)
    power = 14.7 * 2.0 * 61.0 ** 3 / 1e3                       # propeller law x2, kW
    assert power == pytest.approx(0.5 * 13450.0, rel=0.02)
