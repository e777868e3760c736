"""The reference ECS's alarms, slowdown, start retry, timing maps and diesel/gas transfer:
the small pieces against hand-computed values, then closed loop on the x62df."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import enginesim as es
from enginesim import plant
from enginesim.ecs import ReferenceECS, dualfuel, timing
from enginesim.ecs.alarms import alarm_names, debounce, latch
from enginesim.ecs.ccm import ccm_watch, cut_out
from enginesim.ecs.governor import slowdown_setpoint
from enginesim.ecs.sensing import angle_speed, interval_speed, pick, redundancy_alarms, vote
from enginesim.ecs.sequence import (AIR, FIRING, MODE_NAMES, RUNNING, START_WAIT, STOPPED, UNKNOWN,
                                    Sequence, StartLimits, advance_sequence, retrying)
from helpers import Wrapping

F = jnp.float32


# ------------------------------------------------------------------ small pieces

def test_disagreement_alarm_needs_the_debounce_and_clears_at_once():
    idx = jnp.asarray([0, 1])
    valid = jnp.ones(2)
    timer, seen = F(0.0), []
    for spread in [3.0] * 5 + [1.0] + [3.0] * 3:          # tol 2, delay 0.04 s at 0.01 s periods
        dis, lost, timer = redundancy_alarms(valid, idx, F(spread), 2.0, timer, 0.01, 0.04)
        seen.append(bool(dis))
        assert not lost
    assert seen == [False, False, False, True, True, False, False, False, False]


def test_crank_angle_speed_is_the_wrapped_angle_rate_of_the_pickups_valid_now_and_then():
    idx, prev = jnp.asarray([2, 3]), jnp.asarray([350.0, 352.0])
    values = jnp.asarray([0.0, 0.0, 5.0, 8.0])                # both turned 15 or 16 deg, across 360
    rpm, ok, a, v = angle_speed(values, jnp.ones(4), idx, prev, jnp.asarray([True, True]), 0.01)
    assert float(rpm) == pytest.approx(15.5 / 0.01 / 6.0) and bool(ok)    # 258.3 rpm
    assert a.tolist() == [5.0, 8.0] and v.tolist() == [True, True]
    # crank_b invalid before: crank_a alone; backwards across 0 deg: negative
    rpm, ok, _, _ = angle_speed(values, jnp.ones(4), idx, prev, jnp.asarray([True, False]), 0.01)
    assert float(rpm) == pytest.approx(15.0 / 0.06)
    rpm, _, _, _ = angle_speed(jnp.asarray([0.0, 0.0, 355.0, 0.0]), jnp.ones(4), idx, jnp.asarray([5.0, 0.0]),
                               jnp.asarray([True, False]), 0.01)
    assert float(rpm) == pytest.approx(-10.0 / 0.06)
    rpm, ok, _, _ = angle_speed(values, jnp.asarray([1.0, 1.0, 0.0, 1.0]), idx, prev, jnp.asarray([True, False]), 0.01)
    assert not bool(ok) and float(rpm) == 0.0


@pytest.mark.parametrize("b,third,third_ok,want", [
    (85.0, 80.1, True, 80.0),        # b reads high: a agrees with the crank-angle speed
    (75.0, 75.2, True, 75.0),        # a reads high: b agrees
    (85.0, 90.0, True, 82.5),        # neither within tol of the third: the mean
    (85.0, 80.1, False, 82.5),       # no third opinion: the mean
    (81.5, 81.5, True, 80.75),       # within tol of each other: the mean, whatever the third says
])
def test_disagreeing_pickups_are_voted_on_with_the_crank_angle_speed(b, third, third_ok, want):
    values, idx, valid = jnp.asarray([80.0, b]), jnp.asarray([0, 1]), jnp.ones(2)
    mean, _, spread = pick(values, valid, idx)
    got = vote(mean, spread, values, idx, F(third), jnp.asarray(third_ok), 1.94)
    assert float(got) == pytest.approx(want)


@pytest.mark.parametrize("mean_rpm", [61.0, 97.0, -30.0])
def test_firing_interval_speed_is_the_sliding_mean_free_of_the_firing_ripple(mean_rpm):
    """A speed with a +-5 % ripple at the firing frequency (6 cylinders: 60 deg), sampled
    every 10 ms as the angle turned per period: each period's interval speed is 60 deg over
    the time the crank took for its last 60 deg, by hand from the finely integrated angle,
    to 0.3 % (the oldest period's share is interpolated), while the instantaneous speed
    strays 5 %. Unknown (NaN, not measured) until the first 60 deg; a period without a
    valid pickup makes it unknown until 60 deg have turned since; reverse rotation gives a
    negative speed."""
    period, interval, k = 0.01, 60.0, 48
    w = abs(mean_rpm) * 6.0                                  # deg/s
    t_fine = np.linspace(0.0, 3.0, 300_001)
    ang = np.zeros_like(t_fine)
    for n in range(1, len(t_fine)):
        ang[n] = ang[n - 1] + w * (1 + 0.05 * np.sin(2 * np.pi * ang[n - 1] / interval)) * (t_fine[1] - t_fine[0])
    times = np.arange(0.0, 3.0, period)
    sampled = np.interp(times, t_fine, ang)
    turned = np.diff(sampled) * np.sign(mean_rpm)
    gap = 150                                                # this period's pickups are invalid
    ring, seen, known = F(np.full(k, np.nan)), [], []
    for n, d in enumerate(turned):
        ring, rpm, measured = interval_speed(ring, F(np.nan if n == gap else d), F(period), F(interval))
        seen.append(float(rpm))
        known.append(bool(measured))
    seen, known = np.array(seen), np.array(known)
    t_now = times[1:]
    # by hand: when the crank was 60 deg behind where it is now
    t_back = np.interp(sampled[1:] - interval, ang, t_fine, left=np.nan)
    want = interval / (t_now - t_back) / 6.0 * np.sign(mean_rpm)
    first = np.argmax(known)
    assert first > 0 and not known[:first].any() and np.all(np.isnan(seen[:first]))
    assert 0.0 <= t_back[first] < period + 1e-9                 # known once the first 60 deg have turned
    back_to = gap + np.argmax(known[gap:])
    assert not known[gap:back_to].any() and back_to > gap
    assert t_now[back_to] - t_now[gap] >= interval / w * 0.9                          # 60 deg after the gap
    ok = known.copy()
    assert np.allclose(seen[ok], want[ok], rtol=0.003)
    inst = np.diff(sampled) / period / 6.0
    assert np.ptp(inst) > 0.08 * abs(mean_rpm)              # the ripple is there to remove
    assert np.ptp(seen[ok]) < 0.01 * abs(mean_rpm)


def test_sensor_loss_alarm_and_the_healthy_sensor_is_used():
    values, idx = jnp.asarray([80.0, 0.0]), jnp.asarray([0, 1])
    valid = jnp.asarray([1.0, 0.0])
    v, ok, spread = pick(values, valid, idx)
    dis, lost, _ = redundancy_alarms(valid, idx, spread, 2.0, F(0.0), 0.01, 0.0)
    assert float(v) == 80.0 and bool(ok) and float(spread) == 0.0
    assert bool(lost) and not bool(dis)


def test_debounce_and_latch():
    t, on = debounce(F(0.49), True, 0.01, 0.5)
    assert bool(on) and float(t) == pytest.approx(0.5)
    t, on = debounce(t, False, 0.01, 0.5)
    assert not bool(on) and float(t) == 0.0
    assert bool(latch(False, True, False)) and bool(latch(True, False, False)) and not bool(latch(True, True, True))


def test_slowdown_limits_the_setpoint_only_while_requested():
    assert float(slowdown_setpoint(F(90.0), True, F(63.0))) == 63.0
    assert float(slowdown_setpoint(F(50.0), True, F(63.0))) == 50.0      # a lower order stands
    assert float(slowdown_setpoint(F(90.0), False, F(63.0))) == 90.0


def test_ccm_loss_after_the_detection_delay_cuts_out_its_cylinders():
    alive = jnp.asarray([True, False, True])
    dead = jnp.zeros(3)
    for _ in range(4):
        dead, lost = ccm_watch(dead, alive, 0.1, 0.5)
        assert not bool(lost.any())
    dead, lost = ccm_watch(dead, alive, 0.1, 0.5)
    assert lost.tolist() == [False, True, False]
    assert cut_out(lost, jnp.asarray([0, 1, 1, 2])).tolist() == [False, True, True, False]
    dead, lost = ccm_watch(dead, jnp.ones(3, bool), 0.1, 0.5)          # back: at once
    assert not bool(lost.any()) and float(dead.sum()) == 0.0


LIM = StartLimits(firing_rpm=F(10.0), air_cut_rpm=F(20.0), min_inject_bar=F(300.0), air_limit_s=F(1.0),
                  fire_limit_s=F(2.0), retry_wait_s=F(0.5), max_attempts=jnp.asarray(3, jnp.int32))


def run_sequence(q, steps, start_req=True, stop=False, speed=0.0, rail=500.0):
    out = []
    for _ in range(steps):
        q = advance_sequence(q, LIM, start_req, stop, F(speed), F(rail), False, False, 0.1)
        out.append(int(q.mode))
    return q, out


def test_start_retry_state_machine_gives_up_after_three_attempts():
    q = Sequence(mode=jnp.asarray(UNKNOWN, jnp.int32), t_mode=F(0.0), attempts=jnp.asarray(0, jnp.int32),
                 armed=jnp.asarray(True), failed=jnp.asarray(False))
    # standstill, air never brings it to firing speed: 1 s on air, 0.5 s wait, three times
    q, modes = run_sequence(q, 50)
    attempt = [AIR] * 10 + [START_WAIT] * 5
    assert modes[:45] == attempt * 3 and modes[45:] == [STOPPED] * 5
    assert int(q.attempts) == 3 and bool(q.failed) and not bool(q.armed)
    assert bool(retrying(Sequence(START_WAIT, F(0.0), jnp.asarray(1), True, False)))
    # the order still standing does not start it again; withdrawn and given again does
    q, modes = run_sequence(q, 3)
    assert modes == [STOPPED] * 3 and bool(q.failed)
    q, _ = run_sequence(q, 1, start_req=False)
    assert bool(q.armed)
    q, modes = run_sequence(q, 1)
    assert modes == [AIR] and int(q.attempts) == 1 and not bool(q.failed) and not bool(retrying(q))


def test_start_fails_when_fuel_does_not_bring_it_to_the_air_cut_speed():
    q = Sequence(mode=jnp.asarray(STOPPED, jnp.int32), t_mode=F(0.0), attempts=jnp.asarray(0, jnp.int32),
                 armed=jnp.asarray(True), failed=jnp.asarray(False))
    q, modes = run_sequence(q, 23, speed=15.0)          # above firing, below air cut
    assert modes[:20] == [FIRING] * 20 and modes[20:] == [START_WAIT] * 3   # air and fuel in one period
    assert int(q.attempts) == 1 and bool(retrying(q))
    q, modes = run_sequence(q, 4, speed=25.0)           # the retry makes it
    assert modes[-1] == RUNNING and int(q.attempts) == 2 and not bool(retrying(q))
    q, modes = run_sequence(q, 1, speed=25.0, stop=True)
    assert modes == [STOPPED]


def test_gas_share_ramp_trip_and_split():
    share = F(0.0)
    share = dualfuel.transfer(share, True, False, False, 0.1, 0.5)            # not ready: waits
    assert float(share) == 0.0
    for _ in range(10):
        share = dualfuel.transfer(share, True, True, False, 0.1, 0.5)        # 10 s transfer
    assert float(share) == pytest.approx(0.5)
    assert float(dualfuel.transfer(share, True, False, False, 0.1, 0.5)) == pytest.approx(0.55)   # begun: goes on
    assert float(dualfuel.transfer(share, False, True, False, 0.1, 0.5)) == pytest.approx(0.45)   # back to diesel
    assert float(dualfuel.transfer(share, True, True, True, 0.1, 0.5)) == 0.0                      # trip: at once
    main, pilot, gas = dualfuel.fuel_split(F(0.05), F(0.5), F(0.001))
    assert (float(main), float(pilot), float(gas)) == pytest.approx((0.0245, 0.001, 0.0245))
    assert dualfuel.fuel_split(F(0.05), F(0.0), F(0.001)) == pytest.approx((0.05, 0.0, 0.0))
    assert bool(dualfuel.gas_fault(F(0.2), F(8.9), True, 9.0, True))
    assert not bool(dualfuel.gas_fault(F(0.0), F(8.9), True, 9.0, True))     # nothing admitted yet
    assert bool(dualfuel.gas_fault(F(0.2), F(10.0), True, 9.0, False))       # no pilot
    assert dualfuel.gas_wanted(True, False, True, F(0.1), 0.15) == (True, False)
    assert [int(dualfuel.fuel_mode(F(s), w)) for s, w in [(0, False), (0.3, True), (1, True), (0.3, False)]] == \
        [dualfuel.DIESEL, dualfuel.TO_GAS, dualfuel.GAS, dualfuel.TO_DIESEL]


def test_gas_valve_window_from_the_nominal_calibration():
    # the file's 18 deg carries the rated energy at 10 bar and rated speed
    w = lambda gas, p, n: float(dualfuel.gav_window_deg(F(gas), 0.065, 18.0, 10.0, F(p), F(n), 40.0))
    assert w(0.065, 10.0, 1.0) == pytest.approx(18.0)
    assert w(0.0325, 10.0, 1.0) == pytest.approx(9.0)
    assert w(0.065, 10.0, 0.5) == pytest.approx(9.0)        # half the speed: same time in half the angle
    assert w(0.065, 5.0, 1.0) == pytest.approx(36.0)
    assert w(0.2, 10.0, 1.0) == 40.0


def test_timing_maps():
    soi = lambda x: float(timing.soi_shift_deg(F(x)))
    assert soi(0.0) == 0.0 and soi(1.0) == 0.0 and soi(0.5) == pytest.approx(-1.5) and soi(0.375) == pytest.approx(-1.25)
    evo, evc = timing.exhaust_shift_deg(F(0.0))
    assert (float(evo), float(evc)) == (3.0, -6.0)
    assert [float(v) for v in timing.exhaust_shift_deg(F(1.0))] == [0.0, 0.0]


def test_alarm_and_mode_names_and_status_shapes(x62, x92):
    names = alarm_names(x62)
    assert len(set(names)) == len(names)
    assert {"ccm_1_lost", "ccm_6_lost", "cylinder_6_cut_out", "gas_trip", "slowdown", "start_failed",
            "rail_control_takeover", "speed_pickup_disagree", "rail_sensor_lost"} <= set(names)
    assert "gas_trip" not in alarm_names(x92) and "ccm_12_lost" in alarm_names(x92)
    ecs = ReferenceECS(x62, plant.make_params(x62))
    assert ecs.alarm_names == names and ecs.mode_names == MODE_NAMES and ecs.mode_names[START_WAIT] == "start_wait"
    st = ecs.status(ecs.init(x62, 3))
    assert st["mode"].shape == (3,) and st["mode"].dtype == jnp.int32
    assert st["alarms"].shape == (3, len(names)) and st["alarms"].dtype == jnp.bool_
    assert st["fuel_mode"].shape == (3,) and st["gas_share"].shape == (3,)
    assert ReferenceECS(x62, plant.make_params(x62), transfer_s=10.0) != ecs     # settings are in the key


class Tap(Wrapping):
    """A controller that keeps what host mode hands the reference ECS each period, with its
    names and status but not its `fusable`: host mode calls it on NumPy sensors, as it
    calls any controller that is not pure JAX."""
    def __init__(self, inner):
        super().__init__(inner)
        self.calls = []

    def step(self, state, sensors, t_s):
        self.calls.append((state, sensors, t_s))
        return self.inner.step(state, sensors, t_s)


@pytest.fixture(scope="module")
def tapped(x62):
    """(the reference ECS, its host-mode calls on NumPy dicts, their run, the scenarios)."""
    ecs = ReferenceECS(x62, plant.make_params(x62))
    tap = Tap(ecs)
    scs = [es.Scenario(name="start", duration_s=0.5, initial=es.Initial(crank_deg=212.0),
                       commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0)]),
           es.Scenario(name="warm", duration_s=0.5, initial=es.Initial(speed_rpm=80.0),
                       commands=[es.Command(t_s=0.0, speed_setpoint_rpm=85.0)], load=es.Load(scale=0.6))]
    return ecs, tap.calls, es.simulate(x62, scs, controller=tap, mode="host", devices=1), scs


def test_host_mode_runs_a_fusable_controller_as_fused_mode_does_bit_for_bit(x62, tapped):
    """Host mode runs a fusable controller (the reference ECS) as one jitted call on the
    packed sensors, traced as fused mode traces it: the two modes' traces are equal bit for
    bit. A controller that is not fusable gets NumPy sensors of the run's dtype (bus_ok was
    float64 under x64 once) and agrees to rounding (its parameters are arguments of its own
    jitted call there, not constants of the traced program)."""
    ecs, calls, by_dicts, scs = tapped
    params = ecs.plant_params
    assert len(calls) == 50
    host = es.simulate(x62, scs, controller=ecs, mode="host", devices=1)
    fused = es.simulate(x62, scs, controller=ecs, mode="fused", devices=1)
    pd.testing.assert_frame_equal(host.timeseries(), fused.timeseries(), check_exact=True)
    pd.testing.assert_frame_equal(host.events(), fused.events(), check_exact=True)
    assert host.events().source.eq("ecs").any()
    a, b = host.timeseries(), by_dicts.timeseries()
    for col in ("speed_rpm", "rail_p_bar", "inj_ms_1", "fcv_pct_1"):
        scale = float(np.nanmax(np.abs(a[col])))
        assert np.nanmax(np.abs(a[col] - b[col])) <= 1e-4 * scale + 1e-6, col
    pd.testing.assert_frame_equal(host.events(), by_dicts.events(), check_exact=True)
    for state, sensors, t_s in calls[::7]:
        assert all(isinstance(v, np.ndarray) for v in jax.tree.leaves(sensors))
        assert {v.dtype for v in jax.tree.leaves(sensors) if v.dtype.kind == "f"} == {np.dtype(params.dt_s.dtype)}
    assert float(np.max(b.inj_ms_1)) > 0.0        # the warm engine injects: the comparison covers it


def test_a_pickup_reading_high_is_outvoted_by_the_crank_angle_speed_where_there_is_one(x62, tapped):
    """The warm scenario's last call with speed_b reading 5 rpm high: the ECS's speed is
    speed_a's reading, the crank-angle pickups having turned at speed_a's rate; with the
    vote off (an engine without crank-angle pickups) the two pickups' mean."""
    ecs, calls, _, _ = tapped
    state, sensors, t_s = calls[-1]
    a, b = (x62.sensor_names.index(n) for n in ("speed_a", "speed_b"))
    x = dict(sensors, values=sensors["values"].copy())
    x["values"][:, b] += 5.0
    speed_a = x["values"][1, a]
    assert 79.0 < speed_a < 92.0              # the warm engine heading for 85 rpm (measured 90.25: overshooting)
    got = ecs.step(state, x, t_s)[0].speed_rpm[1]
    assert got == pytest.approx(speed_a, abs=1e-5)
    blind = ReferenceECS(x62, ecs.plant_params)
    blind.params = dataclasses.replace(blind.params, crank_vote=jnp.zeros_like(blind.params.crank_vote))
    mean = (speed_a + x["values"][1, b]) / 2.0                 # 2.5 rpm above speed_a, and noise
    assert blind.step(state, x, t_s)[0].speed_rpm[1] == pytest.approx(mean, abs=1e-4)
    # an engine file without crank-angle pickups turns the vote off
    spec = dataclasses.replace(x62, sensors=tuple(s for s in x62.sensors if s.signal != "crank_deg"))
    assert float(ReferenceECS(spec, plant.make_params(spec)).params.crank_vote) == 0.0


# ------------------------------------------------------------------ closed loop, x62df

T_GAS, T_TRIP, T_CCM, T_OFF = 1.0, 22.0, 3.0, 20.0


@pytest.fixture(scope="module")
def loop(x62):
    params = plant.make_params(x62, dt_s=1e-3, dtype="float32")
    # shorter than the defaults so the horizon stays short: 10 s transfer, 4 s on air
    ctrl = ReferenceECS(x62, params, 0.01, transfer_s=10.0, air_limit_s=4.0, retry_wait_s=2.0)
    warm = lambda rpm: dict(initial=es.Initial(speed_rpm=rpm), commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)])
    gas = [es.Command(t_s=0.0, speed_setpoint_rpm=80.0), es.Command(t_s=T_GAS, fuel_mode="gas")]
    sc = [
        es.Scenario(name="gas", duration_s=30.0, initial=es.Initial(speed_rpm=80.0), commands=gas),
        es.Scenario(name="trip", duration_s=30.0, initial=es.Initial(speed_rpm=80.0),
                    commands=gas + [es.Command(t_s=25.0, fuel_mode="diesel"), es.Command(t_s=26.0, fuel_mode="gas")],
                    faults=[es.faults.GasSupplyTrip(t_on_s=T_TRIP, t_off_s=24.0)]),
        es.Scenario(name="ccm1", duration_s=30.0, faults=[es.faults.CCMDropout(ccm=1, t_on_s=T_CCM, t_off_s=T_OFF)],
                    **warm(90.0)),
        es.Scenario(name="startfail", duration_s=30.0, initial=es.Initial(crank_deg=212.0),
                    commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0),
                              es.Command(t_s=21.0, start=False), es.Command(t_s=24.0, start=True)],
                    faults=[es.faults.PumpFailure(pump=1, t_on_s=0.0), es.faults.PumpFailure(pump=2, t_on_s=0.0)]),
        es.Scenario(name="sensors", duration_s=30.0, **warm(60.0),
                    faults=[es.faults.SensorFault(sensor="speed_b", mode="offset", t_on_s=2.0, t_off_s=6.0, value=5.0),
                            es.faults.SensorFault(sensor="rail_p_a", mode="loss", t_on_s=4.0, t_off_s=8.0)]),
    ]
    res = es.simulate(x62, sc, controller=ctrl)       # all devices (sharded), as by default
    return res.timeseries(), res.events()


def scenario(loop, name):
    ts, ev = loop
    return ts[ts.scenario == name].reset_index(drop=True), ev[(ev.scenario == name) & (ev.source == "ecs")]


def alarm_times(ev, code, state="on"):
    return ev[(ev.code == code) & (ev.state == state)].t_s.tolist()


def rev_mean(g, rpm):
    k = int(round(60.0 / rpm / 0.01))
    return np.convolve(g.speed_rpm.values, np.ones(k) / k, mode="valid"), g.t_s.values[k - 1:]


def test_transfer_to_gas_ramps_over_the_transfer_time_and_holds_the_speed(loop):
    g, _ = scenario(loop, "gas")
    t, share, mode = g.t_s.values, g.gas_share.values, g.fuel_mode.values
    begin = t[np.argmax(share > 0)]
    full = t[np.argmax(mode == dualfuel.GAS)]
    # the GVU pressurises at 1 bar/s to 0.5 bar below its 10 bar setpoint, then the ramp runs
    assert 7.5 < begin - T_GAS < 9.5
    assert full - begin == pytest.approx(10.0, abs=0.1)
    assert np.all(mode[(t > T_GAS + 0.05) & (t < full - 0.01)] == dualfuel.TO_GAS)
    after = t > full
    assert share[after].min() > 0.98                       # all but the pilot's ~1.5 %
    assert np.all(g.inj_ms_1.values[after] == 0.0)         # main injection off
    avg, ta = rev_mean(g, 80.0)
    assert np.all(np.abs(avg[ta > 2.0] - 80.0) < 1.6)      # settled warm start, then through the transfer (measured 1.505)


def test_gas_trip_returns_to_diesel_within_one_period(loop):
    g, ev = scenario(loop, "trip")
    t, share = g.t_s.values, g.gas_share.values
    on = alarm_times(ev, "gas_trip")
    assert len(on) == 1 and T_TRIP < on[0] < T_TRIP + 0.4   # the supply vents 5 bar/s, trips 1 bar down
    k = int(np.argmin(np.abs(t - on[0])))
    assert share[k - 1] > 0.9 and share[k] == 0.0          # one 10 ms record = one ECS period
    assert g.fuel_mode.values[k] == dualfuel.DIESEL and g.inj_ms_1.values[k] > 5.0
    # the speed dip is bounded and the engine keeps running on diesel
    late = (t > T_TRIP) & (t < 25.0)
    assert g.speed_rpm.values[late].min() > 77.0           # measured: 79.0 (the trapped gas still burns)
    avg, ta = rev_mean(g, 80.0)
    assert np.all(np.abs(avg[ta > T_TRIP] - 80.0) < 1.5)
    assert np.all(share[late & (t > on[0])] == 0.0)       # no gas while the trip stands
    assert np.all(g.ecs_mode.values[t > T_TRIP] == RUNNING)
    # ordering diesel acknowledges it; gas ordered again pressurises the GVU again
    assert alarm_times(ev, "gas_trip", "off") == pytest.approx([25.0], abs=0.02)
    assert np.all(g.fuel_mode.values[t > 26.05] == dualfuel.TO_GAS)


def test_ccm_dropout_cuts_out_its_cylinder_and_slows_down(loop):
    g, ev = scenario(loop, "ccm1")
    for code in ("ccm_1_lost", "cylinder_1_cut_out", "slowdown"):
        assert alarm_times(ev, code) == pytest.approx([T_CCM + 0.5], abs=0.02), code
        assert alarm_times(ev, code, "off") == pytest.approx([T_OFF], abs=0.02), code
    t = g.t_s.values
    lost = (t > T_CCM + 0.52) & (t < T_OFF)
    assert np.all(g.inj_ms_1.values[lost] == 0.0) and g.inj_ms_2.values[lost].mean() > 5.0
    avg, ta = rev_mean(g, 63.0)
    slow = 0.65 * 97.0
    assert np.all(np.abs(avg[(ta > 14.0) & (ta < T_OFF)] - slow) < 1.0)      # at the slowdown speed
    assert avg[ta < T_CCM].max() > 88.0 and avg[-1] > 86.0                    # before, and after it returns


def test_failed_start_retries_then_stays_stopped_until_ordered_again(loop):
    g, ev = scenario(loop, "startfail")
    modes = ev[ev.code == "mode"]
    # 4 s on air, 2 s wait, three attempts, then stopped; the order withdrawn at 21 s and
    # given at 24 s. After the last attempt the crank rocks on the compression of its
    # sealed cylinders (to -9 rpm, measured; the start-air valve's non-return valve keeps
    # the charge in) and is at rest from about 23.2 s: the 0-200 rpm pickups read the
    # backward turn as invalid, and a start ordered then trips on lost pickups.
    assert modes.detail.tolist()[:8] == ["starting_air", "start_wait"] * 3 + ["stopped", "starting_air"]
    assert modes.t_s.tolist()[:8] == pytest.approx([0.01, 4.01, 6.01, 10.01, 12.01, 16.01, 18.01, 24.0], abs=0.015)
    assert alarm_times(ev, "start_retry")[0] == pytest.approx(4.01, abs=0.015)
    assert alarm_times(ev, "start_failed") == pytest.approx([18.01], abs=0.015)
    assert alarm_times(ev, "start_failed", "off") == pytest.approx([24.0], abs=0.015)
    rest = (g.t_s > 23.5) & (g.t_s < 24.0)
    assert np.all(g.speed_rpm.values[rest] == 0.0)          # at rest before the new order
    assert g.inj_ms_1.max() == 0.0                           # never fuel without rail pressure
    assert g.speed_rpm.max() > 10.0                          # the air did turn it


def test_sensor_disagreement_and_loss_alarms(loop):
    g, ev = scenario(loop, "sensors")
    assert alarm_times(ev, "speed_pickup_disagree") == pytest.approx([2.5], abs=0.02)   # 0.5 s debounce
    assert alarm_times(ev, "speed_pickup_disagree", "off") == pytest.approx([6.0], abs=0.02)
    assert alarm_times(ev, "rail_sensor_lost") == pytest.approx([4.0], abs=0.02)
    assert alarm_times(ev, "rail_sensor_lost", "off") == pytest.approx([8.0], abs=0.02)
    assert not alarm_times(ev, "rail_sensor_disagree") and not alarm_times(ev, "speed_pickup_lost")
    avg, ta = rev_mean(g, 60.0)
    assert np.all(np.abs(avg - 60.0) < 1.6)                  # the warm start's settling: 1.44 rpm
    # speed_b reads 5 rpm high: the crank-angle pickups' speed agrees with speed_a, which
    # governs (on the pickups' mean the engine ran 2.5 rpm low, down to 58.1 rpm); without
    # the fault the engine runs at 60.2-61.0 rpm then
    assert avg[(ta > 2.5) & (ta < 6.0)].min() > 59.5
