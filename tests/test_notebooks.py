"""Every notebook in notebooks/ runs top to bottom (nbclient, a fresh kernel) at its test
size, from a fresh clone, and is committed without outputs. A new notebook is picked up by
the glob. "A fresh clone": a copy of notebooks/ and campaigns/ with no results/ beside them,
ENGINESIM_NB_SMALL=1 (unset for the paper notebook, which runs at full size) and neither
ENGINESIM_RESULTS nor ENGINESIM_NB_OUT set (the environment documented in notebooks/README.md), so the sweep notebook runs its bundled campaign and every
notebook writes into the copy's results/. What the notebooks import is installed by the
README's notebook install (`.[notebooks]`) and by `.[test]`, which CI executes them with."""
import ast
import importlib.metadata
import importlib.util
import re
import shutil
import sys
import tomllib
from pathlib import Path

import nbformat
import pytest

HERE = Path(__file__).parent.parent / "notebooks"
NOTEBOOKS = sorted(HERE.glob("*.ipynb"))
_spec = importlib.util.spec_from_file_location("notebook_runner", HERE / "run.py")
runner = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(runner)
FRESH = {"ENGINESIM_NB_SMALL": "1", "ENGINESIM_RESULTS": None, "ENGINESIM_NB_OUT": None}
# run at full size here (ENGINESIM_NB_SMALL unset): compiling dominates, so it takes no longer
# than its small size (about a minute either way on 2 busy cores)
FULL_SIZE = {"paper_validation"}


def fresh_clone(tmp_path) -> Path:
    """A copy of what a clone holds for the notebooks (notebooks/*.ipynb, campaigns/), no results/."""
    root = tmp_path / "clone"
    (root / "notebooks").mkdir(parents=True)
    for p in NOTEBOOKS:
        shutil.copy(p, root / "notebooks")
    shutil.copytree(HERE.parent / "campaigns", root / "campaigns")
    return root


def code(nb) -> list:
    return [c for c in nb.cells if c.cell_type == "code"]


def test_the_notebooks_are_found():
    assert {"paper_validation.ipynb", "sweep_analysis.ipynb"} <= {p.name for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert not runner.has_outputs(nb), f"{path.name}: run  python notebooks/run.py strip {path.name}"
    # the input size comes from the environment: a notebook reads ENGINESIM_NB_SMALL
    assert "ENGINESIM_NB_SMALL" in "".join(c.source for c in code(nb))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_from_a_fresh_clone(path, tmp_path):
    root = fresh_clone(tmp_path)
    full = path.stem in FULL_SIZE
    nb = runner.execute(root / "notebooks" / path.name, env={**FRESH, "ENGINESIM_NB_SMALL": None if full else "1"},
                        timeout=600)
    errors = [o for c in code(nb) for o in c.outputs if o.output_type == "error"]
    assert not errors, errors[0].get("evalue")
    said = "".join(o.text for c in code(nb) for o in c.outputs if o.output_type == "stream" and o.name == "stdout")
    if full:
        # the paper's validation tests, at the campaign file's own times, pass their requirements
        assert f"exit code 0; results in {root / 'results' / 'paper_validation'}" in said, said
    images = [o for c in code(nb) for o in c.outputs if "image/png" in o.get("data", {})]
    assert images, f"{path.name} shows no figure"
    if path.stem == "sweep_analysis":
        # no results/nightly and no ENGINESIM_RESULTS: it ran the bundled campaign, said so
        # first, and analysed that run
        first = code(nb)[0].outputs[0]
        assert first.output_type == "stream" and first.name == "stdout", first
        assert first.text.startswith(f"no results directory at {root / 'results' / 'nightly'}"), first.text
        bundled = root / "results" / "sweeps_tiny"
        assert f"running the bundled campaign {root / 'campaigns' / 'sweeps_tiny.toml'}" in first.text
        said = "".join(o.text for o in code(nb)[0].outputs if o.output_type == "stream" and o.name == "stdout")
        assert said.endswith(f"analysing {bundled}\n"), said
        assert (bundled / "verdicts.parquet").is_file() and (bundled / "manifest.json").is_file()


def _parameters(path, tmp_path, monkeypatch, env) -> dict:
    """The namespace after the notebook's first code cell (its parameters), run in this
    process from a fresh clone's notebooks/ with `env` (None: unset)."""
    root = fresh_clone(tmp_path)
    monkeypatch.chdir(root / "notebooks")
    for k, v in env.items():
        if v is None:
            monkeypatch.delenv(k, raising=False)
        else:
            monkeypatch.setenv(k, v)
    ns = {}
    exec(code(nbformat.read(path, as_version=4))[0].source, ns)
    return ns


def test_sweep_notebook_reads_the_results_it_is_given(tmp_path, monkeypatch, capsys):
    given = tmp_path / "given"
    ns = _parameters(HERE / "sweep_analysis.ipynb", tmp_path, monkeypatch, {**FRESH, "ENGINESIM_RESULTS": str(given)})
    assert ns["RESULTS"] == given and "CAMPAIGN" not in ns
    assert capsys.readouterr().out == f"analysing {given}\n"
    assert not (tmp_path / "clone" / "results").exists()


def test_sweep_notebook_reads_results_nightly_where_it_exists(tmp_path, monkeypatch, capsys):
    nightly = tmp_path / "clone" / "results" / "nightly"
    nightly.mkdir(parents=True)
    (nightly / "manifest.json").write_text("{}")
    ns = _parameters(HERE / "sweep_analysis.ipynb", tmp_path, monkeypatch, FRESH)
    assert ns["RESULTS"] == nightly and "CAMPAIGN" not in ns
    assert capsys.readouterr().out == f"analysing {nightly}\n"


def _name(requirement: str) -> str:
    return re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.-]+", requirement).group()).lower()


def test_what_the_notebooks_import_is_in_the_notebook_and_test_installs():
    project = tomllib.loads((HERE.parent / "pyproject.toml").read_text())["project"]
    base = {_name(r) for r in project["dependencies"]}
    extra = {k: {_name(r) for r in v} for k, v in project["optional-dependencies"].items()}
    # the runner (notebooks/run.py execute) and the kernel
    assert {"nbclient", "nbformat", "ipykernel"} <= extra["notebooks"] & extra["test"]
    dists = importlib.metadata.packages_distributions()
    imported = set()
    for path in NOTEBOOKS:
        for c in code(nbformat.read(path, as_version=4)):
            src = "\n".join(line for line in c.source.splitlines() if not line.lstrip().startswith(("%", "!")))
            for node in ast.walk(ast.parse(src)):
                if isinstance(node, ast.Import):
                    imported |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"enginesim"}
    assert {"IPython", "matplotlib", "pandas"} <= third_party
    for module in sorted(third_party):
        names = {_name(d) for d in dists.get(module, [])}
        assert names & (base | extra["notebooks"]), f"{module} ({names}) is not installed by .[notebooks]"
        assert names & (base | extra["test"]), f"{module} ({names}) is not installed by .[test]"
