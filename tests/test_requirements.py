"""Requirements: robustness margins against RTAMT (an independent STL implementation) on
random traces, hand-computed cases for events, anchors, windows, selection and derived
signals, and one test per class of bad requirement input.

RTAMT is run in discrete time with the sample index as time (sampling period 1), so a
window of k samples at dt = 0.1 s is ``[0:k]`` there. RTAMT pads ``always[0:h]`` with +inf
and ``eventually[a:b]`` with -inf past the trace end, i.e. the bounded operators take the
samples that exist; `judge` does the same, so the two agree wherever the window is not
empty. An empty window (RTAMT: +inf for always, -inf for eventually) is "skipped" in
`judge`, so the random cases keep the window start inside the trace."""
import math

import numpy as np
import pandas as pd
import pytest
import rtamt
from hypothesis import given, settings
from hypothesis import strategies as st

from enginesim.testbench.requirements import (
    COLUMNS,
    DERIVED_CYCLE_SIGNALS,
    KINDS,
    Requirement,
    held_margin,
    judge,
    parse_requirement,
)

DT = 0.1
TOL = 1e-9


# --- building result tables --------------------------------------------------------------


def tables(traces, dt=DT, events=(), tags=None, failed=None, cycles=None):
    """Result tables for {scenario: {column: samples}} at a fixed rate. events: tuples
    (scenario, t_s, source, code, state); failed: {scenario: (t_s, stage, detail)}."""
    tags, failed = tags or {}, failed or {}
    scen = pd.DataFrame({
        "scenario": list(traces),
        "duration_s": [(len(next(iter(c.values()))) - 1) * dt for c in traces.values()],
        "tags": [tags.get(n, "") for n in traces],
        "status": ["failed" if n in failed else "ok" for n in traces],
        "failed_t_s": [failed[n][0] if n in failed else math.nan for n in traces],
        "failed_stage": [failed[n][1] if n in failed else "" for n in traces],
        "failed_detail": [failed[n][2] if n in failed else "" for n in traces]})
    ts = pd.concat([pd.DataFrame({"scenario": name, "t_s": np.arange(len(next(iter(cols.values())))) * dt,
                                  **{k: np.asarray(v, dtype=float) for k, v in cols.items()}})
                    for name, cols in traces.items()], ignore_index=True)
    ev = pd.DataFrame([{"scenario": s, "t_s": float(t), "source": src, "code": code, "state": state, "detail": ""}
                       for s, t, src, code, state in events],
                      columns=["scenario", "t_s", "source", "code", "state", "detail"])
    cy = cycles if cycles is not None else pd.DataFrame(columns=["scenario", "cycle", "t_s"])
    return scen, ts, cy, ev


def judge1(req, x, dt=DT, **kw):
    """judge one requirement on one scenario "s" with signal x (or a dict of columns)."""
    cols = x if isinstance(x, dict) else {req.signal: x}
    out = judge([req], *tables({"s": cols}, dt=dt, **kw))
    assert len(out) == 1
    return out.iloc[0]


def rtamt_robustness(formula, columns):
    """Robustness at time 0 of `formula` over columns {var: samples}, time = sample index."""
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for var in columns:
        spec.declare_var(var, "float")
    spec.spec = formula
    spec.parse()
    n = len(next(iter(columns.values())))
    data = {"time": list(range(n)), **{k: [float(v) for v in vals] for k, vals in columns.items()}}
    return spec.evaluate(data)[0][1]


def stl_band(var, lo, hi):
    parts = ([f"({var} >= {lo:.3f})"] if lo is not None else []) + ([f"({var} <= {hi:.3f})"] if hi is not None else [])
    return "(" + " and ".join(parts) + ")"


# --- random cases ------------------------------------------------------------------------

_value = st.one_of(st.floats(-10, 10, allow_nan=False), st.integers(-10000, 10000).map(lambda k: k / 1000))
_bound = st.integers(-8000, 8000).map(lambda k: k / 1000)


@st.composite
def cases(draw, n_columns=1):
    """Trace(s), bounds (3 decimals, exact in a formula), window in samples."""
    n = draw(st.integers(5, 60))
    xs = [draw(st.lists(_value, min_size=n, max_size=n)) for _ in range(n_columns)]
    which = draw(st.sampled_from(["both", "min", "max"]))
    b1, b2 = sorted((draw(_bound), draw(_bound)))
    lo, hi = (b1 if which != "max" else None), (b2 if which != "min" else None)
    a = draw(st.integers(0, n - 1))                    # window start inside the trace
    w = draw(st.integers(1, 25))                       # within, in samples
    h = draw(st.integers(1, 12))                       # hold, in samples
    e = draw(st.one_of(st.none(), st.integers(a + 1, n + 5)))   # window end, may pass the trace end
    return {"n": n, "xs": xs, "lo": lo, "hi": hi, "a": a, "w": w, "h": h, "e": e}


def requirement(c, kind, **kw):
    return Requirement("r", kind, signal=kw.pop("signal", "x_bar"), min=c["lo"], max=c["hi"], from_s=c["a"] * DT,
                       to_s=None if c["e"] is None else c["e"] * DT, **kw)


def cut(c, x):
    """The samples up to the window end: RTAMT's untimed/always-to-the-end trace."""
    return x if c["e"] is None else x[:c["e"] + 1]


def check_margin(row, expected):
    assert row.verdict == ("pass" if expected >= 0 else "fail"), (row.verdict, expected, row.message)
    assert row.margin == pytest.approx(expected, abs=1e-9), row.message
    assert row.unit == "bar"


@settings(deadline=None)  # max_examples from the profile (conftest: ci 40, nightly 400)
@given(cases())
def test_always_matches_rtamt(c):
    end = c["e"] if c["e"] is not None else c["n"] + 5
    expected = rtamt_robustness(f"always[{c['a']}:{end}]{stl_band('x', c['lo'], c['hi'])}", {"x": c["xs"][0]})
    check_margin(judge1(requirement(c, "always"), c["xs"][0]), expected)


@settings(deadline=None)  # max_examples from the profile (conftest: ci 40, nightly 400)
@given(cases())
def test_eventually_matches_rtamt(c):
    x = cut(c, c["xs"][0])
    expected = rtamt_robustness(f"eventually[{c['a']}:{c['a'] + c['w']}]{stl_band('x', c['lo'], c['hi'])}", {"x": x})
    check_margin(judge1(requirement(c, "eventually", within_s=c["w"] * DT), c["xs"][0]), expected)


@settings(deadline=None)  # max_examples from the profile (conftest: ci 40, nightly 400)
@given(cases())
def test_eventually_with_hold_matches_rtamt(c):
    x = cut(c, c["xs"][0])
    formula = f"eventually[{c['a']}:{c['a'] + c['w']}](always[0:{c['h']}]{stl_band('x', c['lo'], c['hi'])})"
    row = judge1(requirement(c, "eventually", within_s=c["w"] * DT, hold_s=c["h"] * DT), c["xs"][0])
    check_margin(row, rtamt_robustness(formula, {"x": x}))


@settings(deadline=None)  # max_examples from the profile (conftest: ci 40, nightly 400)
@given(cases())
def test_recovers_matches_rtamt(c):
    x = cut(c, c["xs"][0])
    formula = f"eventually[{c['a']}:{c['a'] + c['w']}](always{stl_band('x', c['lo'], c['hi'])})"
    row = judge1(requirement(c, "recovers", within_s=c["w"] * DT), c["xs"][0])
    check_margin(row, rtamt_robustness(formula, {"x": x}))


@settings(deadline=None)  # max_examples from the profile (conftest: ci 40, nightly 400)
@given(cases(n_columns=3))
def test_star_signal_is_the_conjunction_over_columns(c):
    cols = {f"p_bar_{i + 1}": x for i, x in enumerate(c["xs"])}
    rt = {f"p{i + 1}": x for i, x in enumerate(c["xs"])}
    band = " and ".join(stl_band(v, c["lo"], c["hi"]) for v in rt)
    end = c["e"] if c["e"] is not None else c["n"] + 5
    expected = rtamt_robustness(f"always[{c['a']}:{end}]({band})", rt)
    check_margin(judge1(requirement(c, "always", signal="p_bar_*"), cols), expected)


@settings(deadline=None)  # max_examples from the profile (conftest: ci 40, nightly 400)
@given(st.lists(st.floats(-100, 100, allow_nan=False), min_size=1, max_size=400), st.integers(0, 300))
def test_held_margin_is_the_sliding_minimum(b, h):
    b = np.asarray(b)
    t = np.arange(len(b)) * DT
    brute = [b[i:i + h + 1].min() for i in range(len(b))]
    np.testing.assert_array_equal(held_margin(t, b, h * DT), brute)


def test_hold_past_the_trace_end_takes_the_samples_that_exist():
    # reached in the last two samples only, hold of 5 s: RTAMT and judge both count it as held
    x = [0.0, 0.0, 0.0, 7.0, 6.0]
    row = judge1(Requirement("r", "eventually", signal="x_bar", min=5.0, within_s=10.0, hold_s=5.0), x)
    assert rtamt_robustness("eventually[0:100](always[0:50](x >= 5.0))", {"x": x}) == 1.0
    assert (row.verdict, row.margin, row.t_s) == ("pass", 1.0, pytest.approx(0.3))


# --- hand-computed signal cases ----------------------------------------------------------


def test_always_reports_first_violation_and_worst():
    row = judge1(Requirement("speed", "always", signal="speed_rpm", min=30.0, max=40.0), [35, 29.5, 28, 35, 40])
    assert (row.verdict, row.margin, row.unit) == ("fail", -2.0, "rpm")
    assert row.t_s == pytest.approx(0.1)
    assert row.message == "speed_rpm min margin -2.00 rpm at 0.20 s (first outside [30, 40] at 0.10 s)"
    ok = judge1(Requirement("speed", "always", signal="speed_rpm", min=20.0), [35, 29.5, 28, 35, 40])
    assert (ok.verdict, ok.margin) == ("pass", 8.0) and ok.t_s == pytest.approx(0.2)


def test_eventually_and_recovers_by_hand():
    x = [0, 9, 0, 8, 8, 0, 6, 6, 6, 6]       # band x >= 5, dt 1 s
    ev = Requirement("e", "eventually", signal="x_bar", min=5.0, within_s=6.0, hold_s=1.0)
    row = judge1(ev, x, dt=1.0)
    assert (row.verdict, row.margin, row.t_s) == ("pass", 3.0, 3.0)       # held [3, 4]
    late = judge1(Requirement("e", "eventually", signal="x_bar", min=5.0, within_s=2.0, hold_s=1.0), x, dt=1.0)
    assert (late.verdict, late.margin) == ("fail", -5.0)                  # best start 1: min(9, 0)
    rec = judge1(Requirement("r", "recovers", signal="x_bar", min=5.0, within_s=7.0), x, dt=1.0)
    assert (rec.verdict, rec.margin, rec.t_s) == ("pass", 1.0, 6.0)
    no = judge1(Requirement("r", "recovers", signal="x_bar", min=5.0, within_s=4.0), x, dt=1.0)
    assert (no.verdict, no.margin) == ("fail", -5.0) and "did not recover" in no.message


def test_from_and_to_window():
    x = [0, 0, 10, 11, 12, 0, 0]
    row = judge1(Requirement("w", "always", signal="x_bar", min=9.0, from_s=2.0, to_s=4.0), x, dt=1.0)
    assert (row.verdict, row.margin, row.t_s) == ("pass", 1.0, 2.0)
    wide = judge1(Requirement("w", "always", signal="x_bar", min=9.0, from_s=2.0, to_s=5.0), x, dt=1.0)
    assert (wide.verdict, wide.margin, wide.t_s) == ("fail", -9.0, 5.0)
    empty = judge1(Requirement("w", "always", signal="x_bar", min=9.0, from_s=20.0), x, dt=1.0)
    assert empty.verdict == "skipped" and math.isnan(empty.margin) and "no samples" in empty.message


def test_star_signal_takes_the_worst_column():
    cols = {"p_cyl_bar_1": [100, 120, 110], "p_cyl_bar_2": [100, 100, 131], "speed_rpm": [0, 0, 0]}
    row = judge1(Requirement("p", "always", signal="p_cyl_bar_*", max=130.0), cols)
    assert (row.verdict, row.margin, row.unit, row.signal) == ("fail", -1.0, "bar", "p_cyl_bar_*")
    assert row.t_s == pytest.approx(0.2)


def test_derived_spread_and_lookup_order():
    cycles = pd.DataFrame({"scenario": "s", "cycle": [1, 2, 3], "t_s": [0.6, 1.2, 1.8],
                           "pmax_bar_1": [150.0, 151.0, 149.0], "pmax_bar_2": [152.0, 158.0, 150.0],
                           "pmax_bar_3": [151.0, 150.0, 150.5],
                           "imep_bar_1": [20.0, 20.0, 20.0], "imep_bar_2": [21.0, 19.5, 20.0],
                           "speed_rpm": [1e6, 1e6, 1e6]})
    scen, ts, cy, ev = tables({"s": {"speed_rpm": [50.0] * 20}}, cycles=cycles)
    reqs = [Requirement("spread", "always", signal="pmax_spread_bar", max=5.0),
            Requirement("imep", "always", signal="imep_spread_bar", max=1.0),
            Requirement("pmax2", "always", signal="pmax_bar_2", max=155.0),
            Requirement("speed", "always", signal="speed_rpm", max=60.0),     # timeseries wins over cycles
            Requirement("rev", "always", signal="speed_cycle_rpm", min=100.0)]
    out = judge(reqs, scen, ts, cy, ev).set_index("requirement")
    assert (out.loc["spread", "margin"], out.loc["spread", "t_s"]) == (-3.0, 1.2)       # spread 8 in cycle 2
    assert (out.loc["imep", "margin"], out.loc["imep", "t_s"]) == (0.0, 0.6)           # 1 and 0.5 and 0
    assert out.loc["imep", "verdict"] == "pass"
    assert (out.loc["pmax2", "margin"], out.loc["pmax2", "verdict"]) == (-3.0, "fail")
    assert (out.loc["speed", "margin"], out.loc["speed", "verdict"]) == (10.0, "pass")
    # revolutions end 0.6 s apart: 100 rpm (the first takes the second's value)
    assert out.loc["rev", "margin"] == pytest.approx(0.0, abs=1e-9) and out.loc["rev", "unit"] == "rpm"
    assert set(DERIVED_CYCLE_SIGNALS) == {"pmax_spread_bar", "imep_spread_bar", "speed_cycle_rpm"}


def test_nan_sample_counts_as_outside():
    row = judge1(Requirement("n", "always", signal="x_bar", min=0.0), [1.0, math.nan, 1.0])
    assert row.verdict == "fail" and row.margin == -math.inf and row.t_s == pytest.approx(0.1)


# --- events and anchors ------------------------------------------------------------------

X20 = {"speed_rpm": [50.0] * 301}       # 30 s at 0.1 s


def judge_events(reqs, events, **kw):
    return judge(reqs, *tables({"s": X20}, events=events, **kw)).set_index("requirement")


def test_never():
    events = [("s", 4.0, "ecs", "ccm_2_lost", "off"), ("s", 12.0, "ecs", "ccm_2_lost", "on"),
              ("s", 15.0, "ecs", "ccm_3_lost", "on"), ("s", 25.0, "ecs", "slowdown", "on")]
    out = judge_events([Requirement("no_ccm", "never", event="ccm_*_lost"),
                        Requirement("early", "never", event="ccm_*_lost", to_s=10.0),
                        Requirement("late", "never", event="slowdown", from_s=26.0),
                        Requirement("mode", "never", event="slowdown")], events)
    r = out.loc["no_ccm"]
    assert (r.verdict, r.margin, r.t_s, r.unit) == ("fail", -math.inf, 12.0, "s")
    assert "ccm_2_lost" in r.message and "12.00 s" in r.message
    assert (out.loc["early", "verdict"], out.loc["early", "margin"]) == ("pass", math.inf)  # the "off" edge is no event
    assert math.isnan(out.loc["early", "t_s"])
    assert out.loc["late", "verdict"] == "pass"
    assert (out.loc["mode", "verdict"], out.loc["mode", "t_s"]) == ("fail", 25.0)


def test_event_within():
    events = [("s", 5.0, "scenario", "LoadStep", "on"), ("s", 10.0, "scenario", "CCMDropout", "on"),
              ("s", 9.0, "ecs", "ccm_2_lost", "on"), ("s", 11.5, "ecs", "ccm_2_lost", "on"),
              ("s", 13.0, "ecs", "mode", ""), ("s", 20.0, "scenario", "CCMDropout", "off")]
    out = judge_events([
        Requirement("alarm", "event_within", event="ccm_2_lost", after="fault:CCMDropout", within_s=2.0),
        Requirement("alarm_late", "event_within", event="ccm_2_lost", after="fault:CCMDropout", within_s=1.0),
        Requirement("mode", "event_within", event="mode", after="fault:CCMDropout", within_s=2.0),
        Requirement("never_raised", "event_within", event="ccm_5_lost", after="fault", within_s=2.0),
        Requirement("from_start", "event_within", event="ccm_*", within_s=10.0)], events)
    assert (out.loc["alarm", "verdict"], out.loc["alarm", "margin"], out.loc["alarm", "t_s"]) == ("pass", 0.5, 11.5)
    late = out.loc["alarm_late"]
    assert (late.verdict, late.margin, late.t_s) == ("fail", -0.5, 11.5) and "late" in late.message
    assert (out.loc["mode", "verdict"], out.loc["mode", "margin"]) == ("fail", -1.0)      # state "" counts
    missing = out.loc["never_raised"]
    assert (missing.verdict, missing.margin) == ("fail", -math.inf) and math.isnan(missing.t_s)
    assert "not raised within 2 s" in missing.message
    assert (out.loc["from_start", "margin"], out.loc["from_start", "t_s"]) == (1.0, 9.0)


def test_anchors():
    events = [("s", 5.0, "scenario", "LoadStep", "on"), ("s", 10.0, "scenario", "CCMDropout", "on"),
              ("s", 3.0, "ecs", "gas_trip", "off"), ("s", 14.0, "ecs", "gas_trip", "on")]
    x = {"speed_rpm": np.arange(301) * 0.1}      # speed = t
    reqs = [Requirement(f"{n}", "always", signal="speed_rpm", max=100.0, after=after, from_s=1.0, to_s=2.0)
            for n, after in (("start", "start"), ("fault", "fault"), ("ccm", "fault:CCMDropout"),
                             ("gas", "event:gas_*"), ("pump", "fault:PumpFailure"), ("relief", "event:relief*"))]
    out = judge(reqs, *tables({"s": x}, events=events)).set_index("requirement")
    # always's margin is 100 - max(speed) over [anchor + 1, anchor + 2] = 98 - anchor
    for name, anchor in (("start", 0.0), ("fault", 5.0), ("ccm", 10.0), ("gas", 14.0)):
        assert out.loc[name, "verdict"] == "pass"
        assert out.loc[name, "margin"] == pytest.approx(98.0 - anchor, abs=1e-9), name
    for name, what in (("pump", "PumpFailure"), ("relief", "relief*")):
        r = out.loc[name]
        assert r.verdict == "skipped" and math.isnan(r.margin) and what in r.message


def test_failed_scenario_is_error_not_judged():
    scen, ts, cy, ev = tables({"ok": X20, "bad": X20}, failed={"bad": (7.25, "plant", "non-finite speed")})
    out = judge([Requirement("speed", "always", signal="speed_rpm", max=60.0),
                 Requirement("n", "never", event="*")], scen, ts, cy, ev)
    bad = out[out.scenario == "bad"]
    assert list(bad.verdict) == ["error", "error"]
    assert bad.margin.isna().all() and (bad.t_s == 7.25).all()
    assert all("plant" in m and "non-finite speed" in m for m in bad.message)
    assert list(out[out.scenario == "ok"].verdict) == ["pass", "pass"]


# --- selection, output shape, names ------------------------------------------------------


def test_selection_by_pattern_and_tags():
    traces = {n: X20 for n in ("ccm_a", "start_b", "ccm_c", "ccm_d")}
    tags = {"ccm_a": "ccm,nightly", "start_b": "nightly", "ccm_c": "", "ccm_d": "ccm"}
    reqs = [Requirement("all", "always", signal="speed_rpm", max=60.0),
            Requirement("ccm", "always", signal="speed_rpm", max=60.0, scenarios=("ccm_*", "start_?")),
            Requirement("nightly", "always", signal="speed_rpm", max=60.0, scenarios=("ccm_*",), tags=("nightly",))]
    out = judge(reqs, *tables(traces, tags=tags))
    assert list(zip(out.scenario, out.requirement)) == [
        ("ccm_a", "all"), ("ccm_a", "ccm"), ("ccm_a", "nightly"), ("start_b", "all"), ("start_b", "ccm"),
        ("ccm_c", "all"), ("ccm_c", "ccm"), ("ccm_d", "all"), ("ccm_d", "ccm")]
    r = reqs[2]
    assert r.selects("ccm_x", ["nightly"]) and r.selects("ccm_x", "a, nightly")
    assert not r.selects("ccm_x", "") and not r.selects("start_b", "nightly")
    assert not r.selects("ccm_x", math.nan)                 # a tags cell read back as NaN
    listed = Requirement("l", "never", event="x", scenarios=["a*"], tags="t")   # normalised to tuples
    assert (listed.scenarios, listed.tags) == (("a*",), ("t",)) and hash(listed)


def test_output_columns_and_types():
    out = judge([Requirement("speed", "always", signal="speed_rpm", max=60.0)], *tables({"s": X20}))
    assert tuple(out.columns) == COLUMNS == ("scenario", "requirement", "kind", "signal", "verdict", "margin",
                                             "unit", "t_s", "message")
    assert out.margin.dtype == np.float64 and out.t_s.dtype == np.float64
    empty = judge([], *tables({"s": X20}))
    assert tuple(empty.columns) == COLUMNS and len(empty) == 0 and empty.margin.dtype == np.float64


def test_unknown_signal_row_is_error_and_duplicates_raise():
    row = judge1(Requirement("x", "always", signal="nope_rpm", max=1.0), {"speed_rpm": [1.0, 2.0]})
    assert row.verdict == "error" and row.message.startswith("signal: unknown signal 'nope_rpm'")
    r = Requirement("x", "always", signal="speed_rpm", max=1.0)
    with pytest.raises(ValueError, match="^name: duplicate"):
        judge([r, r], *tables({"s": X20}))


@pytest.mark.parametrize("signal, kind, unit", [
    ("speed_rpm", "always", "rpm"), ("p_cyl_bar_*", "always", "bar"), ("fcv_pct_2", "always", "pct"),
    ("torque_knm", "always", "knm"), ("ecs_mode", "always", "code"), ("rpm", "always", ""), (None, "never", "s")])
def test_unit(signal, kind, unit):
    r = Requirement("u", kind, signal=signal, max=1.0) if signal else Requirement("u", kind, event="x")
    assert r.unit() == unit


def test_check_names():
    signals = {"speed_rpm", "rail_p_bar", "p_cyl_bar_1", "p_cyl_bar_2", *DERIVED_CYCLE_SIGNALS}
    events = {"CCMDropout", "ccm_2_lost", "mode"}
    Requirement("a", "always", signal="p_cyl_bar_*", max=1.0, after="event:ccm_*").check_names(signals, events)
    Requirement("b", "always", signal="pmax_spread_bar", max=1.0).check_names(signals, events)
    Requirement("c", "never", event="ccm_*_lost").check_names(signals, events)
    cases = [(Requirement("d", "always", signal="speed", max=1.0), "signal: unknown signal 'speed' (known: speed_"),
             (Requirement("e", "never", event="relief*"), "event: pattern 'relief*' matches no event code"),
             (Requirement("f", "always", signal="speed_rpm", max=1.0, after="event:gas*"), "after: pattern 'gas*'")]
    for req, start in cases:
        with pytest.raises(ValueError) as e:
            req.check_names(signals, events)
        assert str(e.value).startswith(start) and "\n" not in str(e.value)
    many = {f"sig_{i:02d}" for i in range(30)}
    with pytest.raises(ValueError) as e:
        Requirement("g", "always", signal="x", max=1.0).check_names(many, events)
    assert str(e.value).count("sig_") == 8 and str(e.value).endswith(", ...)")


def test_parse_requirement_ok():
    r = parse_requirement({"name": "ccm-2.alarm", "kind": "event_within", "event": "ccm_2_lost", "within_s": 2,
                           "after": "fault:CCMDropout", "scenarios": "ccm_*", "tags": ["nightly"]})
    assert r == Requirement("ccm-2.alarm", "event_within", event="ccm_2_lost", within_s=2.0, after="fault:CCMDropout",
                            scenarios=("ccm_*",), tags=("nightly",))
    assert isinstance(r.within_s, float) and set(KINDS) == {"always", "eventually", "recovers", "never",
                                                            "event_within"}


SIG = {"name": "r", "kind": "always", "signal": "speed_rpm", "max": 40.0}
EV = {"name": "r", "kind": "event_within", "event": "ccm_*", "within_s": 2.0}


@pytest.mark.parametrize("table, key", [
    ({**SIG, "maximum": 3}, "maximum"),                           # unknown key
    ({"kind": "always", "signal": "x", "max": 1.0}, "name"),      # missing name
    ({"name": "r", "signal": "x", "max": 1.0}, "kind"),           # missing kind
    ({**SIG, "max": "40"}, "max"),                                # number as string
    ({**SIG, "max": True}, "max"),                                # bool is no number
    ({**SIG, "max": math.nan}, "max"),                            # not finite
    ({**SIG, "signal": 3}, "signal"),                             # string expected
    ({**SIG, "scenarios": ["a", 1]}, "scenarios"),                # list of strings expected
    ({**SIG, "tags": {"a": 1}}, "tags"),
    ({**SIG, "kind": "sometimes"}, "kind"),                       # not in KINDS
    ({"name": "r", "kind": "always", "max": 1.0}, "signal"),      # signal kind without signal
    ({"name": "r", "kind": "recovers", "signal": "x", "within_s": 1.0}, "min"),   # without min/max
    ({**SIG, "min": 50.0}, "min"),                                # min > max
    ({"name": "r", "kind": "never"}, "event"),                    # event kind without event
    ({k: v for k, v in EV.items() if k != "within_s"}, "within_s"),   # within_s missing
    ({**EV, "within_s": 0.0}, "within_s"),
    ({**SIG, "kind": "eventually", "within_s": -1.0}, "within_s"),
    ({**SIG, "kind": "eventually", "within_s": 1.0, "hold_s": -0.5}, "hold_s"),
    ({**SIG, "from_s": 5.0, "to_s": 5.0}, "to_s"),
    ({**SIG, "after": "fault:"}, "after"),
    ({**SIG, "after": "fault:CCM Dropout"}, "after"),
    ({**SIG, "after": "event:"}, "after"),
    ({**SIG, "after": "stop"}, "after"),
    ({**SIG, "name": "a/b"}, "name"),
    ({**SIG, "name": ".hidden"}, "name"),
    ({**SIG, "name": ""}, "name"),
    ({**SIG, "name": "x" * 129}, "name"),
    ({**SIG, "hold_s": 1.0}, "hold_s"),                           # no effect on always
    ({**EV, "signal": "speed_rpm"}, "signal"),                    # no effect on event kinds
    ({**SIG, "xfail": "s*"}, "xfail_reason"),                     # a known failure needs its reason
    ({**SIG, "xfail": ["s*"], "xfail_reason": " "}, "xfail_reason"),
    ({**SIG, "xfail_reason": "ECS-12"}, "xfail_reason"),          # a reason without xfail
    ({**SIG, "xfail": ["s*", ""], "xfail_reason": "ECS-12"}, "xfail"),
    ({**SIG, "xfail": 3, "xfail_reason": "ECS-12"}, "xfail"),
])
def test_parse_requirement_errors(table, key):
    with pytest.raises(ValueError) as e:
        parse_requirement(table)
    msg = str(e.value)
    assert msg.startswith(f"{key}: ") and "\n" not in msg, msg


def test_known_failures_are_xfail_and_an_unexpected_pass_is_xpass():
    """xfail patterns: a failing verdict there is "xfail", a passing one "xpass", margins as
    judged; other scenarios, and a scenario the simulator stopped, are judged as without."""
    traces = {"drift_a": {"speed_rpm": [30.0, 50.0, 30.0]}, "drift_b": {"speed_rpm": [30.0, 35.0, 30.0]},
              "other": {"speed_rpm": [30.0, 50.0, 30.0]}, "broken": {"speed_rpm": [30.0, 30.0, 30.0]}}
    req = parse_requirement({**SIG, "xfail": ["drift_*", "broken"], "xfail_reason": "ECS-12 averaging"})
    v = judge([req], *tables(traces, failed={"broken": (0.1, "cylinders", "nan")})).set_index("scenario")
    assert v.verdict.to_dict() == {"drift_a": "xfail", "drift_b": "xpass", "other": "fail", "broken": "error"}
    assert v.margin["drift_a"] == v.margin["other"] == -10.0 and v.margin["drift_b"] == 5.0
    assert v.message["drift_a"].startswith("known failure (ECS-12 averaging): ")
    assert "remove the scenario from the requirement's xfail" in v.message["drift_b"]
    assert v.message["other"] == v.message["drift_a"].split(": ", 1)[1]


def test_judge_takes_a_campaign_sized_table():
    rng = np.random.default_rng(0)
    n, names = 1000, [f"s{i:03d}" for i in range(300)]
    traces = {s: {"speed_rpm": 35 + rng.normal(0, 2, n), "rail_p_bar": 700 + rng.normal(0, 5, n),
                  **{f"p_cyl_bar_{j}": rng.normal(100, 5, n) for j in range(1, 7)}} for s in names}
    events = [(s, 20.0, "scenario", "CCMDropout", "on") for s in names]
    tabs = tables(traces, events=events)
    reqs = [Requirement("a", "always", signal="speed_rpm", min=25.0, max=45.0),
            Requirement("b", "eventually", signal="speed_rpm", min=35.0, max=36.0, within_s=10.0, hold_s=1.0),
            Requirement("c", "recovers", signal="rail_p_bar", min=690.0, within_s=30.0, after="fault"),
            Requirement("d", "always", signal="p_cyl_bar_*", max=130.0),
            Requirement("e", "never", event="ccm_*"),
            Requirement("f", "event_within", event="CCM*", within_s=25.0),
            Requirement("g", "eventually", signal="rail_p_bar", min=705.0, within_s=50.0, hold_s=3.0),
            Requirement("h", "always", signal="speed_rpm", min=20.0, after="fault:CCMDropout", to_s=30.0),
            Requirement("i", "recovers", signal="speed_rpm", min=30.0, within_s=5.0),
            Requirement("j", "eventually", signal="p_cyl_bar_*", max=110.0, within_s=20.0)]
    out = judge(reqs, *tabs)
    assert len(out) == 3000 and set(out.verdict) <= {"pass", "fail"}
