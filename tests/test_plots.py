"""enginesim.plots and enginesim.analysis on small results directories: every plot returns a
figure with the expected axes, labels and number of lines; the derived tables (sweep
parameters, start and dropout metrics) agree with the campaign that made them."""
import numpy as np
import pytest
from matplotlib.figure import Figure
from sweep_results import CAMPAIGNS, crank_results, tiny_results

from enginesim import analysis, plots
from enginesim.analysis import AnalysisError
from enginesim.campaign import parse_campaign

CCM = ["ccm1_60rpm", "ccm2_60rpm", "ccm1_90rpm", "ccm2_90rpm"]
STARTS = ["start_000", "start_120", "start_212"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return analysis.tables(tiny_results(tmp_path_factory))


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    return analysis.tables(crank_results(tmp_path_factory))


def plot_axes(fig):
    """The axes that hold data (not colour bars)."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def test_parameters_are_the_sweep_paths(tiny):
    p = analysis.parameters(tiny)
    assert list(p.scenario) == STARTS + CCM
    assert {"initial.crank_deg", "initial.speed_rpm", "faults[0].ccm"} <= set(analysis.sweep_axes(p))
    assert list(p["initial.crank_deg"][:3]) == [0.0, 120.0, 212.0]
    assert list(p["faults[0].ccm"][3:]) == [1, 2, 1, 2] and str(p["faults[0].ccm"].dtype) == "Int64"
    assert set(p["faults[0].kind"].dropna()) == {"CCMDropout"} and (p.engine == "x62df").all()


def test_parameters_without_a_campaign_come_from_the_scenario_table(warm):
    p = analysis.parameters(warm)
    assert list(p.scenario) == ["warm_0", "warm_1"]
    assert list(p["initial.speed_rpm"]) == [90.0, 90.0] and list(p.seed) == [0, 1]
    assert analysis.sweep_axes(p) == ["seed"]


def test_traces_one_line_per_scenario_on_each_signal_axes(tiny):
    fig = plots.traces(tiny, ["speed_rpm", "rail_p_bar", "speed_cycle_rpm"], scenarios="ccm*")
    assert isinstance(fig, Figure)
    axes = plot_axes(fig)
    assert [ax.get_ylabel() for ax in axes] == ["speed_rpm (rpm)", "rail_p_bar (bar)", "speed_cycle_rpm (rpm)"]
    assert axes[-1].get_xlabel() == "t (s)"
    for ax in axes:
        assert [line.get_gid() for line in ax.get_lines()] == CCM
    n = len(tiny.timeseries[tiny.timeseries.scenario == "ccm1_60rpm"])
    assert len(axes[0].get_lines()[0].get_xdata()) == n


def test_traces_coloured_by_verdict_and_by_a_sweep_parameter(tiny):
    fig = plots.traces(tiny, "rail_p_bar", scenarios="ccm*", color_by="verdict")
    colour = {line.get_gid(): line.get_color() for line in fig.axes[0].get_lines()}
    assert colour["ccm1_60rpm"] == colour["ccm2_60rpm"] == plots.VERDICT_COLORS["fail"]
    assert colour["ccm1_90rpm"] == plots.VERDICT_COLORS["pass"]
    assert {t.get_text() for t in fig.axes[0].get_legend().get_texts()} == {"fail", "pass"}
    # a continuous parameter gets a colour bar, a few integers a legend
    fig = plots.traces(tiny, "speed_rpm", scenarios="start_*", color_by="initial.crank_deg")
    assert len(fig.axes) == 2 and fig.axes[1].get_ylabel() == "initial.crank_deg"
    assert len(fig.axes[0].get_lines()) == 3
    fig = plots.traces(tiny, "speed_rpm", scenarios="ccm*", color_by="faults[0].ccm")
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["faults[0].ccm = 1", "faults[0].ccm = 2"]


def test_traces_of_a_dataframe(tiny):
    ts = tiny.timeseries[tiny.timeseries.scenario.isin(STARTS)]
    fig = plots.traces(ts, "speed_rpm")
    assert [line.get_gid() for line in fig.axes[0].get_lines()] == STARTS


def test_pmax_per_revolution_one_line_per_cylinder(tiny):
    fig = plots.pmax_per_revolution(tiny, "ccm1_90rpm", mean=True)
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == [f"cyl {i}" for i in range(1, 7)] + ["mean"]
    assert ax.get_ylabel() == "pmax (bar)" and ax.get_xlabel() == "t (s)"
    n = (tiny.cycles.scenario == "ccm1_90rpm").sum()
    assert n >= 3 and all(len(line.get_xdata()) == n for line in ax.get_lines())
    assert len(plots.pmax_per_revolution(tiny, "ccm1_90rpm", cylinders=[2, 5]).axes[0].get_lines()) == 2


def test_p_phi_and_p_v_from_a_crank_window(warm):
    fig = plots.p_phi(warm, "warm_1")
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 6 and ax.get_xlabel() == "crank angle from TDC (deg)"
    x = np.concatenate([line.get_xdata() for line in ax.get_lines()])
    assert np.nanmin(x) >= -180 and np.nanmax(x) < 180
    # each cylinder peaks just after its own TDC: the firing angles line the cylinders up
    for line in ax.get_lines():
        phi, p = line.get_xdata(), line.get_ydata()
        assert -5 < phi[np.nanargmax(p)] < 30
    fig = plots.p_v(warm, "warm_1", cylinders=[1, 3], log=True)
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 2 and ax.get_xlabel() == "V_cyl (l)" and ax.get_xscale() == "log"
    # a bare crank table without an engine: the absolute crank angle
    fig = plots.p_phi(warm.crank, "warm_0")
    assert fig.axes[0].get_xlabel().startswith("crank angle (deg")


def test_margin_heatmap_has_the_shape_of_the_sweep_grid(tiny):
    fig = plots.margin_heatmap(tiny, "rail_floor", "faults[0].ccm", "initial.speed_rpm")
    ax = fig.axes[0]
    assert ax.images[0].get_array().shape == (2, 2)      # speeds x modules, not the start angles
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "2"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["60", "90"]
    assert ax.get_xlabel() == "faults[0].ccm" and ax.get_ylabel() == "initial.speed_rpm"
    g = plots.margin_grid(tiny, "rail_floor", "faults[0].ccm", "initial.speed_rpm")
    v = tiny.verdicts.set_index(["scenario", "requirement"]).margin
    assert g.loc[60.0, 2] == pytest.approx(v["ccm2_60rpm", "rail_floor"])
    assert (g.loc[60.0] < 0).all() and (g.loc[90.0] > 0).all()
    assert plots.margin_heatmap(tiny, "start_fires", "initial.crank_deg", "engine").axes[0].images[0] \
        .get_array().shape == (1, 3)


def test_margin_distribution_one_axes_per_requirement(tiny):
    fig = plots.margin_distribution(tiny)
    shown = [ax for ax in fig.axes if ax.get_visible()]
    reqs = list(dict.fromkeys(tiny.verdicts.requirement))
    assert [ax.get_title().split("\n")[0] for ax in shown] == reqs
    rail = shown[reqs.index("rail_floor")]
    assert rail.get_title().endswith("pass 2, fail 2") and rail.get_xlabel() == "margin (bar)"
    assert len(plots.margin_distribution(tiny, requirements="ccm_*").axes) == 1


def test_event_timeline_one_row_per_scenario(tiny):
    fig = plots.event_timeline(tiny, scenarios="ccm*_60rpm")
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["ccm2_60rpm", "ccm1_60rpm"]   # first on top
    legend = {t.get_text() for t in ax.get_legend().get_texts()}
    assert {"CCMDropout", "ccm_1_lost", "ccm_2_lost", "command"} <= legend
    assert ax.get_xlabel() == "t (s)"


def test_metric_plots_over_sweep_axes(tiny):
    start = analysis.start_metrics(tiny).merge(analysis.parameters(tiny), on="scenario")
    fig = plots.metric_vs(start, "initial.crank_deg", ["t_setpoint_s", "overshoot_rpm"], by="engine")
    assert [ax.get_ylabel() for ax in fig.axes] == ["t_setpoint_s (s)", "overshoot_rpm (rpm)"]
    assert all(len(ax.get_lines()) == 1 and len(ax.get_lines()[0].get_xdata()) == 3 for ax in fig.axes)
    drop = analysis.dropout_metrics(tiny)
    fig = plots.metric_vs(drop, "module", "rail_dip_bar", by="speed_rpm")
    assert len(fig.axes[0].get_lines()) == 2
    fig = plots.metric_heatmap(drop, "rail_dip_bar", "module", "speed_rpm")
    assert fig.axes[0].images[0].get_array().shape == (2, 2)


def test_start_and_dropout_metrics(tiny):
    s = analysis.start_metrics(tiny).set_index("scenario")
    assert list(s.index) == STARTS and (s.setpoint_rpm == 36.0).all()
    assert s.t_first_injection_s.between(1.0, 3.0).all()
    ts = tiny.timeseries
    for name, row in s.iterrows():                # against the traces, by hand
        x = ts[ts.scenario == name]
        assert row.t_first_injection_s == x.t_s[x.inj_ms_1 > 0.5].iloc[0]
        assert row.t_setpoint_s == x.t_s[x.speed_rpm >= 36.0].iloc[0]
        # the reference ECS injects once above its firing speed (10 % of rated, 9.7 rpm)
        assert x.speed_rpm[x.t_s == row.t_first_injection_s].iloc[0] > 9.7
    assert (s.peak_rpm > 36.0).all() and s.overshoot_rpm.between(0.0, 9.0).all()
    d = analysis.dropout_metrics(tiny).set_index("scenario")
    assert list(d.index) == CCM and list(d.module) == [1, 2, 1, 2]
    assert (d.t_on_s == 2.0).all() and (d.t_off_s == 3.0).all()
    assert (d.rail_dip_bar > 0).all() and (d.rail_min_bar < d.rail_before_bar).all()
    assert (d.speed_drop_rpm[["ccm1_90rpm", "ccm2_90rpm"]] > 5.0).all()     # the slowdown at high load


def test_scenario_verdicts_and_worst(tiny):
    v = analysis.scenario_verdicts(tiny)
    assert sorted(v[v == "fail"].index) == ["ccm1_60rpm", "ccm2_60rpm"]
    w = analysis.worst_scenarios(tiny, 3)
    assert sorted(w.scenario[:2]) == ["ccm1_60rpm", "ccm2_60rpm"] and len(w) == 3
    # the two failures ranked by their rail floor margin, by hand: the lowest rail pressure
    # from 0.5 s less the 740 bar floor
    ts = tiny.timeseries
    margin = [ts[(ts.scenario == n) & (ts.t_s >= 0.5)].rail_p_bar.min() - 740.0 for n in w.scenario[:2]]
    assert list(w.margin[:2]) == pytest.approx(margin, abs=1e-3) and margin[0] <= margin[1] < 0


def test_series_of_derived_signals(tiny):
    s = analysis.series(tiny, "ccm1_90rpm", "pmax_spread_bar")
    cy = tiny.cycles[tiny.cycles.scenario == "ccm1_90rpm"].filter(like="pmax_bar_")
    assert np.allclose(s.pmax_spread_bar, cy.max(axis=1) - cy.min(axis=1))
    assert list(analysis.series(tiny, "ccm1_90rpm", "p_cyl_bar_*").columns) == ["t_s"] + [
        f"p_cyl_bar_{i}" for i in range(1, 7)]


def test_revolution_mean_removes_the_firing_ripple():
    t = np.arange(0, 10, 0.05)
    v = 60 + 2 * np.sin(2 * np.pi * 6 * t)        # six firings per revolution at 60 rpm
    m = analysis.revolution_mean(t, v, 60.0)
    assert np.abs(m[t >= 1.0] - 60).max() < 0.1


def test_bad_input_names_the_problem(tiny):
    with pytest.raises(AnalysisError, match="'nope'"):
        plots.traces(tiny, "nope")
    with pytest.raises(AnalysisError, match="no scenario matches 'zz"):
        plots.traces(tiny, "speed_rpm", scenarios="zz*")
    with pytest.raises(AnalysisError, match="unknown requirement 'x'"):
        plots.margin_heatmap(tiny, "x", "faults[0].ccm", "initial.speed_rpm")
    with pytest.raises(AnalysisError, match="unknown parameter 'load.kindx'"):
        plots.margin_heatmap(tiny, "rail_floor", "load.kindx", "initial.speed_rpm")
    with pytest.raises(AnalysisError, match="color_by"):
        plots.traces(tiny, "speed_rpm", color_by="nope")
    with pytest.raises(AnalysisError, match="no crank-angle"):
        plots.p_phi(tiny)
    with pytest.raises(AnalysisError, match="not a results directory"):
        analysis.tables(CAMPAIGNS)


def test_scale_times_shortens_a_campaign():
    text = (CAMPAIGNS / "paper_validation.toml").read_text()
    c = parse_campaign(analysis.scale_times(text, 0.1), source="scaled")
    full = parse_campaign(text, source="full")
    assert c.settings.dt_s == full.settings.dt_s and c.settings.record_hz == full.settings.record_hz
    for a, b in zip(c.scenarios, full.scenarios):
        assert a.duration_s == pytest.approx(0.1 * b.duration_s)
        assert [x.t_s for x in a.commands] == pytest.approx([0.1 * x.t_s for x in b.commands])
        assert [f.t_on_s for f in a.faults] == pytest.approx([0.1 * f.t_on_s for f in b.faults])
    for a, b in zip(c.requirements, full.requirements):
        assert (a.within_s is None) == (b.within_s is None) and a.from_s == pytest.approx(0.1 * b.from_s)
        assert a.within_s is None or a.within_s == pytest.approx(0.1 * b.within_s)
