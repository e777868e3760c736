"""Physical facts of the plant core (stages actuation, cylinders, mechanics, evaluation)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import enginesim as es
from enginesim import plant
from enginesim.plant import cylinders, thermo
from enginesim.plant.mechanics import advance_speed, induced_torque
from enginesim.plant.params import RPM

from helpers import RESIDUALS, adiabatic, frozen_receivers, internal_energy, mixed_scenarios, replace, run, species_masses


def closed_valves(inputs):
    """Exhaust valve window of zero width (never open), no start air, no fuel (the default)."""
    return replace(inputs, evc=inputs.evo, sa_enable=inputs.sa_enable * 0)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_motoring_compression_is_isentropic(x62, dtype):
    """Ports and valve closed from port closing (220 deg) to TDC: the charge's entropy holds,
    integral(c_v(T) / T dT) = -R ln(V / V0) with the mixture's c_v(T) and R (`thermo`,
    the charge's recorded composition), to 1 % of the R ln(V0 / V) the compression spans;
    adiabatic walls (wall heat would lower the entropy: test_wallheat)."""
    params = adiabatic(plant.make_params(x62, dtype=dtype))
    state = plant.init_state(params, crank_deg=220.0, speed_rpm=97.0)
    inputs = closed_valves(plant.nominal_inputs(x62, hold_speed=True, dtype=dtype))
    _, rec = run(params, state, inputs, 240, spec=x62)   # 240 steps of 0.58 deg: 220 -> 359.7 deg
    crank = np.degrees(rec.crank.astype(float))
    assert crank[0] > 220 and crank[-1] > 359
    p = plant.cylinder_pressure(params, rec)[:, 0].astype(float)
    vol = np.asarray(plant.kinematics.piston(params, jnp.asarray(rec.crank))[1], dtype=float)
    assert p[-1] / p[0] > 15        # it really compressed
    th = jax.tree.map(lambda x: np.asarray(x, dtype=float), params.thermo)
    mass, temp = np.asarray(rec.mass, dtype=float)[:, 0], np.asarray(rec.temp, dtype=float)[:, 0]
    y = [m[:, 0] / mass for m in species_masses(rec)]
    cv = sum(yi * thermo.species_cv(th, i, temp) for i, yi in enumerate(y))
    r = sum(yi * th.r[i] for i, yi in enumerate(y))
    s_t = np.concatenate([[0.0], np.cumsum(0.5 * (cv[1:] / temp[1:] + cv[:-1] / temp[:-1]) * np.diff(temp))])
    ds = s_t + r * np.log(vol / vol[0])
    assert np.max(np.abs(ds)) < 0.01 * r[0] * np.log(vol[0] / vol[-1])


def test_closed_cylinder_conserves_mass_and_energy(params64, x62):
    """All restrictions shut, no heat: mass exact, U returns within 0.5 % of its peak after a
    revolution, and U + integral(p dV) stays constant within 0.5 % of that peak."""
    params = adiabatic(replace(params64, port_cd_width=params64.port_cd_width * 0))
    # air only, at the receivers' standstill state, turned at 100 rpm (600 steps per rev):
    # a running start's fired charge would lift the safety valve when a shut valve makes it
    # compress its burned gas again
    state = replace(plant.init_state(params, crank_deg=90.0), omega=jnp.asarray(100.0 * RPM))
    inputs = closed_valves(plant.nominal_inputs(x62, hold_speed=True, dtype="float64"))
    _, rec = run(params, state, inputs, 600, spec=x62)
    assert np.array_equal(rec.mass, np.broadcast_to(state.mass, rec.mass.shape))
    u0 = np.asarray(internal_energy(params, state), dtype=float)
    u = np.concatenate([u0[None], internal_energy(params, rec)])
    # (against the revolution's largest U: the charge starts at 25 degC, where U's datum is)
    assert np.max(np.abs(u[-1] - u0) / u.max(axis=0)) < 0.005
    p = np.concatenate([np.asarray(plant.cylinder_pressure(params, state))[None],
                        plant.cylinder_pressure(params, rec)])
    crank = np.concatenate([[float(state.crank)], rec.crank])
    _, vol, _ = plant.kinematics.piston(params, jnp.asarray(crank)[:, None] - params.tdc_angle)
    vol = np.asarray(vol)
    work = np.concatenate([np.zeros((1, 6)), np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(vol, axis=0), axis=0)])
    assert np.max(np.abs(u + work - u0) / u.max(axis=0)) < 0.005


def test_induced_torque_equals_pressure_times_volume_derivative(params64, x62):
    """The paper's torque formula against -dE/dphi = (p - p_scav) dV/dphi, with V(phi) coded
    here from the geometry and differentiated numerically."""
    g = x62.geometry
    r, l = g.stroke_mm / 2e3, g.conrod_mm / 1e3
    area = math.pi / 4 * (g.bore_mm / 1e3) ** 2

    def volume(phi):
        return area * (r * (1 - np.cos(phi)) + l - np.sqrt(l ** 2 - (r * np.sin(phi)) ** 2))

    phi = np.radians(np.arange(-179.0, 180.0, 7.0))
    h = 1e-6
    dvdphi = (volume(phi + h) - volume(phi - h)) / (2 * h)
    rng = np.random.default_rng(0)
    p, p_scav = rng.uniform(2e5, 180e5, phi.shape), 3.5e5
    _, _, lever = plant.kinematics.piston(params64, jnp.asarray(phi))
    torque = np.asarray(jax.vmap(lambda pp, gg: induced_torque(params64, pp[None], p_scav, gg[None]))(
        jnp.asarray(p), lever))
    ref = (p - p_scav) * dvdphi
    big = np.abs(ref) > 1e-3 * np.abs(ref).max()
    assert np.all(np.abs(torque[big] / ref[big] - 1) < 0.005)
    assert np.all(np.abs(torque - ref) < 0.005 * np.abs(ref).max())


@pytest.fixture(scope="module")
def settled(steady):
    return steady("x62df")


def test_constant_fuel_settles_where_torques_balance(settled):
    assert abs(settled.torque_balance_error) < 0.01


def test_fixed_fuel_runs_near_rating_in_the_class_ranges(settled):
    """Issue 2 item 5: near 97 rpm, pmax 130-190 bar, indicated efficiency 48-58 %."""
    assert settled.speed_rpm == pytest.approx(97.0, rel=0.03)
    assert all(130 < p < 190 for p in settled.pmax_bar)
    assert 0.48 < settled.indicated_efficiency < 0.58
    assert all(0 < a < 25 for a in settled.pmax_deg)     # peak after TDC
    assert max(settled.imep_bar) - min(settled.imep_bar) < 0.01 * max(settled.imep_bar)


@pytest.mark.parametrize("speed_rpm", [-20.0, 47.0, 97.0])
def test_running_friction_is_the_engine_files_fmep_in_speed(params64, x62, speed_rpm):
    """No gas torque and no load: one step decelerates by dt FMEP(n) z D^2 r / (4 J), with
    FMEP = a + b |n| + c n^2 from the engine file (docs/physics.md "Friction"), by hand,
    to 1e-9; against the motion in either direction."""
    m, g = x62.mechanics, x62.geometry
    n = abs(speed_rpm)
    fmep_pa = (m.friction_mep_bar + m.friction_mep_linear_bar_per_rpm * n
               + m.friction_mep_quadratic_bar_per_rpm2 * n ** 2) * 1e5
    torque = fmep_pa * g.cylinders * (g.bore_mm / 1e3) ** 2 * (g.stroke_mm / 2e3) / 4
    inputs = replace(plant.nominal_inputs(x62, dtype="float64"), load_scale=0.0)
    with jax.enable_x64(True):
        omega1 = float(advance_speed(params64, jnp.float64(speed_rpm * RPM), 0.0, inputs))
    expected = speed_rpm * RPM - math.copysign(1.0, speed_rpm) * 1e-3 * torque / m.inertia_kg_m2
    assert omega1 == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # the speed terms matter: 1.25 bar at rated, 1.08 at 47 rpm, 1.03 at 20 rpm
    assert fmep_pa / 1e5 == pytest.approx({20.0: 1.027, 47.0: 1.084, 97.0: 1.25}[n], abs=0.002)


def test_standstill_without_air_or_fuel_does_not_move(params32, x62):
    angles = np.arange(0.0, 360.0, 30.0)
    states = plant.stack([plant.init_state(params32, crank_deg=a) for a in angles])
    inputs = plant.stack([plant.nominal_inputs(x62)] * len(angles))
    final, rec = run(params32, states, inputs, 60_000, every=1000, spec=x62)
    assert np.all(rec.omega == 0.0)
    assert np.array_equal(np.asarray(final.crank), np.asarray(states.crank))


def test_start_air_breaks_away_from_every_angle(params32, x62):
    angles = np.arange(0.0, 360.0, 15.0)
    states = plant.stack([plant.init_state(params32, crank_deg=a) for a in angles])
    inputs = plant.stack([plant.nominal_inputs(x62, start_air=True)] * len(angles))
    final, _ = run(params32, states, inputs, 3000, every=100, spec=x62)
    speed = np.asarray(final.omega) / RPM
    assert np.all(speed > 5.0), speed


def test_batch_equals_single_runs_float64(params64, x62):
    """A scenario's results do not depend on the batch it runs in: each scenario of a mixed
    batch equals its run alone, bit for bit in float64. Alone, the warm diesel scenarios'
    batches skip the start-air and gas valves' flows and the pilot injection, and read
    their fault rows as one slice; in the mixed batch the others need all of them (the
    step's batch-level skips). Both batches have 8 rows, as the driver pads them
    (`execution.tiling`): the mixed batch's five scenarios and three copies of the last,
    "alone" eight copies. XLA's CPU code leaves what does not fill an 8-lane vector to a
    scalar loop that rounds differently (the 5th row of 5 differed by one unit in the last
    place), and compiles a batch of one to scalar code altogether: the unbatched run
    agrees within 1e-11 of each signal's scale; integer state exactly."""
    states, inputs, scens = mixed_scenarios(x62, params64)
    pad = lambda xs: plant.stack(list(xs) + [xs[-1]] * (8 - len(xs)))
    _, batch = run(params64, pad(states), pad(inputs), 2000, every=100, scen=pad(scens))
    for i, (s, ip, sc) in enumerate(zip(states, inputs, scens)):
        _, alone = run(params64, plant.stack([s] * 8), plant.stack([ip] * 8), 2000, every=100,
                       scen=plant.stack([sc] * 8))
        _, single = run(params64, s, ip, 2000, every=100, scen=sc)
        paths = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(single)[0]]
        for where, got, two, want in zip(paths, jax.tree.leaves(batch), jax.tree.leaves(alone), jax.tree.leaves(single)):
            np.testing.assert_array_equal(got[i], two[0], err_msg=f"{where} scenario {i}")
            np.testing.assert_array_equal(two[0], two[7])
            if np.issubdtype(want.dtype, np.integer):
                np.testing.assert_array_equal(got[i], want)
            elif where in RESIDUALS:
                np.testing.assert_allclose(got[i], want, rtol=0, atol=RESIDUALS[where][1], err_msg=where)
            elif want.size:
                np.testing.assert_allclose(got[i], want, rtol=1e-11, atol=1e-11 * np.max(np.abs(want)))


def fixed_fuel_run(x62, n_steps, *, dt_s=1e-3, dtype="float64", fuel_kg=None, hold=False, frozen=False,
                   crank_deg=0.0, speed_rpm=97.0, every=10):
    params = plant.make_params(x62, dt_s=dt_s, dtype=dtype)
    if frozen:
        params = frozen_receivers(params)
    state = plant.init_state(params, crank_deg=crank_deg, speed_rpm=speed_rpm)
    inputs = plant.nominal_inputs(x62, hold_speed=hold, dtype=dtype)
    fuel = x62.rated_fuel_kg_per_cycle if fuel_kg is None else fuel_kg
    ctrl = plant.fixed_fuel(x62, fuel, dtype=dtype)
    return run(params, state, inputs, n_steps, every=every, spec=x62,
               control=plant.fixed_fuel_control, ctrl=ctrl)


def test_dt_convergence_1ms_within_2pct_of_0p1ms(x62):
    """Motored pmax and fired IMEP at a held 97 rpm after 3 revolutions."""
    n = {1e-3: 1860, 1e-4: 18600}
    mot = [fixed_fuel_run(x62, n[dt], dt_s=dt, fuel_kg=0.0, hold=True, frozen=True)[0].cycle.last_pmax
           for dt in n]
    fired = [fixed_fuel_run(x62, n[dt], dt_s=dt, hold=True, frozen=True)[0].cycle for dt in n]
    assert np.all(np.abs(mot[0] / mot[1] - 1) < 0.02)
    assert np.all(np.abs(fired[0].last_imep / fired[1].last_imep - 1) < 0.02)
    for c in fired:   # the fixed-fuel loop delivers the fuel it was asked for (1 %)
        np.testing.assert_allclose(c.last_fuel[:, 0], x62.rated_fuel_kg_per_cycle, rtol=0.01)


def test_first_reported_cycle_holds_one_injection(x62):
    """A start begins mid-cycle: the fuel of that partial cycle must not be added to the
    first complete cycle (every cylinder completes one within 1.5 s at 97 rpm)."""
    final, _ = fixed_fuel_run(x62, 1500, hold=True)
    assert np.all(final.cycle.cycles >= 1)
    np.testing.assert_allclose(final.cycle.last_fuel[:, 0], x62.rated_fuel_kg_per_cycle, rtol=0.05)


def test_float32_matches_float64_over_600s(x62):
    runs = {}
    for dt in ("float32", "float64"):
        final, rec = fixed_fuel_run(x62, 600_000, dtype=dt, crank_deg=212.0, speed_rpm=80.0, every=1000)
        assert int(final.step) == 600_000
        runs[dt] = np.asarray(rec.omega, dtype=float)
    assert np.max(np.abs(runs["float32"] / runs["float64"] - 1)) < 0.005


def test_float32_state_stays_float32(params32, x62):
    s = jax.jit(plant.step)(params32, plant.scenario_params(x62, params32), plant.init_state(params32, speed_rpm=50.0),
                            plant.nominal_inputs(x62, inj_dur_s=0.02))
    for leaf in jax.tree.leaves(s):
        assert leaf.dtype in (jnp.float32, jnp.int32), leaf.dtype


def test_crank_wraps_and_counts_revolutions(params32, x62):
    state = plant.init_state(params32, speed_rpm=100.0)              # 600 steps per revolution
    final, rec = run(params32, state, plant.nominal_inputs(x62, hold_speed=True), 6000, every=10, spec=x62)
    # 10 revolutions exactly; float32 rounding may leave the crank a hair before 2 pi.
    total = int(final.rev) * 2 * np.pi + float(final.crank)
    assert total == pytest.approx(20 * np.pi, abs=1e-3)
    assert np.all((rec.crank >= 0) & (rec.crank < 2 * np.pi))
    assert np.all(np.diff(rec.rev) >= 0) and int(rec.rev[299]) in (4, 5)


def test_filling_a_rigid_vessel_brings_the_flow_work(params64):
    """A closed, rigid cylinder (dV/dt 0, no heat, no fuel) filled from the scavenge receiver
    at 4 bar and 320 K from 1 bar at 320 K: the first law of the filling,
    m1 u(T1) - m0 u(T0) = (m1 - m0) h_in with h_in = u(T_r) + R T_r on u's own datum,
    within 0.5 %; and the charge ends hotter than the air that came in (an ideal gas
    filling an evacuated vessel ends at kappa T_r). With h_in taken as zero at 298 K as
    well (the datum before this test), the left side falls short by R x 298 K per kg,
    about 80 % of h_in."""
    p = params64
    c = p.n_cyl
    vol = jnp.full((c,), 0.5)
    t_r, p_r, t0, p0 = 320.0, 4.0e5, 320.0, 1.0e5
    r_air = float(p.thermo.r[0])
    m = p0 * vol / (r_air * t0)
    t = jnp.full((c,), t0)
    zero = jnp.zeros((c,))
    res = cylinders.reservoirs(p, jnp.zeros(3), p_r, t_r, p_r, t_r, (p_r, 1.0))
    # every restriction shut but the scavenge port (gas admission included: 5 on the x62df)
    cda = (jnp.full((c,), 2e-3),) + (zero,) * (len(res.p) - 1)
    b = cylinders.Boundary(vol, zero, cda, zero)
    ch = cylinders.Charge(y=(jnp.ones((c,)), zero, zero, zero), r=jnp.full((c,), r_air), inject=zero,
                          burn=(zero, zero))
    m0, u0 = m, thermo.species_u(p.thermo, 0, t, jnp)
    fill = jax.jit(lambda m, t: jax.lax.fori_loop(0, 1500, lambda _, mt: cylinders.advance(p, *mt, ch, b, b, res)[:2],
                                                  (m, t)))
    m, t = fill(m, t)
    u1 = thermo.species_u(p.thermo, 0, t, jnp)
    h_in = float(thermo.species_u(p.thermo, 0, t_r, jnp)) + r_air * t_r
    assert float(m[0] * r_air * t[0] / vol[0]) > 3.5e5          # it did fill
    lhs, rhs = np.asarray(m * u1 - m0 * u0), np.asarray((m - m0) * h_in)
    np.testing.assert_allclose(lhs, rhs, rtol=5e-3)
    assert np.all(np.asarray(t) > t_r + 40.0)


def test_make_params_gives_one_params_per_engine_step_and_dtype(x62):
    """Equal engine files, steps and dtypes share one (immutable) params; any other gives
    its own, with its own step and dtype."""
    again = es.load_engine("x62df")
    a = plant.make_params(x62, dt_s=1e-3)
    assert plant.make_params(again, dt_s=0.001, dtype="float32") is a
    b = plant.make_params(x62, dt_s=5e-4)
    c = plant.make_params(x62, dt_s=1e-3, dtype="float64")
    assert b is not a and float(b.dt_s) == pytest.approx(5e-4)
    assert c is not a and c.dt_s.dtype == np.float64 and a.dt_s.dtype == np.float32
