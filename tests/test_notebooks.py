"""Every notebook runs from its source, and each committed .ipynb has that source's cells.

A notebook is a jupytext percent-format script ``notebooks/NN_name.py`` paired with
``notebooks/NN_name.ipynb`` (``formats: ipynb,py:percent``). The .py is what a diff
reads. Edit either in Jupyter (jupytext saves both), or edit the .py and run
``jupytext --sync notebooks/NN_name.py``; or run

    TA40_UPDATE_NOTEBOOKS=1 .venv/bin/python -m pytest tests/test_notebooks.py

which executes every notebook exactly as these tests do and writes its .ipynb.
"""

from __future__ import annotations

import difflib
import os
import re

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient

from .conftest import REPO

NOTEBOOK_DIR = REPO / "notebooks"
SOURCES = sorted(NOTEBOOK_DIR.glob("*.py"))
NAME = re.compile(r"(\d{2})_[a-z0-9_]+\.py")
PAIRING = "ipynb,py:percent"
UPDATE = os.environ.get("TA40_UPDATE_NOTEBOOKS") == "1"


def cells(nb) -> list[tuple[str, str]]:
    return [(cell.cell_type, cell.source) for cell in nb.cells]


def execute(source):
    """Run the notebook read from ``source`` headless, from the notebooks folder."""
    nb = jupytext.read(source)
    NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        record_timing=False,  # no timestamps in committed outputs
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    ).execute()
    return nb


def write_executed(nb, path) -> None:
    """Write ``nb`` to ``path``, keeping the cell ids of the notebook there (smaller diffs)."""
    if path.exists():
        old = nbformat.read(path, as_version=4)
        matcher = difflib.SequenceMatcher(a=cells(old), b=cells(nb), autojunk=False)
        for block in matcher.get_matching_blocks():
            for k in range(block.size):
                nb.cells[block.b + k].id = old.cells[block.a + k].id
    nb.metadata["jupytext"] = {"formats": PAIRING}
    jupytext.write(nb, path, fmt="ipynb")


def test_notebooks_are_numbered_consecutively_from_01():
    """Every .py in notebooks/ is a notebook NN_name.py, numbered 01, 02, ... with no gap."""
    names = [p.name for p in SOURCES]
    assert names, f"no notebooks in {NOTEBOOK_DIR}"
    unnamed = [n for n in names if not NAME.fullmatch(n)]
    assert unnamed == [], f"{unnamed}: a notebook is named NN_lowercase_words.py"
    numbers = [int(NAME.fullmatch(n).group(1)) for n in names]
    assert numbers == list(range(1, len(names) + 1)), f"numbering has gaps or repeats: {names}"


def test_every_notebook_is_a_percent_script_paired_with_an_ipynb():
    for source in SOURCES:
        meta = jupytext.read(source).metadata["jupytext"]
        assert meta["formats"] == PAIRING, f"{source.name}: header needs formats: {PAIRING}"
        assert meta["text_representation"]["format_name"] == "percent", source.name
        if not UPDATE:
            assert source.with_suffix(".ipynb").exists(), f"{source.name} has no .ipynb"
    orphans = sorted({p.stem for p in NOTEBOOK_DIR.glob("*.ipynb")} - {p.stem for p in SOURCES})
    assert orphans == [], f"{orphans}: .ipynb without a .py source"


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_notebook_executes_from_its_source(source):
    """Every cell runs, its asserts included (CellExecutionError otherwise)."""
    nb = execute(source)
    if UPDATE:
        write_executed(nb, source.with_suffix(".ipynb"))


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_committed_ipynb_has_the_cells_of_its_source(source):
    """Same cells, same sources, in the same order; outputs are allowed."""
    committed = source.with_suffix(".ipynb")
    expected, found = cells(jupytext.read(source)), cells(jupytext.read(committed))
    stale = [k for k, (a, b) in enumerate(zip(expected, found)) if a != b]
    assert len(expected) == len(found) and stale == [], (
        f"{committed.name} is out of sync with {source.name} (cells {stale}, "
        f"{len(found)} vs {len(expected)} cells): run `jupytext --sync {source.name}` or "
        "TA40_UPDATE_NOTEBOOKS=1 pytest tests/test_notebooks.py"
    )
