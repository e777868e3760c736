"""The limits a run is held to, checked where the input enters (the campaign parser, the
command line, the start of `simulate`), and the estimate of a campaign's work that is
checked against them before anything is written (`docs/campaign-format.md`, "Limits").

- The plant step: 10 us to 2 ms. The model is the paper's at 1 ms (0.6 deg of crank at
  97 rpm); at 2 ms the crank turns 1.2 deg a step at rated speed, beyond that the
  injection, the valve events and the heat release are no longer resolved.
- The ECS period: a whole number of plant steps, at least one, at most 1 s.
- The record period (1 / record_hz): a whole number of ECS periods, at least one.
- A campaign of more than MAX_SCENARIOS scenarios, more than MAX_STEPS scenario-steps or
  more than MAX_OUTPUT_BYTES of estimated results needs `--force`; one of more than
  HARD_MAX_SCENARIOS is refused (its expansion alone would take gigabytes)."""
from __future__ import annotations

import math
import re

# a scenario's, campaign's or requirement's name: results use it as a file name
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")


def check_name(value) -> None:
    """ValueError (naming the field) unless value is a name `SAFE_NAME` allows."""
    if not isinstance(value, str) or not SAFE_NAME.match(value):
        raise ValueError("name: must be 1-128 letters, digits, '_', '.' or '-', starting with a letter or digit "
                         f"(safe as a file name), got {value!r}")

DT_S = (1e-5, 2e-3)
MAX_ECS_PERIOD_S = 1.0
MAX_SCENARIOS = 20_000
HARD_MAX_SCENARIOS = 200_000
MAX_STEPS = 2e10              # scenario-steps: about 4 to 6 hours at 1-1.5 M/s on 2 cores
MAX_OUTPUT_BYTES = 50e9
MAX_SPEED_FACTOR = 1.5        # the fastest an engine turns in a run, x rated (overspeed trips at ~1.2)


def max_revolutions(seconds: float, rated_rpm: float) -> float:
    """The most revolutions an engine rated `rated_rpm` makes in `seconds`, at
    MAX_SPEED_FACTOR x rated: what buffers of per-cycle values are sized for."""
    return seconds * MAX_SPEED_FACTOR * rated_rpm / 60.0


def timing(dt_s, ecs_period_s, record_hz) -> tuple[int, int]:
    """(plant steps per ECS period, ECS periods per record), or ValueError("key: problem")."""
    for key, v in (("dt_s", dt_s), ("ecs_period_s", ecs_period_s), ("record_hz", record_hz)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{key}: must be a positive number, got {v!r}")
    lo, hi = DT_S
    if not lo <= dt_s <= hi:
        raise ValueError(f"dt_s: must be {lo:g} to {hi:g} s (the model is resolved at 1 ms), got {dt_s:g}")
    if ecs_period_s < dt_s:
        raise ValueError(f"ecs_period_s: must be at least one plant step ({dt_s:g} s), got {ecs_period_s:g}")
    if ecs_period_s > MAX_ECS_PERIOD_S:
        raise ValueError(f"ecs_period_s: must be at most {MAX_ECS_PERIOD_S:g} s, got {ecs_period_s:g}")
    n_ecs = round(ecs_period_s / dt_s)
    if not math.isclose(n_ecs * dt_s, ecs_period_s, rel_tol=1e-9):
        raise ValueError(f"ecs_period_s: must be a whole number of plant steps ({dt_s:g} s), got {ecs_period_s:g}")
    record_s = 1.0 / record_hz
    if record_s < ecs_period_s * (1 - 1e-9):
        raise ValueError(f"record_hz: the record period (1 / {record_hz:g} Hz) must be at least one ECS period "
                         f"({ecs_period_s:g} s): at most {1 / ecs_period_s:g} Hz")
    per_record = round(record_s / ecs_period_s)
    if not math.isclose(per_record * ecs_period_s * record_hz, 1.0, rel_tol=1e-6):
        raise ValueError(f"record_hz: the record period (1 / {record_hz:g} Hz) must be a whole number of ECS "
                         f"periods ({ecs_period_s:g} s)")
    return n_ecs, per_record


def output_bytes(n_scenarios: int, sim_s: float, record_hz: float, n_columns: int, n_cyl: int,
                 rated_rpm: float) -> float:
    """An estimate of the results' size: the timeseries (every column 4 bytes, a record
    every 1 / record_hz, plus Parquet's overhead) and the cycles (a row per revolution)."""
    records = sim_s * record_hz
    revolutions = max_revolutions(sim_s, rated_rpm)
    return 1.2 * (records * (n_columns + 2) * 4 + revolutions * (3 * n_cyl + 3) * 8) + n_scenarios * 2e3
