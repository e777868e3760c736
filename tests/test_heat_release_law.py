"""The engine file's choice of heat release law for the diesel (docs/physics.md "Heat
release laws"): the Wiebe function against a hand computation of its curve, its ignition
delay, one burn per injection and an injector stuck open; the engine file's keys; a
Wiebe engine running at its rating under the reference ECS; the bundled engines on the
paper's law."""
import math
import pathlib
import re

import jax.numpy as jnp
import numpy as np
import pytest

import enginesim as es
from enginesim.plant import combustion
from enginesim.plant.params import WiebeParams
from enginesim.spec import EngineFileError

A, M, DUR_DEG, DELAY_S = 6.908, 0.8, 60.0, 3e-3
OMEGA, DT = 10.0, 1e-3                       # rad/s (95.5 rpm), s


def _wp():
    f = lambda v: jnp.asarray(v, jnp.float64)
    return WiebeParams(a=f(A), m1=f(M + 1.0), duration=f(math.radians(DUR_DEG)), delay=f(DELAY_S))


def _run(fuel_per_step):
    """Cumulative demand after each step for one cylinder's main source."""
    ws = combustion.WiebeState(*(jnp.zeros((1, 2), jnp.float64),) * 4)
    out, total = [], 0.0
    for q in fuel_per_step:
        d, ws = combustion.wiebe_demand(_wp(), ws, jnp.asarray([[q, 0.0]], jnp.float64),
                                        jnp.asarray(OMEGA, jnp.float64), jnp.asarray(OMEGA * DT, jnp.float64))
        total += float(d[0, 0])
        out.append(total)
    return np.asarray(out)


def _x_hand(angle_rad):
    """The Wiebe fraction by hand: after the delay's angle, 1 - exp(-a u^(m+1))."""
    u = max(angle_rad - OMEGA * DELAY_S, 0.0) / math.radians(DUR_DEG)
    return 1.0 - math.exp(-A * u ** (M + 1.0))


def test_one_injection_burns_along_the_wiebe_curve():
    """0.05 kg injected in the first step: the released fuel after step k is 0.05 x(k dphi)
    to 1e-12, nothing within the ignition delay (3 ms: 3 steps), 99.9 % at the duration."""
    fuel, n = 0.05, 150                                     # 150 steps = 86 deg
    cum = _run([fuel] + [0.0] * (n - 1))
    hand = np.asarray([fuel * _x_hand((k + 1) * OMEGA * DT) for k in range(n)])
    np.testing.assert_allclose(cum, hand, rtol=0, atol=1e-12 * fuel)
    assert cum[2] == 0.0 and cum[3] > 0.0
    k_end = math.ceil((math.radians(DUR_DEG) + OMEGA * DELAY_S) / (OMEGA * DT))
    assert cum[k_end - 1] / fuel == pytest.approx(0.999, abs=2e-4)


def test_the_next_injection_starts_its_own_burn():
    """Once a burn's curve has run out, the next injection's burn starts again at angle 0:
    its curve is the first one's, shifted."""
    fuel, gap = 0.02, 250
    cum = _run([fuel] + [0.0] * (gap - 1) + [fuel] + [0.0] * (gap - 1))
    first, second = cum[:gap], cum[gap:] - cum[gap - 1]
    np.testing.assert_allclose(second, first, rtol=0, atol=1e-12)


def test_an_injector_stuck_open_releases_its_fuel_as_it_comes():
    """Fuel every step: one burn goes on, and once its curve has run out (past delay +
    duration) the release per step equals the injection per step to 1e-12; what is
    released never exceeds what was injected."""
    q, n = 1e-4, 400
    cum = _run([q] * n)
    injected = q * np.arange(1, n + 1)
    assert np.all(cum <= injected * (1 + 1e-12))
    np.testing.assert_allclose(np.diff(cum[-100:]), q, rtol=1e-9)


def test_running_start_resumes_the_burn_where_the_rest_is_left():
    """`wiebe_resume`: the angle at which the law has released fuel - unburnt; the law at
    that angle gives that share back (to 1e-9)."""
    fuel, left = np.array([0.05, 0.05, 0.05]), np.array([0.04, 0.01, 0.0])
    f, r, ang, _ = combustion.wiebe_resume(_wp(), fuel, left, OMEGA)
    assert f[2] == r[2] == ang[2] == 0.0
    for i in range(2):
        assert _x_hand(ang[i]) == pytest.approx(1.0 - left[i] / fuel[i], abs=1e-9)
        assert r[i] == pytest.approx(fuel[i] - left[i], rel=1e-12)


def _engine_file(tmp_path, law_line, drop_table=False):
    """The bundled x62df with its heat_release_law line replaced (and the Wiebe table dropped)."""
    src = (pathlib.Path(es.__file__).parent / "engines" / "x62df.toml").read_text()
    src = re.sub(r"(?m)^heat_release_law = .*$", law_line, src)
    if drop_table:
        i = src.index("[combustion.wiebe]")
        src = src[:i] + src[src.index("[safety_valve]"):]
    p = tmp_path / "engine.toml"
    p.write_text(src)
    return p


def test_engine_file_names_a_bad_law_and_a_missing_wiebe_table(tmp_path):
    with pytest.raises(EngineFileError, match=r"combustion\.heat_release_law: must be one of paper, wiebe"):
        es.load_engine(_engine_file(tmp_path, 'heat_release_law = "vibe"'))
    with pytest.raises(EngineFileError, match=r"\[combustion\.wiebe\]: missing table"):
        es.load_engine(_engine_file(tmp_path, 'heat_release_law = "wiebe"', drop_table=True))
    # the paper's law needs no Wiebe table
    assert es.load_engine(_engine_file(tmp_path, 'heat_release_law = "paper"', drop_table=True)).combustion.wiebe is None


def _rating(spec):
    sc = es.Scenario(name="r", duration_s=4.0, initial=es.Initial(speed_rpm=97.0),
                     commands=[es.Command(t_s=0.0, speed_setpoint_rpm=97.0)])
    r = es.simulate(spec, [sc], record_hz=50)
    assert r.scenarios().status.tolist() == ["ok"]
    ts, cy = r.timeseries(), r.cycles()
    assert ts.speed_rpm[ts.t_s > 2.0].mean() == pytest.approx(97.0, rel=0.01)
    cy = cy[cy.t_s > 2.0]
    col = lambda name: cy[[f"{name}_{i}" for i in range(1, spec.n_cyl + 1)]].to_numpy()
    return col("fuel_g"), col("burned_g"), col("pmax_bar"), col("pmax_deg")


def test_the_wiebe_law_at_the_rating(tmp_path):
    """The x62df with heat_release_law = "wiebe" (its file's estimates) at 97 rpm under the
    reference ECS for 4 s: it holds its speed within 1 %, every cycle's fuel burns (lambda
    about 2.4: burned 99-100.1 % of the injected), and the burn lifts the firing pressure
    above the compression's: pmax 150-180 bar, 3-20 deg after TDC."""
    spec = es.load_engine(_engine_file(tmp_path, 'heat_release_law = "wiebe"'))
    assert spec.combustion.wiebe.duration_deg == 35.0
    fuel, burned, pmax, ang = _rating(spec)
    assert np.all((burned > 0.99 * fuel) & (burned < 1.001 * fuel))
    assert np.all((pmax > 150.0) & (pmax < 180.0)), pmax
    assert np.all((ang > 3.0) & (ang < 20.0)), ang


def test_the_bundled_engines_keep_the_papers_law(x62, x92):
    """The bundled engines run the paper's law (docs/physics.md "Heat release laws" says
    why): the plant's program for them is the one before the choice existed (the golden
    results reproduce it bit for bit)."""
    assert x62.combustion.heat_release_law == x92.combustion.heat_release_law == "paper"
    assert es.plant.make_params(x62).wiebe is None
