"""Every notebook in notebooks/ runs top to bottom (nbclient, a fresh kernel) at its test
size, and is committed without outputs. A new notebook is picked up by the glob; it gets the
environment documented in notebooks/README.md: ENGINESIM_NB_SMALL=1, ENGINESIM_RESULTS (the
tiny sweep campaign's judged results directory) and ENGINESIM_NB_OUT (a fresh directory for
what it writes)."""
import importlib.util
from pathlib import Path

import nbformat
import pytest
from sweep_results import tiny_results

HERE = Path(__file__).parent.parent / "notebooks"
NOTEBOOKS = sorted(HERE.glob("*.ipynb"))
_spec = importlib.util.spec_from_file_location("notebook_runner", HERE / "run.py")
runner = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(runner)


def test_the_notebooks_are_found():
    assert {"paper_validation.ipynb", "sweep_analysis.ipynb"} <= {p.name for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert not runner.has_outputs(nb), f"{path.name}: run  python notebooks/run.py strip {path.name}"
    # the input size comes from the environment: a notebook reads ENGINESIM_NB_SMALL
    assert "ENGINESIM_NB_SMALL" in "".join(c.source for c in nb.cells if c.cell_type == "code")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path, tmp_path_factory):
    env = {"ENGINESIM_NB_SMALL": "1", "ENGINESIM_RESULTS": str(tiny_results(tmp_path_factory)),
           "ENGINESIM_NB_OUT": str(tmp_path)}
    nb = runner.execute(path, env=env, timeout=600)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert images, f"{path.name} shows no figure"
