"""Today's code reproduces the golden results directory (tests/golden.py): every table of
both modes column by column, names and dtypes included; bit for bit where the jax and
jaxlib versions are those recorded with it, else to float tolerance (1e-4 of each float
column's largest magnitude: XLA's fusion, and so its rounding, may differ between
versions; float32 state over 1 s)."""
import json

import numpy as np
import pandas as pd
import pytest

import enginesim as es

from golden import GOLDEN, MODES, TABLES, run, versions


def compare(got: pd.DataFrame, want: pd.DataFrame, exact: bool, where: str):
    assert list(got.columns) == list(want.columns), where
    assert len(got) == len(want), where
    for c in want.columns:
        g, w = got[c].to_numpy(), want[c].to_numpy()
        assert g.dtype == w.dtype, f"{where}.{c}: {g.dtype} != {w.dtype}"
        if exact or not np.issubdtype(w.dtype, np.floating):
            assert pd.Series(g).equals(pd.Series(w)), f"{where}.{c} differs"
        else:
            scale = np.nanmax(np.abs(w)) if np.isfinite(w).any() else 0.0
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-4 * max(scale, 1e-12), equal_nan=True,
                                       err_msg=f"{where}.{c}")


@pytest.mark.parametrize("mode", MODES)
def test_the_golden_results_are_reproduced(mode):
    recorded = json.loads((GOLDEN / "versions.json").read_text())
    exact = recorded == versions()
    want = es.open_results(GOLDEN / mode)
    got = run(mode)
    for name in TABLES:
        compare(getattr(got, name)(), getattr(want, name)(), exact, f"{mode}/{name}")
