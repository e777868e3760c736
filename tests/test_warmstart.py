"""Running starts (docs/physics.md "Running starts"): a scenario that starts at speed starts
in the steady running of that speed, so its speed does not dip while it settles."""
import math

import numpy as np
import pytest

import enginesim as es
from enginesim import plant
from enginesim.plant import warmstart
from enginesim.plant.kinematics import piston
from enginesim.plant.thermo import species_cv

DEG = math.pi / 180.0


def _vol(params, local_deg):
    return float(piston(params, np.float64(local_deg * DEG))[1])


def _entropy_change(th, masses, t0, t1, n=4001):
    """Integral of c_v(T) / T dT of the mixture from t0 to t1 (trapezoid on a fine grid):
    an isentrope's reference, independent of the sub-stepped energy balance."""
    t = np.linspace(t0, t1, n)
    total = sum(masses)
    cv = sum(m * species_cv(th, i, t) for i, m in enumerate(masses)) / total
    f = cv / t
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)))


def test_steady_point_by_hand(params64, x62):
    """At rated the fuel is the rated fuel and the load is indicated over rated power:
    1 + FMEP / BMEP, FMEP = a + b n + c n^2 from the engine file (rel 1e-9)."""
    om = float(params64.rated_omega)
    assert warmstart.steady_fuel(params64, om) == pytest.approx(x62.rated_fuel_kg_per_cycle, rel=1e-9)
    m = x62.mechanics
    n = x62.engine.rated_speed_rpm
    fmep = m.friction_mep_bar + m.friction_mep_linear_bar_per_rpm * n + m.friction_mep_quadratic_bar_per_rpm2 * n * n
    g = x62.geometry
    vs = math.pi / 4 * (g.bore_mm / 1e3) ** 2 * g.stroke_mm / 1e3
    bmep = x62.engine.rated_power_kw * 1e3 / (vs * g.cylinders * n / 60.0) / 1e5
    assert warmstart.steady_load(params64, om) == pytest.approx(1.0 + fmep / bmep, rel=1e-6)
    # the propeller law at 60 % speed, half the curve: torque scales with n^2 and the scale
    low = warmstart.indicated_torque(params64, 0.6 * om, 0.5) - warmstart.indicated_torque(params64, 0.6 * om, 0.0)
    high = warmstart.indicated_torque(params64, om, 1.0) - warmstart.indicated_torque(params64, om, 0.0)
    assert low / high == pytest.approx(0.5 * 0.36, rel=1e-12)


def test_sealed_charge_is_isentropic_outside_the_burn_and_keeps_mass(params64):
    """Compression from the trapping angle (air only) and expansion after the burn (burned
    gas and the air left) follow their isentropes within 0.2 % of the entropy change; the
    charge is the trapped air plus the fuel, of which (1 + AFR) x fuel is burned gas."""
    th = params64.thermo
    p_trap, t_trap, fuel = 3.9e5, 318.0, 0.08
    trap_deg = math.degrees(float(params64.trap_angle))
    local = np.radians(np.array([[340.0, 60.0, 90.0, 10.0]]))
    mass, temp, burned, unburnt = warmstart.sealed_charge(params64, local, p_trap, t_trap, fuel)
    r_air = float(th.r[0])
    air0 = p_trap * _vol(params64, trap_deg) / (r_air * t_trap)
    # compression of air: int c_v / T dT = R ln(V0 / V1)
    lhs = _entropy_change(th, (1.0, 0.0, 0.0, 0.0), t_trap, temp[0, 0])
    rhs = r_air * math.log(_vol(params64, trap_deg) / _vol(params64, 340.0))
    assert lhs == pytest.approx(rhs, rel=2e-3)
    assert mass[0, 0] == pytest.approx(air0, rel=1e-12) and burned[0, 0] == 0.0
    # after the burn: all the fuel burned, its mass in the cylinder
    afr = float(params64.comb.afr[0])
    assert mass[0, 1] == pytest.approx(air0 + fuel, rel=1e-12)
    assert burned[0, 1] == pytest.approx((1.0 + afr) * fuel, rel=1e-12) and unburnt[0, 1] == 0.0
    masses = (mass[0, 1] - burned[0, 1], burned[0, 1], 0.0, 0.0)
    r_mix = (masses[0] * r_air + masses[1] * float(th.r[1])) / mass[0, 1]
    lhs = _entropy_change(th, masses, temp[0, 1], temp[0, 2])
    rhs = r_mix * math.log(_vol(params64, 60.0) / _vol(params64, 90.0))
    assert lhs == pytest.approx(rhs, rel=2e-3)
    # part-way through the burn: the rest of the fuel unburnt, the pressure below the
    # engine's pmax limit
    assert 0.0 < unburnt[0, 3] < fuel and mass[0, 3] == pytest.approx(air0 + fuel, rel=1e-12)
    p10 = mass[0, 3] * r_air * temp[0, 3] / _vol(params64, 10.0)
    assert 100e5 < p10 < 1e5 * 175.0


def test_initial_states_together_equal_one_by_one(params32):
    """Building several initial conditions in one pass gives each the bits it has alone."""
    keys = [(0.0, 97.0, 1.0), (20.0, 60.0, 0.8), (212.0, 0.0, 1.0), (45.0, 75.0, 1.0)]
    together = plant.init_states(params32, keys)
    for key, s in zip(keys, together):
        alone = plant.init_state(params32, crank_deg=key[0], speed_rpm=key[1], load_scale=key[2])
        for a, b in zip(np.asarray(s.mass), np.asarray(alone.mass)):
            assert a.tobytes() == b.tobytes()
        for f in ("temp", "burned", "diesel", "heat_rate", "load"):
            assert np.asarray(getattr(s, f)).tobytes() == np.asarray(getattr(alone, f)).tobytes(), f


SPEEDS = (97.0, 60.0)
CRANKS = (0.0, 20.0)


@pytest.fixture(scope="module")
def started():
    scs = [es.Scenario(name=f"v{int(v)}_c{int(c)}", duration_s=3.0, initial=es.Initial(crank_deg=c, speed_rpm=v),
                       commands=[es.Command(t_s=0.0, speed_setpoint_rpm=v)], seed=0)
           for v in SPEEDS for c in CRANKS]
    return es.simulate("x62df", scs, record_hz=100, mode="fused").timeseries()


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize("crank", CRANKS)
def test_a_running_start_does_not_dip_more_than_1pct(started, speed, crank):
    """Under the reference ECS, the speed over any one revolution (what a tachometer reads)
    stays within 1 % of the starting speed, and the scavenge pressure within 1 % of its
    start (it rose 3 % over 8 s at 97 rpm when the receivers started at the brake load)."""
    d = started[started.scenario == f"v{int(speed)}_c{int(crank)}"]
    sp = d.speed_rpm.to_numpy()
    n = int(round(100 * 60.0 / speed))
    rev_mean = np.convolve(sp, np.ones(n) / n, mode="valid")
    assert rev_mean.min() >= 0.99 * speed, rev_mean.min()
    scav = d.scav_p_bar.to_numpy()
    assert np.abs(scav[-50:].mean() / scav[:5].mean() - 1.0) < 0.01


def test_remembered_charge_gives_sealed_charges_bits_and_is_read_only(params64):
    """The running start's memo: a second call with equal arguments returns the kept
    result, which is `sealed_charge`'s bit for bit, and cannot be written into."""
    local = np.linspace(-1.5, 1.0, 6).reshape(1, 6)
    args = (local, np.asarray([[3.2e5]]), np.asarray([[330.0]]), np.asarray([[0.02]]))
    first = warmstart.remembered_charge(params64, *args)
    again = warmstart.remembered_charge(params64, *(np.array(a) for a in args))
    assert again is first
    fresh = warmstart.sealed_charge(params64, *args)
    assert all(a.tobytes() == b.tobytes() for a, b in zip(first, fresh))
    with pytest.raises(ValueError):
        first[0][0, 0] = 1.0
    other = warmstart.remembered_charge(params64, args[0], args[1] * 1.01, *args[2:])
    assert other is not first and not np.array_equal(other[0], first[0])
