"""RecordSink's events: the ECS mode, alarm and relief-valve edges of a chunk, found for the
whole chunk at once, against a plain loop over scenarios and records (an independent
reference), across chunk boundaries and with records dropped (after a scenario's end or
its failure)."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from enginesim.sim.results import RecordSink
from enginesim.sim.schema import RAILS

MODES = {0: "unknown", 1: "stopped", 2: "running"}
ALARMS = ("a", "b")          # a third alarm column has no name: alarm_2


def reference_events(names, chunks):
    """Per scenario, per kept record in time order: a mode event where the mode differs from
    the one before (the first kept record always), an on/off event where an alarm or relief
    flag differs from the one before (all off before the first)."""
    rows = {n: [] for n in names}
    last = {n: (None, np.zeros(3, bool), np.zeros(len(RAILS), bool)) for n in names}
    for t_s, rec, keep in chunks:
        for b, n in enumerate(names):
            mode0, al0, rel0 = last[n]
            out_m, out_a, out_r = [], [], []
            for r in np.flatnonzero(keep[b]):
                t = float(t_s[r])
                m, al, rel = int(rec["ecs_mode"][b, r]), rec["alarms"][b, r], rec["relief_open"][b, r]
                if m != mode0:
                    out_m.append((n, t, "ecs", "mode", "", MODES.get(m, str(m))))
                for j in range(3):
                    if al[j] != al0[j]:
                        out_a.append((n, t, "ecs", ALARMS[j] if j < 2 else f"alarm_{j}", "on" if al[j] else "off", ""))
                for j, rail in enumerate(RAILS):
                    if rel[j] != rel0[j]:
                        out_r.append((n, t, "plant", f"relief_valve_{rail}_rail", "on" if rel[j] else "off", ""))
                mode0, al0, rel0 = m, al, rel
            rows[n] += out_m + out_a + out_r
            last[n] = (mode0, al0, rel0)
    return [row for n in names for row in rows[n]]


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 4), st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_chunk_edges_equal_a_loop_over_scenarios_and_records(n, t_n, seed):
    rng = np.random.default_rng(seed)
    names = tuple(f"s{i}" for i in range(n))
    sink = RecordSink(names, np.full(n, 1e9), alarm_names=ALARMS, mode_names=MODES)
    chunks = []
    for c in range(3):
        t_s = (c * t_n + 1 + np.arange(t_n)) * 0.1
        rec = {"ecs_mode": rng.integers(0, 4, (n, t_n)).astype(np.float32),     # 3 has no name
               "alarms": rng.random((n, t_n, 3)) < 0.3,
               "relief_open": rng.random((n, t_n, len(RAILS))) < 0.2}
        keep = rng.random((n, t_n)) < 0.7                      # any pattern, none kept too
        sink._edges(t_s, rec, keep, 0)
        chunks.append((t_s, rec, keep))
    got = [tuple(e[k] for k in ("scenario", "t_s", "source", "code", "state", "detail")) for e in sink.event_rows]
    # the sink keeps its rows chunk by chunk; the events table orders them by scenario, stably
    got = sorted(got, key=lambda e: names.index(e[0]))
    assert got == reference_events(names, chunks)
