"""Execute, render and strip the notebooks in this folder.

    python notebooks/run.py execute [NOTEBOOK ...] [--out DIR] [--small] [--html]
    python notebooks/run.py strip [NOTEBOOK ...]
    python notebooks/run.py check [NOTEBOOK ...]

`execute` runs each notebook top to bottom in a fresh kernel (nbclient) with the working
directory at the notebook, and writes the executed copy, outputs included, to DIR (default
results/notebooks/), as .html too with --html (needs nbconvert: pip install -e '.[notebooks]').
--small sets ENGINESIM_NB_SMALL=1, the test size. `strip` removes outputs and execution
counts in place (the committed form); `check` exits 1 if a notebook has any.
Notebooks read their inputs from the environment (see notebooks/README.md):
ENGINESIM_NB_SMALL, ENGINESIM_RESULTS, ENGINESIM_NB_OUT.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent


def notebooks(paths=()) -> list[Path]:
    return [Path(p) for p in paths] if paths else sorted(HERE.glob("*.ipynb"))


def execute(path, env=None, timeout: int = 1800):
    """Run the notebook at `path` in a fresh python3 kernel whose environment is ours plus
    `env` (a value of None removes that variable); returns the executed notebook (raises
    nbclient's CellExecutionError with the failing cell's traceback)."""
    from nbclient import NotebookClient
    path = Path(path)
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute(env={k: v for k, v in {**os.environ, **(env or {})}.items() if v is not None})
    return nb


def strip(nb):
    """The notebook without outputs, execution counts and per-run metadata."""
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
        cell.metadata.pop("execution", None)
    return nb


def has_outputs(nb) -> bool:
    return any(c.cell_type == "code" and (c.outputs or c.execution_count is not None) for c in nb.cells)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="notebooks/run.py", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("execute")
    e.add_argument("notebooks", nargs="*")
    e.add_argument("--out", default=str(HERE.parent / "results" / "notebooks"))
    e.add_argument("--small", action="store_true", help="ENGINESIM_NB_SMALL=1 (the test size)")
    e.add_argument("--html", action="store_true", help="also write HTML (nbconvert)")
    for name in ("strip", "check"):
        sub.add_parser(name).add_argument("notebooks", nargs="*")
    args = p.parse_args(argv)
    paths = notebooks(args.notebooks)
    if args.cmd == "strip":
        for path in paths:
            nbformat.write(strip(nbformat.read(path, as_version=4)), path)
        return 0
    if args.cmd == "check":
        bad = [str(path) for path in paths if has_outputs(nbformat.read(path, as_version=4))]
        for b in bad:
            print(f"{b}: has outputs; run python notebooks/run.py strip", file=sys.stderr)
        return 1 if bad else 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for path in paths:
        nb = execute(path, env={"ENGINESIM_NB_SMALL": "1"} if args.small else None)
        nbformat.write(nb, out / path.name)
        print(out / path.name)
        if args.html:
            from nbconvert import HTMLExporter
            body, _ = HTMLExporter().from_notebook_node(nb)
            (out / path.with_suffix(".html").name).write_text(body, encoding="utf-8")
            print(out / path.with_suffix(".html").name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
