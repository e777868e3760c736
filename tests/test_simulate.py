"""es.simulate's machinery: host mode equals fused mode, a plain-Python controller in host
mode, a numerically failing scenario isolated from its batch, a mixed-fault batch equal to
the same scenarios run one by one, crank-angle windows, results written and read back."""
import dataclasses
import os

import jax
import numpy as np
import pandas as pd
import pytest

import enginesim as es
from enginesim.ecs import ReferenceECS
from enginesim.execution import fitting_batch

WARM = dict(initial=es.Initial(speed_rpm=80.0), commands=[es.Command(t_s=0.0, speed_setpoint_rpm=80.0)])


WIN = es.Window(0.8, 2.4, scenarios=("rail_a_lost",))    # two revolutions at 80 rpm


def mixed():
    return [
        es.Scenario(name="ccm2", duration_s=3.0, faults=[es.faults.CCMDropout(ccm=2, t_on_s=1.0, t_off_s=2.0)], **WARM),
        es.Scenario(name="rail_a_lost", duration_s=2.5, seed=3,
                    faults=[es.faults.SensorFault(sensor="rail_p_a", mode="loss", t_on_s=0.5)], **WARM),
        es.Scenario(name="load_step", duration_s=3.0, faults=[es.faults.LoadStep(t_on_s=1.0, scale=1.3)], **WARM),
        es.Scenario(name="start", duration_s=3.0, initial=es.Initial(crank_deg=100.0),
                    commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0)]),
    ]


@pytest.fixture(scope="module")
def fused():
    return es.simulate("x62df", mixed(), windows=[WIN])


def signal_columns(ts):
    """The numeric signals: not the keys, nor the codes' name columns (`ecs_mode_name`)."""
    return [c for c in ts.columns if c not in ("scenario", "t_s") and pd.api.types.is_numeric_dtype(ts[c])]


def assert_same_within_round_off(x, y):
    """Traces within float32 round-off of each range, the same events, cycles within 0.1 %."""
    a, b = x.timeseries(), y.timeseries()
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    names = [c for c in a.columns if c.endswith("_name")]
    assert names and a[names].equals(b[names])
    for col in signal_columns(a):
        scale = max(float(np.ptp(a[col])), 1.0)
        assert np.max(np.abs(a[col].values - b[col].values)) <= 2e-3 * scale, col
    pd.testing.assert_frame_equal(x.events(), y.events())
    pd.testing.assert_frame_equal(x.cycles(), y.cycles(), rtol=1e-3, atol=0.05)


def test_host_mode_equals_fused_mode(fused):
    """The same reference ECS called from Python each period: same traces within float32
    round-off (compiled separately, the two programs round differently)."""
    host = es.simulate("x62df", mixed(), mode="host", windows=[WIN])
    assert_same_within_round_off(fused, host)
    ca, cb = fused.crank(), host.crank()
    assert np.allclose(ca.p_cyl_bar_1, cb.p_cyl_bar_1, rtol=1e-3, atol=0.05)


@pytest.mark.parametrize("mode", ["fused", "host"])
def test_a_program_traces_its_period_once(fused, mode, monkeypatch):
    """Tracing a run's program traces the ECS period (the plant step and all) once: the
    fused chunk's two nested loops traced it four times (their shape queries traced their
    bodies again), host mode twice (its outputs' shapes from a trace of the period). The
    in-memory caches are cleared so the program is traced anew; the results are the
    fixture's, bit for bit (the compiled program comes from the session's cache)."""
    import enginesim.sim.fused as fused_mod
    import enginesim.sim.host as host_mod
    import enginesim.sim.period as period_mod
    calls = []
    period = period_mod.period

    def counted(*args, **kwargs):
        calls.append(1)
        return period(*args, **kwargs)
    for module in (fused_mod, host_mod, period_mod):     # wherever a caller finds it
        monkeypatch.setattr(module, "period", counted)
    jax.clear_caches()
    res = es.simulate("x62df", mixed(), mode=mode, windows=[WIN])
    assert len(calls) == 1
    if mode == "fused":
        pd.testing.assert_frame_equal(res.timeseries(), fused.timeseries())


def test_mixed_fault_batch_equals_one_by_one(fused):
    """Each scenario of the mixed batch run alone gives the same records, bit for bit
    (the driver runs at least two rows per device, so both are vector code). Alone in
    chunks of 0.5 s, so that the two (of 3 s and 2.5 s) share one compiled program; the
    batch ran in one chunk (chunks do not change a bit: test_streamed_timeseries...)."""
    full = fused.timeseries()
    for sc in mixed()[:2]:
        alone = es.simulate("x62df", [sc], progress=True, chunk_s=0.5).timeseries()   # a tqdm bar on stderr
        part = full[full.scenario == sc.name].reset_index(drop=True)
        pd.testing.assert_frame_equal(alone, part)


def test_crank_window_records_every_step(fused, x62):
    """The window holds one sample per plant step; p and V give a closed p-V loop whose
    area per cycle is the indicated work (IMEP x swept volume, 5 %)."""
    c = fused.crank()
    assert set(c.scenario) == {"rail_a_lost"}
    assert len(c) == 1600 and np.all(np.diff(c.step) == 1)
    assert c.t_s.iloc[0] == pytest.approx(0.801) and c.t_s.iloc[-1] == pytest.approx(2.4)
    swept_l = np.pi / 4 * 0.62 ** 2 * 2.658 * 1e3
    assert c.v_cyl_l_1.max() - c.v_cyl_l_1.min() == pytest.approx(swept_l, rel=0.01)
    # one full cycle of cylinder 1: from one crank wrap to the next
    wraps = np.flatnonzero(np.diff(c.crank_deg.values) < -300.0) + 1
    one = c.iloc[wraps[0]:wraps[1] + 1]
    work_j = -np.trapezoid(one.p_cyl_bar_1.values * 1e5, one.v_cyl_l_1.values * 1e-3)
    cyc = fused.cycles().query("scenario == 'rail_a_lost'")
    imep = cyc[(cyc.t_s > 0.8) & (cyc.t_s < 2.5)].imep_bar_1.mean()
    assert abs(work_j) == pytest.approx(imep * 1e5 * swept_l * 1e-3, rel=0.05)


def test_a_cycle_ends_to_the_step_so_a_revolution_is_360_deg(fused):
    """Consecutive rows of the cycles table are one revolution apart: where both fall in the
    crank window (a sample every step), the crank travelled 360 deg between their times,
    within one step's 0.48 deg at 80 rpm (timed at the ECS period's end they were up to 10
    steps off: 4.8 deg, the revolution speed then 1 rpm coarse)."""
    c = fused.crank()
    crank = np.degrees(np.unwrap(np.radians(c.crank_deg.values.astype(float))))
    t = fused.cycles().query("scenario == 'rail_a_lost'").t_s.values
    t = t[(t > c.t_s.iloc[0]) & (t <= c.t_s.iloc[-1])]
    assert len(t) >= 2
    at = [int(np.argmin(np.abs(c.t_s.values - x))) for x in t]
    assert np.abs(c.t_s.values[at] - t).max() < 1e-4          # on the step grid
    assert np.abs(np.diff(crank[at]) - 360.0).max() < 0.5


class NaNInjector:
    """The reference ECS, except that scenario `row` gets non-finite FCV commands from t_s
    on (a controller bug; a NaN timing angle would only never fire)."""

    def __init__(self, inner, row, t_s):
        self.inner, self.row, self.t_s = inner, row, t_s
        self.alarm_names, self.mode_names = inner.alarm_names, inner.mode_names
        self.fuel_mode_names = inner.fuel_mode_names

    def __hash__(self):
        return hash((self.inner, self.row, self.t_s))

    def __eq__(self, other):
        return isinstance(other, NaNInjector) and (self.inner, self.row, self.t_s) == (other.inner, other.row, other.t_s)

    def init(self, engine, b):
        # the row numbers travel in the state: on several devices each sees a block of rows
        return self.inner.init(engine, b), np.arange(b)

    def status(self, state):
        return self.inner.status(state[0])

    def step(self, state, sensors, t_s):
        import jax.numpy as jnp
        inner, rows = state
        inner, cmd = self.inner.step(inner, sensors, t_s)
        bad = (rows == self.row)[:, None] & (t_s >= self.t_s)
        return (inner, rows), dataclasses.replace(cmd, fcv_pct=jnp.where(bad, jnp.nan, cmd.fcv_pct))


def test_a_failing_scenario_is_stopped_and_spoils_nothing(fused):
    spec = es.load_engine("x62df")
    params = es.plant.make_params(spec)
    ctrl = NaNInjector(ReferenceECS(spec, params), row=2, t_s=1.5)
    res = es.simulate(spec, mixed(), controller=ctrl, windows=[WIN])
    s = res.scenarios().set_index("scenario")
    # a controller's non-finite command is the controller's error, named by its field
    assert list(s.status) == ["ok", "ok", "error", "ok"]
    f = s.loc["load_step"]
    assert f.failed_t_s == pytest.approx(1.5) and f.failed_stage == "controller"
    assert f.failed_detail == "command fcv_pct_1 is not finite"
    ts = res.timeseries()
    assert ts[ts.scenario == "load_step"].t_s.max() <= 1.52
    good = ts[ts.scenario != "load_step"].reset_index(drop=True)
    assert np.isfinite(good[signal_columns(ts)].values).all()
    ref = fused.timeseries()
    ref = ref[ref.scenario != "load_step"].reset_index(drop=True)
    pd.testing.assert_frame_equal(good, ref)                    # the others: bit for bit
    ev = res.events()
    assert ((ev.scenario == "load_step") & (ev.code == "scenario_failed")).sum() == 1
    assert res.failed == ["load_step"]


@pytest.mark.parametrize("n_ecs, warm", [(10, 10), (150, 1)])
def test_a_failed_row_goes_back_to_its_state_at_the_period_start(x62, params32, n_ecs, warm):
    """The driver's ECS period with a non-finite command for row 1, across the feedback
    ring's wrap (ring of 101: steps 100-109, and a 150-step period that visits slots
    twice): row 1 is flagged and its state, feedback ring included, is bit for bit the
    state at the period's start, and stays so; row 0 runs on as with the good command."""
    from enginesim import plant
    from enginesim.sim import period as driver
    batch = es.make_batch(x62, params32, [es.Scenario(name=n, duration_s=1.0, **WARM) for n in "ab"])
    table = {"t_s": batch.commands.t_s, **batch.commands.values, "soi_offsets_deg": batch.commands.soi_offsets_deg,
             "bus_loss": batch.bus_loss}
    table = jax.tree.map(lambda a: np.asarray(a, np.float32), table)
    good = plant.stack([plant.nominal_inputs(x62, fcv_pct=60.0)] * 2)
    fcv = np.array(good.fcv_pct)
    fcv[1] = np.nan
    bad = dataclasses.replace(good, fcv_pct=fcv)
    assert params32.ring == 101
    hl = driver.Health(failed=np.zeros(2, bool), fail_step=np.zeros(2, np.int32), fail_cmd=good,
                       cmd_bad=np.zeros(2, np.int32))
    cyc = np.full((2, 4, x62.n_cyl, driver.N_CYC), np.nan, np.float32)
    period = jax.jit(lambda c, cmd: driver.period(params32, batch.scen, table, c, cmd, n_ecs,
                                                   driver.WindowLayout((), ()), ())[0])
    carry = driver.primed(params32, batch.scen, (batch.state, hl, (), cyc))
    for _ in range(warm):
        carry = period(carry, good)
    start = carry[0]
    assert int(start.step[0]) == warm * n_ecs
    failed, ok = period(carry, bad), period(carry, good)
    np.testing.assert_array_equal(np.asarray(failed[1].failed), [False, True])
    again = period(failed, bad)
    for a, b, c, d in zip(*(jax.tree.leaves(x) for x in (failed[0], ok[0], start, again[0]))):
        np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(c)[1])
        np.testing.assert_array_equal(np.asarray(d)[1], np.asarray(c)[1])
        np.testing.assert_array_equal(np.asarray(a)[0], np.asarray(b)[0])
    assert not np.array_equal(np.asarray(ok[0].fb_ring)[1], np.asarray(start.fb_ring)[1])


class PlainGovernor:
    """A controller in plain Python and NumPy (no JAX): fixed FCVs, fuel by a P law on the
    first speed pickup, one injection duration for all cylinders."""

    def __init__(self, spec, setpoint_rpm):
        self.speed = spec.sensor_names.index("speed_a")
        self.setpoint = setpoint_rpm
        self.n_cyl, self.n_inj = spec.n_cyl, spec.injectors.per_cylinder
        self.seen = []

    def init(self, engine, batch_size):
        return {"calls": np.zeros(batch_size, np.int64)}

    def step(self, state, sensors, t_s):
        self.seen.append(type(sensors["values"]))
        speed = sensors["values"][:, self.speed]
        b = speed.shape[0]
        dur_s = np.clip(0.030 + 0.004 * (self.setpoint - speed), 0.0, 0.045)
        cmd = {"inj_dur": np.broadcast_to(dur_s[:, None, None], (b, self.n_cyl, self.n_inj)).copy(),
               "fcv_pct": np.full((b, 2), 55.0)}
        return {"calls": state["calls"] + 1}, cmd


def test_plain_python_controller_in_host_mode(x62):
    ctrl = PlainGovernor(x62, 80.0)
    done = []
    res = es.simulate(x62, [es.Scenario(name="p", duration_s=4.0, initial=es.Initial(speed_rpm=80.0))],
                      controller=ctrl, mode="host", progress=done.append)
    assert set(ctrl.seen) == {np.ndarray} and len(ctrl.seen) == 400
    assert done[-1] == 1.0 and np.all(np.diff(done) > 0)
    ts = res.timeseries()
    late = ts[ts.t_s > 2.0]
    assert late.speed_rpm.mean() == pytest.approx(80.0, abs=4.0)
    assert late.inj_ms_1.between(1.0, 45.0).all() and (late.fcv_pct_1 == 55.0).all()


def test_results_written_and_read_back(fused, tmp_path):
    out = fused.write(tmp_path / "res")
    assert sorted(p.name for p in out.iterdir()) == ["crank.parquet", "cycles.parquet", "events.parquet",
                                                     "manifest.json", "scenarios.parquet", "timeseries"]
    back = es.open_results(out)
    for name in ("timeseries", "cycles", "events", "scenarios", "crank"):
        pd.testing.assert_frame_equal(getattr(back, name)().reset_index(drop=True), getattr(fused, name)(),
                                      check_dtype=False)
    m = back.manifest()
    assert m["engine"] == "x62df" and m["seeds"]["rail_a_lost"] == 3 and m["dt_s"] == 1e-3
    assert m["engine_hash"] == es.load_engine("x62df").digest()


def test_open_results_rejects_an_incomplete_directory(tmp_path):
    (tmp_path / "timeseries").mkdir()
    with pytest.raises(FileNotFoundError, match="no manifest.json"):
        es.open_results(tmp_path)


def test_events_name_faults_commands_and_timing(fused):
    ev = fused.events()
    c = ev[ev.scenario == "ccm2"]
    on = c[(c.code == "CCMDropout")]
    assert list(zip(on.t_s, on.state)) == [(1.0, "on"), (2.0, "off")]
    assert (c.source == "rcs").sum() == 1


def test_cycles_do_not_depend_on_the_record_rate(fused):
    """Cycles are caught once per ECS period, so a 2 Hz record (longer than a revolution at
    80 rpm) reports the same cycles, bit for bit, as the 100 Hz one; every cylinder of a
    complete cycle is there, numbered without gaps, and pmax is in the running range."""
    slow = es.simulate("x62df", mixed()[:2], record_hz=2.0).cycles()
    ref = fused.cycles()
    ref = ref[ref.scenario.isin(["ccm2", "rail_a_lost"])].reset_index(drop=True)
    pd.testing.assert_frame_equal(slow, ref)
    for name, g in ref.groupby("scenario"):
        assert np.all(np.diff(g.cycle) == 1) and g.cycle.iloc[0] == 1, name
        assert len(g) >= 2 and np.isfinite(g.filter(like="pmax_bar_").values).all(), name
    warm = ref[ref.scenario == "rail_a_lost"]
    assert warm.filter(like="pmax_bar_").values.min() > 80.0


def test_streamed_timeseries_equals_the_in_memory_one(fused, tmp_path):
    """With `out`, each chunk's rows go to a Parquet part at once (1 s chunks: 3 parts);
    the tables equal those of the run kept in memory (the cycles, which leave the
    collector chunk by chunk, too), and write() completes the directory, the cycles table
    written a group of scenarios at a time, equal to cycles()."""
    out = tmp_path / "streamed"
    res = es.simulate("x62df", mixed(), windows=[WIN], out=out, chunk_s=1.0)
    assert len(list((out / "timeseries").glob("part-*.parquet"))) == 3
    pd.testing.assert_frame_equal(res.timeseries(), fused.timeseries())
    pd.testing.assert_frame_equal(res.events(), fused.events())
    res.write(out)            # before cycles(): the table is written from the collector's blocks
    pd.testing.assert_frame_equal(res.cycles(), fused.cycles())
    back = es.open_results(out)
    pd.testing.assert_frame_equal(back.timeseries(), fused.timeseries(), check_dtype=False)
    pd.testing.assert_frame_equal(back.cycles(), fused.cycles(), check_dtype=False)
    assert back.manifest()["scenarios"] == 4


def test_sub_batches_give_the_same_results(fused):
    """max_batch 2: the four scenarios run as two sub-batches through one program; every
    table equals the single batch's, bit for bit."""
    from enginesim.sim.fused import fused_chunk as _fused_chunk
    res = es.simulate("x62df", mixed(), windows=[WIN], max_batch=2)
    size = _fused_chunk._cache_size()
    assert res.manifest()["max_batch"] == 2
    for name in ("timeseries", "cycles", "events", "scenarios", "crank"):
        pd.testing.assert_frame_equal(getattr(res, name)(), getattr(fused, name)())
    es.simulate("x62df", mixed(), windows=[WIN], max_batch=2)
    assert _fused_chunk._cache_size() == size


class _Accelerator:
    """A device that reports its own memory, as a GPU does."""
    def __init__(self, limit):
        self.limit = limit

    def memory_stats(self):
        return None if self.limit is None else {"bytes_limit": self.limit, "bytes_in_use": 0}


def test_sub_batches_fit_the_devices_own_memory_where_they_report_it(x62):
    """The default sub-batch: a quarter of the machine's memory over the bytes a scenario
    needs, or of the devices' own memory (summed over them) where every device reports it
    and it is less; CPU devices report none."""
    from enginesim import plant
    from enginesim.sim.scenario import make_batch
    params = plant.make_params(x62)
    batch = make_batch(x62, params, mixed())
    host = fitting_batch(x62, batch, 100)
    assert host > 1000 and fitting_batch(x62, batch, 100, jax.devices()) == host
    big = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert fitting_batch(x62, batch, 100, [_Accelerator(big)] * 2) == host
    tenth = fitting_batch(x62, batch, 100, [_Accelerator(big // 20)] * 2)
    assert tenth == pytest.approx(host / 10, abs=1)
    # one device that does not report: the machine's memory
    assert fitting_batch(x62, batch, 100, [_Accelerator(big // 20), _Accelerator(None)]) == host
    assert fitting_batch(x62, batch, 100, [_Accelerator(1 << 20)]) == 8      # the floor


@pytest.fixture(scope="module")
def one_device():
    return es.simulate("x62df", mixed(), windows=[WIN], devices=1)


def test_one_device_equals_all_devices(fused, one_device):
    """Each device runs its rows as a program of its own: one device gives the same traces
    within float32 round-off (a separately compiled program rounds differently, as in host
    mode), the same events and the same cycles."""
    if len(jax.local_devices()) < 2:
        pytest.skip("one local device")
    assert one_device.manifest()["devices"] == 1 and fused.manifest()["devices"] >= 2
    assert_same_within_round_off(one_device, fused)


def short():
    """mixed() to 1.6 s: every fault has begun, and SHORT_WIN has a revolution in it."""
    return [dataclasses.replace(s, duration_s=1.6) for s in mixed()]


SHORT_WIN = es.Window(0.8, 1.6, scenarios=("rail_a_lost",))


def twelve():
    """short() three times over, the copies renamed and with their own seeds: 12 scenarios,
    16 rows on one device."""
    return [s if k == 0 else dataclasses.replace(s, name=f"{s.name}_{k}", seed=s.seed + 10 * k)
            for k in range(3) for s in short()]


@pytest.mark.parametrize("mode", ["fused", "host"])
def test_tiles_give_the_same_results(mode):
    """tile_rows 8: the device runs its 16 rows as two tiles of 8, one after the other (in
    host mode each period, the carry updated in place); every table equals the run of all
    16 at once, bit for bit (a lax.map over reshaped tiles rounded differently). Each of
    the first four scenarios equals its run in a batch of four (8 rows), bit for bit."""
    whole = es.simulate("x62df", twelve(), windows=[SHORT_WIN], devices=1, tile_rows=16, mode=mode)
    res = es.simulate("x62df", twelve(), windows=[SHORT_WIN], devices=1, tile_rows=8, mode=mode)
    assert res.manifest()["tile_rows"] == 8 and whole.manifest()["tile_rows"] == 16
    for name in ("timeseries", "cycles", "events", "scenarios", "crank"):
        pd.testing.assert_frame_equal(getattr(res, name)(), getattr(whole, name)())
    small = es.simulate("x62df", short(), windows=[SHORT_WIN], devices=1, mode=mode)
    assert small.manifest()["tile_rows"] == 8
    for name in ("timeseries", "cycles", "crank"):
        a = getattr(whole, name)()
        assert len(a), name
        a = a[a.scenario.astype(str).isin([s.name for s in short()])].reset_index(drop=True)
        a["scenario"] = a.scenario.astype(str)
        b = getattr(small, name)().reset_index(drop=True)
        b["scenario"] = b.scenario.astype(str)
        pd.testing.assert_frame_equal(a, b)


@pytest.mark.parametrize("per_dev, limit, expect", [(1, 128, (8, 8)), (4, 128, (8, 8)), (128, 128, (128, 128)),
                                                    (300, 128, (312, 104)), (257, 128, (264, 88)),
                                                    (2048, 128, (2048, 128)), (9, 8, (16, 8))])
def test_rows_are_padded_to_equal_tiles(per_dev, limit, expect):
    """Rows per device padded to the fewest equal tiles of at most tile_rows rows, each a
    multiple of 8 rows (by hand: 300 rows need 3 tiles of 100, rounded up to 104)."""
    from enginesim.execution import tiling as _tiling
    assert _tiling(per_dev, jax.local_devices(backend="cpu"), limit) == expect


@pytest.mark.parametrize("bad", [1, 12, 0, True])
def test_bad_tile_rows_is_one_clear_error(bad):
    with pytest.raises(es.ScenarioError, match=f"tile_rows: expected a positive multiple of 8, got {bad!r}"):
        es.simulate("x62df", mixed()[:1], tile_rows=bad)


def test_options_come_in_groups_or_as_keywords():
    """simulate's options: three typed groups (es.Timing, es.Recording, es.Execution), each
    field also a keyword of its own; a field given both ways, a group of the wrong type and
    an unknown keyword are one clear error each, before any work."""
    from enginesim.sim.plan import options
    t, r, e = options(es.Timing(dt_s=2e-3), None, es.Execution(mode="host"), {"record_hz": 10.0, "out_part": "p"})
    assert (t, r, e) == (es.Timing(dt_s=2e-3, record_hz=10.0), es.Recording(out_part="p"), es.Execution(mode="host"))
    assert options(keywords={"mode": "host", "tile_rows": 4})[2] == es.Execution(mode="host", tile_rows=4)
    sc = [es.Scenario(name="a", duration_s=0.1)]
    with pytest.raises(es.ScenarioError, match=r"^dt_s: given both as a keyword and in timing$"):
        es.simulate("x62df", sc, timing=es.Timing(dt_s=2e-3), dt_s=1e-3)
    with pytest.raises(es.ScenarioError, match=r"^execution: expected es.Execution, got dict$"):
        es.simulate("x62df", sc, execution={"mode": "host"})
    with pytest.raises(TypeError, match="unexpected keyword argument 'record_rate'"):
        es.simulate("x62df", sc, record_rate=10.0)
    with pytest.raises(es.ScenarioError, match=r"^mode: expected one of fused, host"):
        es.simulate("x62df", sc, execution=es.Execution(mode="hosted"))
