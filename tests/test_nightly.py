"""The nightly campaign (`campaigns/nightly.toml`, 454 scenarios on both engines) as CI
runs it: every requirement passes, and no revolution is lost from any scenario's cycles
(each cycle number once, contiguous; a BDC crossing that rounded to two steps once
counted a cycle twice, lost its row, and halved that revolution's speed)."""
import numpy as np
import pandas as pd
import pytest

from enginesim.runner import run_campaign
from pathlib import Path

NIGHTLY = Path(__file__).parents[1] / "campaigns" / "nightly.toml"


@pytest.fixture(scope="module")
def night(tmp_path_factory):
    return run_campaign(NIGHTLY, tmp_path_factory.mktemp("nightly") / "r")


def test_the_nightly_campaign_passes(night):
    v = night.verdicts
    assert night.code == 0, v[v.verdict != "pass"].head(10).to_string()
    assert len(night.scenarios) == 454 and set(night.scenarios.status) == {"ok"}
    assert len(v) == 2389 and set(v.verdict) == {"pass"}


def test_every_scenario_keeps_every_revolution(night):
    cy = pd.read_parquet(night.path / "cycles.parquet")
    sc = night.scenarios.set_index("scenario")
    for name, g in cy.groupby("scenario", sort=False):
        n = g.cycle.to_numpy()
        assert n[0] >= 1 and np.array_equal(np.diff(n), np.ones(len(n) - 1, n.dtype)), (name, n[:30])
        assert np.all(np.diff(g.t_s.to_numpy()) > 0), name
    # every scenario that turns records its revolutions (the warm ones from the first)
    turning = sc[sc.speed_rpm > 0].index
    assert set(turning) <= set(cy.scenario)
