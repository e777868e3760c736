"""The plant under faults stays physical: combustion bounded by the trapped air and by
ignition (hand-computed cases of `combustion.burn`), the cover's safety valve opening at
its set pressure, the balances of a steady cycle, and a stuck-open injector never burning
beyond the air it has (docs/physics.md)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import enginesim as es
from enginesim import plant
from enginesim.plant import combustion, thermo
from enginesim.plant.kinematics import piston


def _burn(params, demand_main, air, diesel, temp=900.0, sealed=True):
    one = lambda v: jnp.asarray([v], params.dt_s.dtype)
    demand = jnp.asarray([[demand_main, 0.0, 0.0]], params.dt_s.dtype)
    b = combustion.burn(params, demand, one(air), one(diesel), one(0.0), one(temp), jnp.asarray([sealed]))
    return combustion.Burn(*(float(x[0]) for x in b))


def test_no_oxygen_no_heat(params64):
    """A closed, hot cylinder with fuel and no air releases nothing."""
    b = _burn(params64, 0.01, air=0.0, diesel=0.05)
    assert b.main == 0.0 and b.air == 0.0


def test_no_ignition_when_open_or_cold(params64):
    """Fuel does not burn in an open cylinder, nor below the ignition temperature (250 degC)."""
    assert float(_burn(params64, 0.01, air=1.0, diesel=0.05, sealed=False).main) == 0.0
    assert float(_burn(params64, 0.01, air=1.0, diesel=0.05, temp=515.0).main) == 0.0
    assert float(_burn(params64, 0.01, air=1.0, diesel=0.05, temp=530.0).main) == pytest.approx(0.01)


def test_lambda_one_burns_completely(params64):
    """Fuel with air for exactly lambda = 1, released by the paper's PT1 law step by step,
    burns completely and leaves no air (hand computation: 14.5 kg air per kg diesel)."""
    fuel, afr = 0.05, 14.5
    assert float(params64.comb.afr[0]) == afr
    air, diesel, burned = fuel * afr, fuel, 0.0
    alpha, lhv, dt = float(params64.hr_alpha[0]), float(params64.lhvs[0]), float(params64.dt_s)
    rate = 0.0
    for k in range(400):                    # all injected in the first step, released by the PT1
        rate1 = rate + alpha * ((fuel * lhv / dt if k == 0 else 0.0) - rate)
        b = _burn(params64, 0.5 * (rate + rate1) * dt / lhv, air, diesel)
        air, diesel, burned, rate = air - b.air, diesel - b.main, burned + b.main, rate1
    assert burned == pytest.approx(fuel, rel=1e-6) and abs(air) < 1e-9 * fuel * afr


def test_rich_burn_is_bounded_by_the_air(params64):
    """Twice the fuel the air can burn: exactly the air's share burns."""
    b = _burn(params64, 0.1, air=14.5 * 0.04, diesel=0.1)
    assert b.main == pytest.approx(0.04, rel=1e-12) and b.air == pytest.approx(0.58, rel=1e-12)


@pytest.fixture(scope="module")
def closed_cylinder(x62, params64):
    """A state with cylinder 1 near TDC, closed, at a chosen pressure; one step of it."""
    scen = plant.scenario_params(x62, params64)
    inp = plant.nominal_inputs(x62, hold_speed=True)
    inp = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x, inp)
    step = jax.jit(plant.step)

    def run(p_bar):
        s = plant.init_state(params64, speed_rpm=97.0, crank_deg=2.0)
        _, vol, _ = piston(params64, s.crank - params64.tdc_angle)
        t = 1500.0
        m = p_bar * 1e5 * float(vol[0]) / (float(params64.thermo.r[0]) * t)
        s = dataclasses.replace(s, mass=s.mass.at[0].set(m), temp=s.temp.at[0].set(t))
        s = plant.prime(params64, scen, s)
        n = step(params64, scen, s, inp)
        return float(s.mass[0]), float(n.mass[0])
    return run


def test_safety_valve_opens_at_its_set_pressure(closed_cylinder, x62):
    """Below the opening pressure (210 bar) the closed cylinder keeps its mass to the last
    bit; above it the valve vents to the exhaust side."""
    sv = x62.safety_valve.opening_pressure_bar
    m0, m1 = closed_cylinder(0.99 * sv)
    assert m1 == m0
    m0, m1 = closed_cylinder(1.05 * sv)
    assert m1 < m0 * (1.0 - 1e-5)


def test_the_charge_properties(params64):
    """c_v of air at 300 K and 1200 K within 1 % of the ideal-gas tables (717, 886 J/(kg K));
    kappa falls with temperature and burned gas; u is zero at the reference temperature."""
    th = params64.thermo
    assert float(thermo.species_cv(th, 0, 300.0)) == pytest.approx(717.0, rel=0.01)
    assert float(thermo.species_cv(th, 0, 1200.0)) == pytest.approx(886.0, rel=0.01)
    air, hot, burned = (thermo.kappa(th, m, t) for m, t in (((1.0, 0, 0, 0), 300.0), ((1.0, 0, 0, 0), 1500.0),
                                                            ((0.0, 1.0, 0, 0), 1500.0)))
    assert 1.39 < float(air) < 1.41 and float(burned) < float(hot) < float(air)
    assert abs(float(thermo.species_u(th, 1, thermo.T_REF))) < 1e-6


@pytest.fixture(scope="module")
def steady_cycles():
    """The x62df at 97 rpm under the reference ECS, float64, 8 s; the last cycles."""
    res = es.simulate("x62df", [es.Scenario("steady", 8.0, es.Initial(speed_rpm=97.0))], dtype="float64")
    return res


def test_stuck_open_injector_never_burns_beyond_the_air():
    """Injector 1/1 stuck open from 1 s: every cycle of cylinder 1 burns at most what its
    trapped air allows (lambda >= 1 on the burned fuel), and the scenario stays ok."""
    res = es.simulate("x62df", [es.Scenario("stuck", 6.0, es.Initial(speed_rpm=97.0),
                                            faults=[es.faults.ActuatorFault("injector", (1, 1), "stuck_open", 1.0)])])
    assert res.scenarios().status.tolist() == ["ok"]
    cy = res.cycles()
    late = cy[cy.t_s > 2.0]
    assert len(late) >= 4
    burned_air = late.burned_g_1 * 14.5
    assert np.all(burned_air <= late.air_g_1 * (1 + 1e-3)), late[["burned_g_1", "air_g_1", "fuel_g_1"]]
    assert np.all(late.fuel_g_1 > 2 * late.burned_g_1)       # far more injected than burned


@pytest.fixture(scope="module")
def steady_cycle(x62):
    """The x62df at a held 97 rpm with its rated fuel per cycle (float64, 4 s): the last
    completed cycle of every cylinder."""
    params = plant.make_params(x62, dtype=jnp.float64)
    state = plant.init_state(params, speed_rpm=97.0)
    inputs = plant.nominal_inputs(x62, hold_speed=True, dtype="float64")
    ctrl = plant.fixed_fuel(x62, x62.rated_fuel_kg_per_cycle, dtype=jnp.float64)
    scen = plant.scenario_params(x62, params)
    out = plant.rollout(params, scen, state, inputs, 4000, every=1000, control=plant.fixed_fuel_control, ctrl=ctrl)
    return out.state.cycle


def test_a_steady_cycle_balances_mass_and_energy(steady_cycle, x62):
    """Per cylinder and cycle: the mass at its end is its mass at the start plus every
    flow in and out and the fuel injected, within 1e-6 of the cylinder mass; the energy
    closes within 0.5 % of the fuel heat: heat released + enthalpy in = work + enthalpy out
    + heat to the walls; and the fuel injected burns (lambda > 1)."""
    c = steady_cycle
    assert np.all(np.asarray(c.cycles) >= 3)
    assert np.max(np.abs(np.asarray(c.last_mass_err))) < 1e-6
    heat = np.asarray(c.last_heat).sum(axis=1)
    closure = (np.asarray(c.last_e_in) - np.asarray(c.last_e_out)) / heat
    assert np.max(np.abs(closure)) < 0.005, closure
    np.testing.assert_allclose(np.asarray(c.last_burned), np.asarray(c.last_fuel).sum(axis=1), rtol=1e-3)


def _held_cycle(x62, dt_s, seconds=2.0):
    params = plant.make_params(x62, dt_s=dt_s, dtype=jnp.float64)
    state = plant.init_state(params, speed_rpm=97.0)
    inputs = plant.nominal_inputs(x62, hold_speed=True, dtype="float64")
    ctrl = plant.fixed_fuel(x62, x62.rated_fuel_kg_per_cycle, dtype=jnp.float64)
    n = round(seconds / dt_s)
    out = plant.rollout(params, plant.scenario_params(x62, params), state, inputs, n, every=n // 4,
                        control=plant.fixed_fuel_control, ctrl=ctrl)
    return out.state.cycle


def test_dt_1ms_within_1pct_of_quarter_ms(x62):
    """With the composition and the bounded burn, a fired cycle at a held 97 rpm at dt 1 ms
    gives pmax and IMEP within 1 % of dt 0.25 ms."""
    a, b = _held_cycle(x62, 1e-3), _held_cycle(x62, 2.5e-4)
    for k in ("last_pmax", "last_imep"):
        ratio = np.asarray(getattr(a, k)) / np.asarray(getattr(b, k))
        assert np.all(np.abs(ratio - 1.0) < 0.01), (k, ratio)
