"""The example ECS outside the package (`examples/simple_ecs`, plain NumPy, found beside
its campaign file): its campaign's verdicts, the one failure its README explains (a
drifting speed_a it cannot tell from the engine's speed), and what the run records."""
import json
from pathlib import Path

from enginesim.runner import run_campaign

EXAMPLE = Path(__file__).parents[1] / "examples" / "simple_ecs"

EXPECTED = {("start_212", "start_reached"): "pass", ("steady_80rpm", "speed_held"): "pass",
            ("load_step_80rpm", "speed_held"): "pass", ("speed_a_drift_80rpm", "speed_held"): "fail",
            ("steady_80rpm", "rail_floor"): "pass", ("load_step_80rpm", "rail_floor"): "pass",
            ("speed_a_drift_80rpm", "rail_floor"): "pass"}


def test_the_example_ecs_fails_only_its_drift_scenario(tmp_path):
    outcome = run_campaign(EXAMPLE / "campaign.toml", tmp_path / "r")
    got = {(r.scenario, r.requirement): r.verdict for r in outcome.verdicts.itertuples()}
    assert got == EXPECTED and outcome.code == 1
    assert set(outcome.scenarios.status) == {"ok"}
    drift = outcome.verdicts.set_index(["scenario", "requirement"]).loc[("speed_a_drift_80rpm", "speed_held")]
    assert drift.margin < -10.0 and 9.0 < drift.t_s < 30.0        # the real speed falls away (README)
    m = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert m["mode"] == "host" and m["controller"]["entry"] == "simple_ecs:make"
    assert m["controller"]["settings"] == {"kp": 4.0, "ki": 1.0, "rail_bar": 900.0}
    assert m["controller_names"]["mode_names"] == {"0": "stopped", "1": "air", "2": "running"}
