"""The notebooks run, are committed without outputs, and are what their script generates."""

from __future__ import annotations

import subprocess
import sys

import nbformat
import pytest
from nbclient import NotebookClient

from .conftest import REPO

NOTEBOOK_DIR = REPO / "notebooks"
MAKE_NOTEBOOKS = NOTEBOOK_DIR / "make_notebooks.py"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))


def test_there_are_notebooks_to_check():
    assert NOTEBOOKS, f"no notebooks in {NOTEBOOK_DIR}: run {MAKE_NOTEBOOKS}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes_without_error(path):
    """Every cell runs, headless, from the notebooks folder (CellExecutionError otherwise)."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    client.execute()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_committed_notebook_has_no_outputs_and_no_execution_counts(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    dirty = [
        index
        for index, cell in enumerate(nb.cells)
        if cell.cell_type == "code" and (cell.outputs or cell.execution_count is not None)
    ]
    assert dirty == [], f"{path.name}: cells {dirty} hold outputs; run {MAKE_NOTEBOOKS.name}"


def test_make_notebooks_regenerates_the_committed_notebooks_byte_for_byte(tmp_path):
    run = subprocess.run(
        [sys.executable, str(MAKE_NOTEBOOKS), str(tmp_path)], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    generated = sorted(p.name for p in tmp_path.glob("*.ipynb"))
    assert generated == [p.name for p in NOTEBOOKS], "notebooks and script are out of step"
    stale = [p.name for p in NOTEBOOKS if (tmp_path / p.name).read_bytes() != p.read_bytes()]
    assert stale == [], f"{stale} differ from what {MAKE_NOTEBOOKS.name} writes: rerun it"
