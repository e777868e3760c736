"""The throughput benchmark's summary lines (the issue's targets as ratios of its rows)."""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
from throughput import summaries  # noqa: E402


def row(mode, devices, sps, batch=256):
    return dict(engine="x62df", batch=batch, dtype="float32", mode=mode, devices=devices, scenario_steps_per_s=sps)


def test_summary_gives_host_share_and_device_speedup_on_the_most_devices():
    rows = [row("fused", 1, 600_000), row("fused", 2, 1_250_000), row("host", 1, 350_000), row("host", 2, 500_000)]
    (line,) = summaries(rows)
    assert line["devices"] == 2
    assert line["host_share_of_fused"] == 0.4                      # 500k / 1.25M
    assert line["fused_speedup_all_over_one_device"] == 2.08       # 1.25M / 600k


def test_summary_per_batch_and_only_what_was_measured():
    rows = [row("fused", 1, 100), row("host", 1, 30), row("fused", 1, 1000, batch=16)]
    (line,) = summaries(rows)                                      # batch 16 has no host row
    assert line["batch"] == 256 and line["host_share_of_fused"] == 0.3
    assert "fused_speedup_all_over_one_device" not in line         # one device only
