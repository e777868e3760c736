"""The golden results directory (tests/data/golden): a small fixed run whose tables every
later commit must reproduce, bit for bit with the jax and jaxlib recorded beside it, to
float tolerance with others (tests/test_golden.py).

    python tests/golden.py      # regenerate it (a physics change: say why in the commit)

Three x62df scenarios of 1 s under the reference ECS, float32, records at 20 Hz, a crank
window of 0.2 s: a start from 212 deg, a warm engine at 60 % load with a speed-sensor
offset and an injector stuck open, and a CCM dropout; run in both modes.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import enginesim as es

GOLDEN = Path(__file__).parent / "data" / "golden"
TABLES = ("timeseries", "cycles", "events", "scenarios", "crank")
MODES = ("fused", "host")


def scenarios():
    return [
        es.Scenario(name="start_212", duration_s=1.0, initial=es.Initial(crank_deg=212.0),
                    commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0)]),
        es.Scenario(name="warm_faults", duration_s=1.0, initial=es.Initial(speed_rpm=80.0), load=es.Load(scale=0.6),
                    commands=[es.Command(t_s=0.0, speed_setpoint_rpm=85.0)], seed=7,
                    faults=[es.faults.SensorFault(sensor="speed_a", mode="offset", value=3.0, t_on_s=0.3),
                            es.faults.ActuatorFault(actuator="injector", index=(2, 1), mode="stuck_open",
                                                    t_on_s=0.5)]),
        es.Scenario(name="ccm_drop", duration_s=1.0, initial=es.Initial(speed_rpm=60.0, crank_deg=100.0),
                    commands=[es.Command(t_s=0.0, speed_setpoint_rpm=70.0)],
                    faults=[es.faults.CCMDropout(ccm=2, t_on_s=0.2, t_off_s=0.7)]),
    ]


def run(mode: str):
    return es.simulate("x62df", scenarios(), mode=mode, record_hz=20.0, devices=1,
                       windows=[es.Window(t_on_s=0.1, t_off_s=0.3, scenarios=("warm_faults",))])


def versions() -> dict:
    import jax
    import jaxlib
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__}


def main():
    shutil.rmtree(GOLDEN, ignore_errors=True)
    for mode in MODES:
        run(mode).write(GOLDEN / mode)
    (GOLDEN / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
    print(f"wrote {GOLDEN} with {versions()}", file=sys.stderr)


if __name__ == "__main__":
    main()
