"""The dynamic air path (docs/physics.md "Air path"): turbine, compressor, blowers and the two
receivers against hand computation, and the
air path of the x62df in steady running and after a step of its speed setpoint."""
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import enginesim as es
from enginesim import plant
from enginesim.plant import airpath, thermo
from enginesim.plant.airpath import AirState

BAR = 1e5


def _with_air_path(tmp_path: Path, name: str) -> Path:
    """The bundled engine's file with its [air_path] enabled."""
    src = (Path(es.__file__).parent / "engines" / f"{name}.toml").read_text()
    assert "[air_path]" in src
    p = tmp_path / f"{name}-air.toml"
    p.write_text(src.replace("enabled = false", "enabled = true"))
    return p


@pytest.fixture(scope="module")
def air62(tmp_path_factory):
    return es.load_engine(_with_air_path(tmp_path_factory.mktemp("air"), "x62df"))


@pytest.fixture(scope="module")
def ap64(air62):
    params = plant.make_params(air62, dtype="float64")
    assert params.air is not None
    return params


def test_turbine_is_a_nozzle_with_its_isentropic_power(ap64):
    """Choked at 3.6 bar against 1.03: mdot = A p / sqrt(R T) sqrt(k) (2/(k+1))^((k+1)/(2(k-1)))
    with the engine file's flow kappa; power = eta mdot c_p T (1 - pr^((k-1)/k)) with the
    mixture's c_p and kappa at T (hand, numpy)."""
    p, ap = ap64, ap64.air
    y = (0.5, 0.5, 0.0, 0.0)
    p_e, t_e = 3.6 * BAR, 700.0
    flow, power = airpath.turbine(p, ap, p.thermo, y, jnp.asarray(p_e), jnp.asarray(t_e))
    r = 0.5 * float(p.thermo.r[0]) + 0.5 * float(p.thermo.r[1])
    cv = 0.5 * float(thermo.species_cv(p.thermo, 0, t_e)) + 0.5 * float(thermo.species_cv(p.thermo, 1, t_e))
    kf = float(p.kappa)
    choked = np.sqrt(kf) * (2.0 / (kf + 1.0)) ** ((kf + 1.0) / (2.0 * (kf - 1.0)))
    want_flow = float(ap.turbine_cda) * p_e / np.sqrt(r * t_e) * choked
    k = (cv + r) / cv
    want_power = float(ap.eta_t) * want_flow * (cv + r) * t_e * (1.0 - (float(ap.p_back) / p_e) ** ((k - 1.0) / k))
    assert float(flow) == pytest.approx(want_flow, rel=2e-3)
    assert float(power) == pytest.approx(want_power, rel=2e-3)


def test_compressor_speed_lines(ap64):
    """At rated rotor speed and the rated pressure ratio: the rated flow at the peak
    efficiency, its outlet at T2 = T1 (1 + (pr^((k-1)/k) - 1) / eta) and its power
    mdot (h(T2) - h(T1)) within 1 % of air's tabulated enthalpies (the c_p fits' accuracy); at half
    speed and a quarter of the rated rise, half the rated flow (phi = 1) at the peak
    efficiency less speed_drop (1 - 0.5)^2, read off its outlet temperature; along a speed
    line the flow falls as the delivery pressure rises."""
    p, ap = ap64, ap64.air
    w, pa = float(ap.omega_rated), float(ap.p_amb)
    pr = float(ap.pr_rated)
    flow, power, t2 = airpath.compressor(ap, p.thermo, jnp.asarray(w), jnp.asarray(pr * pa))
    assert float(flow) == pytest.approx(float(ap.m_rated), rel=1e-9)
    t1 = float(ap.t_amb)
    k = 1.0 + float(p.thermo.r[0]) / float(thermo.species_cv(p.thermo, 0, t1))
    want_t2 = t1 * (1.0 + (pr ** ((k - 1.0) / k) - 1.0) / float(ap.eta_c))
    assert float(t2) == pytest.approx(want_t2, rel=1e-9)
    # air's ideal-gas enthalpy, Cengel & Boles table A-17 (kJ/kg; an independent source)
    tab_t, tab_h = [290.0, 300.0, 460.0, 470.0, 480.0, 490.0], [290.16, 300.19, 462.02, 472.24, 482.49, 492.74]
    dh = (np.interp(want_t2, tab_t, tab_h) - np.interp(t1, tab_t, tab_h)) * 1e3
    assert 460.0 < want_t2 < 490.0
    assert float(power) == pytest.approx(float(flow) * dh, rel=1e-2)     # the c_p fits: within 1 %
    pr_half = 1.0 + 0.25 * (pr - 1.0)
    half, _, t2_half = airpath.compressor(ap, p.thermo, jnp.asarray(0.5 * w), jnp.asarray(pr_half * pa))
    assert float(half) == pytest.approx(0.5 * float(ap.m_rated), rel=1e-9)
    assert float(ap.eta_speed_drop) == 0.4                        # the bundled estimate
    eta_half = float(ap.eta_c) * (1.0 - 0.4 * 0.25)
    assert float(t2_half) == pytest.approx(t1 * (1.0 + (pr_half ** ((k - 1.0) / k) - 1.0) / eta_half), rel=1e-9)
    line = [float(airpath.compressor(ap, p.thermo, jnp.asarray(w), jnp.asarray(q * pa))[0])
            for q in np.linspace(2.0, pr + 0.5, 8)]
    assert all(b < a for a, b in zip(line, line[1:]))


def test_blowers_switch_with_hysteresis(ap64):
    """On below blower_on, off above blower_off, unchanged between; no flow while off, and
    the fan curve's flow against the rise over ambient while on."""
    ap = ap64.air
    on_p, off_p = float(ap.blower_on), float(ap.blower_off)
    mid = 0.5 * (on_p + off_p)
    seq = [(0.0, mid, 0.0), (0.0, on_p - 1e3, 1.0), (1.0, mid, 1.0), (1.0, off_p + 1e3, 0.0), (0.0, mid, 0.0)]
    for was, p_s, want in seq:
        on1, flow = airpath.blowers(ap, jnp.asarray(was), jnp.asarray(p_s))
        assert float(on1) == want, (was, p_s)
        rise = (p_s - float(ap.p_amb)) / float(ap.blower_rise)
        want_flow = want * float(ap.blower_flow) * np.sqrt(min(max(1.0 - rise, 0.0), 1.0))
        assert float(flow) == pytest.approx(want_flow, rel=1e-12, abs=1e-12)


def test_receivers_balance_mass_and_energy(ap64):
    """One step of the receivers with the rotor at rest and the blowers off above their
    switch-off pressure, so that only the ports draw on the scavenge receiver and only the
    turbine and the exhaust valves move the exhaust receiver: m1 = m0 + net inflow x dt, and
    m1 u(T1) = m0 u(T0) + net enthalpy inflow x dt to 1e-6 of that inflow."""
    p, ap = ap64, ap64.air
    th, dt = p.thermo, float(p.dt_s)
    s = AirState(p_scav=jnp.asarray(3.0 * BAR), t_scav=jnp.asarray(320.0), p_exh=jnp.asarray(2.8 * BAR),
                 t_exh=jnp.asarray(650.0), tc_omega=jnp.asarray(0.0), blower=jnp.asarray(0.0))
    y = (0.6, 0.4, 0.0, 0.0)
    port = (jnp.asarray(40.0), jnp.asarray(40.0 * 4.2e5))        # kg/s and W into the cylinders
    exhaust = (jnp.asarray(-45.0), jnp.asarray(-45.0 * 9.5e5))    # out of the cylinders
    s1, flows = airpath.advance(p, ap, s, y, port, exhaust, dt)
    assert float(flows["compressor"]) == 0.0 and float(flows["blower"]) == 0.0

    def content(pp, tt, yy, v):
        r = sum(w * float(th.r[i]) for i, w in enumerate(yy))
        u = sum(w * float(thermo.species_u(th, i, float(tt))) for i, w in enumerate(yy))
        m = float(pp) * v / (r * float(tt))
        return m, m * u

    air = (1.0, 0.0, 0.0, 0.0)
    m0, e0 = content(s.p_scav, s.t_scav, air, float(ap.v_scav))
    m1, e1 = content(s1.p_scav, s1.t_scav, air, float(ap.v_scav))
    assert m1 == pytest.approx(m0 - 40.0 * dt, rel=1e-12)
    assert e1 - e0 == pytest.approx(-40.0 * 4.2e5 * dt, rel=1e-6)
    m0, e0 = content(s.p_exh, s.t_exh, y, float(ap.v_exh))
    m1, e1 = content(s1.p_exh, s1.t_exh, y, float(ap.v_exh))
    m_t = float(flows["turbine"])
    h_t = sum(w * float(thermo.species_h(th, i, 650.0)) for i, w in enumerate(y))
    assert m_t > 0.0
    assert m1 == pytest.approx(m0 + (45.0 - m_t) * dt, rel=1e-12)
    assert e1 - e0 == pytest.approx((45.0 * 9.5e5 - m_t * h_t) * dt, rel=1e-6)


def test_engine_file_names_a_blower_band_the_wrong_way_round(tmp_path):
    src = _with_air_path(tmp_path, "x62df").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace("blower_off_bar = 2.1", "blower_off_bar = 1.7"))
    with pytest.raises(es.EngineFileError, match=r"air_path\.blower_off_bar: must be above blower_on_bar"):
        es.load_engine(bad)


@pytest.fixture(scope="module")
def air_runs(air62):
    """The x62df with its air path under the reference ECS: steady at 97 rpm, and a step of
    the speed setpoint from 77 to 88 rpm (50 to 75 % load on the propeller curve) at 8 s."""
    scen = [es.Scenario(name="rated", duration_s=30.0, initial=es.Initial(speed_rpm=97.0),
                        commands=[es.Command(t_s=0.0, speed_setpoint_rpm=97.0)]),
            es.Scenario(name="step", duration_s=30.0, initial=es.Initial(speed_rpm=77.0),
                        commands=[es.Command(t_s=0.0, speed_setpoint_rpm=77.0),
                                  es.Command(t_s=8.0, speed_setpoint_rpm=88.0)])]
    return es.simulate(air62, scen, record_hz=20.0)


def test_air_path_at_rated(air_runs):
    """Issue 28's rated targets of the air path: scavenge pressure 3.6-4.2 bar absolute, the
    exhaust receiver 280-480 degC and within 30 K of the cylinders' mass-mean outflow."""
    assert set(air_runs.scenarios().status) == {"ok"}
    ts, cy = air_runs.timeseries(), air_runs.cycles()
    ts, cy = ts[(ts.scenario == "rated") & (ts.t_s > 24.0)], cy[(cy.scenario == "rated") & (cy.t_s > 24.0)]
    assert 3.6 < ts.scav_p_bar.mean() < 4.2
    t_rec = ts.exh_rec_t_c.mean()
    t_out = np.mean([cy[f"exh_out_t_c_{i}"].mean() for i in range(1, 7)])
    assert 280.0 < t_rec < 480.0
    assert abs(t_rec - t_out) < 30.0, (t_rec, t_out)


def test_turbocharger_lags_a_step_of_the_speed_setpoint(air_runs):
    """From 77 to 88 rpm the scavenge pressure covers 90 % of its change in 3-15 s (the
    rotor's inertia against the turbine's surplus power), and it rises monotonically (to 2 %
    of the change) on the way."""
    ts = air_runs.timeseries()
    ts = ts[ts.scenario == "step"]
    t, p = ts.t_s.to_numpy(), ts.scav_p_bar.to_numpy()
    p0, p1 = p[(t > 6.0) & (t < 8.0)].mean(), p[t > 27.0].mean()
    assert p1 - p0 > 0.5
    after = t > 8.0
    t90 = t[after][np.argmax(p[after] - p0 >= 0.9 * (p1 - p0))] - 8.0
    assert 3.0 <= t90 <= 15.0, t90
    rise = np.maximum.accumulate(p[after])
    assert np.all(rise - p[after] < 0.02 * (p1 - p0) + 0.02)
