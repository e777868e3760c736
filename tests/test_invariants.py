"""Engine invariants under property-based fault fuzzing (hypothesis, `enginesim.testing`).

Each example is a pair of scenarios run as one batch (a batch has at least two rows, so
the second is free), padded to its space's shape: all examples of an engine share one
compiled program. Profiles: ENGINESIM_HYPOTHESIS_PROFILE=ci (default) or nightly.
"""
import dataclasses
import math
import os

import pytest
from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st

import enginesim as es
from enginesim.sim import faults as flt
from enginesim.testing import FaultSpace, invariants as inv
from enginesim.testing import strategies as est

# examples per simulating property: each is a whole batch run (a pair of scenarios); the two
# heaviest (both engines' 20 s pairs, and 40 s pairs) draw half as many in ci, all in nightly
PROFILE = os.environ.get("ENGINESIM_HYPOTHESIS_PROFILE", "ci")
EXAMPLES = {"ci": 12, "nightly": 300}.get(PROFILE, 12)
HEAVY_EXAMPLES = {"ci": 6, "nightly": 300}.get(PROFILE, 6)
CHECKS = [HealthCheck.too_slow, HealthCheck.data_too_large]
SIM = settings(max_examples=EXAMPLES, suppress_health_check=CHECKS)
SIM_HEAVY = settings(max_examples=HEAVY_EXAMPLES, suppress_health_check=CHECKS)
SPACES = {name: FaultSpace(es.load_engine(name), duration_s=20.0, max_faults=3) for name in ("x62df", "x92")}
RECOVERY = FaultSpace(es.load_engine("x62df"), duration_s=40.0, max_faults=3, t_min_s=2.0, t_max_s=10.0)


def pairs(space, **kw):
    return st.tuples(est.scenarios(space, name="a", **kw), est.scenarios(space, name="b", **kw))


def simulate(space, scenarios, in_example=True):
    for sc in scenarios if in_example else ():
        note(repr(sc))
    return es.simulate(space.spec, list(scenarios), shape=space.shape(rows=2), record_hz=20)


@pytest.mark.parametrize("engine", sorted(SPACES))
def test_strategies_make_only_valid_scenarios(engine):
    # every draw validates against its engine (Scenario.validate raises otherwise)
    space = SPACES[engine]

    @settings(max_examples=200, deadline=None)
    @given(est.scenarios(space))
    def check(sc):
        sc.validate(space.spec)
        es.make_batch(space.spec, _params(engine), [sc], shape=space.shape())
        assert len(sc.faults) <= space.max_faults
        assert all(space.t_min_s <= f.t_on_s <= space.t_max_s for f in sc.faults)
    check()


_PARAMS = {}


def _params(engine):
    from enginesim import plant
    if engine not in _PARAMS:
        _PARAMS[engine] = plant.make_params(SPACES[engine].spec)
    return _PARAMS[engine]


def test_strategies_shrink_toward_the_simplest_fault():
    # the minimal scenario with a CCM dropout: the first module, at the earliest onset, permanent
    from hypothesis import find
    space = SPACES["x62df"]
    sc = find(est.scenarios(space), lambda s: any(isinstance(f, flt.CCMDropout) for f in s.faults),
              settings=settings(database=None, max_examples=2000))
    assert sc.faults == (flt.CCMDropout(ccm=1, t_on_s=space.t_min_s),)
    assert sc.seed == 0 and sc.initial.speed_rpm > 0


@SIM_HEAVY
@given(space=st.sampled_from(sorted(SPACES)).map(SPACES.get), data=st.data())
def test_any_fault_combination_keeps_the_engine_physical(space, data):
    """No NaN/inf, status ok (so the plant's physical envelope never tripped: actuator
    faults of every kind are among the draws), pressures physical, no overspeed beyond
    the trip's reaction, the rail below relief + band, and every detectable fault alarmed."""
    scs = data.draw(pairs(space))
    res = simulate(space, scs)
    assert inv.all_checks(space.spec, res, scs) == []


DETECTABLE = ("speed_a", "speed_b", "rail_p_a", "rail_p_b")


@st.composite
def detectable_fault_and_noise(draw, space):
    """One fault the ECS must alarm (a CCM dropout, the loss of or an offset on a
    redundant sensor) among up to two faults that do not mask it."""
    main = draw(st.one_of(est.faults(space, "CCMDropout"),
                          est.sensor_faults(space, DETECTABLE, modes=("loss", "offset"))))
    others = draw(st.lists(st.one_of(*(est.faults(space, k) for k in ("LoadStep", "BusLoss", "PumpFailure"))),
                           max_size=2))
    return [main, *others]


@SIM
@given(data=st.data())
def test_detectable_faults_raise_their_alarm(data):
    space = SPACES["x62df"]
    scs = data.draw(pairs(space, faults=detectable_fault_and_noise(space)))
    assume(any(inv.expected_alarms(space.spec, sc) for sc in scs))
    res = simulate(space, scs)
    assert inv.finite_and_ok(space.spec, res) == []
    assert inv.alarms_raised(space.spec, res, scs) == []


@st.composite
def recoverable_fault(draw, space):
    """One fault the reference ECS rides through, lasting 1-5 s: a CCM dropout (cut-out
    and slowdown while it lasts), a pump failure, a bus loss, a load change of up to
    20 %, or the loss of one of two redundant sensors."""
    pick = lambda d: draw(est.domain(d))
    t_on = space.onset(pick)
    t_off = round(t_on + draw(st.sampled_from([1.0, 2.0, 5.0])), 6)
    kind = draw(st.sampled_from(["CCMDropout", "PumpFailure", "BusLoss", "LoadStep", "SensorFault"]))
    spec = space.spec
    if kind == "CCMDropout":
        return [flt.CCMDropout(ccm=draw(st.integers(1, spec.ccm.count)), t_on_s=t_on, t_off_s=t_off)]
    if kind == "PumpFailure":
        return [flt.PumpFailure(pump=draw(st.integers(1, spec.fuel_pumps.count)), t_on_s=t_on, t_off_s=t_off)]
    if kind == "BusLoss":
        return [flt.BusLoss(t_on_s=t_on, t_off_s=t_off)]
    if kind == "LoadStep":
        scale = draw(st.sampled_from([0.8, 0.9, 1.1, 1.2]))
        return [flt.LoadStep(t_on_s=t_on, t_off_s=t_off, scale=scale)]
    sensor = draw(st.sampled_from(DETECTABLE))
    return [flt.SensorFault(sensor=sensor, mode="loss", t_on_s=t_on, t_off_s=t_off)]


@st.composite
def held_speed(draw, space, name):
    """Running at a service speed with that setpoint, one recoverable fault."""
    rated = space.spec.engine.rated_speed_rpm
    rpm = round(rated * draw(st.sampled_from([0.8, 0.6, 0.9, 0.7, 0.5])), 6)
    return es.Scenario(name=name, duration_s=space.duration_s, initial=es.Initial(speed_rpm=rpm),
                       commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)],
                       faults=draw(recoverable_fault(space)), seed=draw(st.integers(0, 2 ** 16 - 1)))


RECOVER_S = 15.0   # after a fault ends, the speed is back within 1 % of rated


@SIM_HEAVY
@given(data=st.data())
def test_engine_returns_to_its_setpoint_after_a_recoverable_fault(data):
    space = RECOVERY
    scs = data.draw(st.tuples(held_speed(space, "a"), held_speed(space, "b")))
    assert all(max(f.t_off_s for f in sc.faults) + RECOVER_S < sc.duration_s - 5 for sc in scs)
    res = simulate(space, scs)
    assert inv.finite_and_ok(space.spec, res) == []
    assert inv.recovered(space.spec, res, scs, within_s=RECOVER_S) == []


def test_invariants_catch_a_broken_run(x62):
    # the checks can fail: a planted overspeed, alarm loss and a pressure out of range
    space = SPACES["x62df"]
    sc = es.Scenario(name="a", duration_s=20.0, initial=es.Initial(speed_rpm=60.0),
                     commands=[es.Command(t_s=0.0, speed_setpoint_rpm=60.0)],
                     faults=[flt.CCMDropout(ccm=2, t_on_s=5.0, t_off_s=8.0)])
    res = simulate(space, [sc, dataclasses.replace(sc, name="b", faults=())], in_example=False)
    assert inv.all_checks(space.spec, res, [sc]) == []
    assert inv.recovered(space.spec, res, [sc], within_s=5.0) == []
    ts = res.timeseries()
    rows = ts.index[ts.scenario == "a"]
    ts.loc[rows[5], "speed_rpm"] = 1.15 * x62.engine.rated_speed_rpm + inv.overspeed_reaction_rpm(x62) + 0.1
    ts.loc[rows[6], "p_cyl_bar_3"] = -1.0
    ts.loc[rows[7], "rail_p_bar"] = math.inf
    ev = res.events()
    broken = type("Broken", (), {"timeseries": lambda s: ts, "events": lambda s: ev[ev.code != "ccm_2_lost"],
                                 "scenarios": res.scenarios, "run": res.run, "cycles": res.cycles})()
    assert any("speed" in v for v in inv.no_overspeed(x62, broken, [sc]))
    assert any("p_cyl_bar" in v for v in inv.pressures_physical(x62, broken))
    assert any("non-finite rail_p_bar" in v for v in inv.finite_and_ok(x62, broken))
    assert any("ccm_2_lost" in v for v in inv.alarms_raised(x62, broken, [sc]))
    assert inv.recovered(x62, res, [sc], within_s=40.0) != []   # no revolution left to judge
