"""Accelerator-versus-CPU agreement: the same mixed batch (a start from 100 deg, a CCM
dropout, a lost rail-pressure sensor, a load step, a transfer to gas operation)
run on the default device (a GPU where there is one) and on two CPU devices of the same
machine. Prints one JSON line: whether a second run on the default device repeats the
first bit for bit (determinism), per signal the worst difference as a share of its range,
the worst of them, whether the events and the cycle tables agree, and a verdict at the
tolerance the test suite holds host mode to against fused mode (2e-3 of a signal's range;
cycles within 0.1 % or 0.05 bar).

    PYTHONPATH=. python benchmarks/gpu_agreement.py [--seconds 3] [--out FILE]

On a machine without an accelerator both runs are on the CPU (one device against two),
which checks the script, not a GPU.
"""
from __future__ import annotations

import argparse
import json

import jax
import numpy as np
import pandas as pd

import enginesim as es
from enginesim.execution.devices import configure_cpu_devices

# a script, so its process is the package's: 64-bit mode for the float64 runs' arrays made
# outside the package's calls, one CPU device per core before anything starts JAX
jax.config.update("jax_enable_x64", True)
configure_cpu_devices()

WARM = dict(initial=es.Initial(speed_rpm=80.0), commands=[es.Command(t_s=0.0, speed_setpoint_rpm=80.0)])
TOL = 2e-3


def mixed(seconds):
    return [
        es.Scenario(name="ccm2", duration_s=seconds,
                    faults=[es.faults.CCMDropout(ccm=2, t_on_s=seconds / 3, t_off_s=2 * seconds / 3)], **WARM),
        es.Scenario(name="rail_a_lost", duration_s=seconds, seed=3,
                    faults=[es.faults.SensorFault(sensor="rail_p_a", mode="loss", t_on_s=seconds / 6)], **WARM),
        es.Scenario(name="load_step", duration_s=seconds,
                    faults=[es.faults.LoadStep(t_on_s=seconds / 3, scale=1.3)], **WARM),
        es.Scenario(name="start", duration_s=seconds, initial=es.Initial(crank_deg=100.0),
                    commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0)]),
        es.Scenario(name="gas", duration_s=seconds, initial=es.Initial(speed_rpm=80.0),
                    commands=[es.Command(t_s=0.0, speed_setpoint_rpm=80.0, fuel_mode="gas")]),
    ]


def compare(acc, ref):
    a, b = acc.timeseries(), ref.timeseries()
    worst = {}
    for col in a.columns:
        if col in ("scenario", "t_s") or a[col].dtype.kind not in "fiub":
            continue
        x, y = a[col].to_numpy(float), b[col].to_numpy(float)
        scale = max(float(np.nanmax(y) - np.nanmin(y)) if np.isfinite(y).any() else 0.0, 1.0)
        both = np.isfinite(x) & np.isfinite(y)
        same_nan = bool(np.array_equal(np.isfinite(x), np.isfinite(y)))
        worst[col] = float(np.max(np.abs(x[both] - y[both])) / scale) if both.any() else 0.0
        if not same_nan:
            worst[col] = float("inf")
    try:
        pd.testing.assert_frame_equal(acc.events(), ref.events())
        events_equal = True
    except AssertionError:
        events_equal = False
    try:
        pd.testing.assert_frame_equal(acc.cycles(), ref.cycles(), rtol=1e-3, atol=0.05)
        cycles_close = True
    except AssertionError:
        cycles_close = False
    top = sorted(worst.items(), key=lambda kv: -kv[1])[:5]
    return dict(worst_share_of_range=max(worst.values()), worst_signals=dict(top), events_equal=events_equal,
                cycles_close=cycles_close, agree=max(worst.values()) <= TOL and events_equal and cycles_close)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--out", help="also write the line to this JSON file")
    a = ap.parse_args()
    acc_dev = jax.devices()[:1]
    cpu = jax.devices("cpu")
    sc = mixed(a.seconds)
    acc = es.simulate("x62df", sc, devices=acc_dev)
    again = es.simulate("x62df", sc, devices=acc_dev)
    ref = es.simulate("x62df", sc, devices=cpu[:min(2, len(cpu))])
    row = dict(device=acc_dev[0].device_kind, platform=acc_dev[0].platform, reference=f"{min(2, len(cpu))} cpu",
               seconds=a.seconds, scenarios=len(sc), tolerance=TOL, jax=jax.__version__,
               repeat_identical=bool(acc.timeseries().equals(again.timeseries()) and acc.events().equals(again.events())),
               **compare(acc, ref))
    print(json.dumps(row), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(row, f, indent=1)


if __name__ == "__main__":
    main()
