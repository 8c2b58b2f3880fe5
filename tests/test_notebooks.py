"""Every notebook runs from its source, and each committed .ipynb is that source, executed.

A notebook is a jupytext percent-format script ``notebooks/NN_name.py`` paired with
``notebooks/NN_name.ipynb`` (``formats: ipynb,py:percent``). The .py is what a diff
reads; the .ipynb is committed executed, with its outputs, so that a code host shows
the figures. Edit the .py (or either file in Jupyter, which saves both), then run

    TA40_UPDATE_NOTEBOOKS=1 .venv/bin/python -m pytest tests/test_notebooks.py

which executes every notebook exactly as these tests do and writes its .ipynb.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import re
import tempfile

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
MAX_NOTEBOOK_BYTES = 1_500_000
"""A committed notebook stays small: 3D scenes go to scenes/*.html, not into outputs."""


def cells(nb) -> list[tuple[str, str]]:
    return [(cell.cell_type, cell.source) for cell in nb.cells]


def source_digest(nb) -> str:
    """sha256 of the cells' types and sources: which source the outputs came from."""
    return hashlib.sha256(json.dumps(cells(nb)).encode()).hexdigest()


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
    """Write ``nb`` to ``path``: the same outputs give the same file.

    Consecutive pieces of one stream are joined (how the kernel splits a cell's prints
    depends on timing), and the cell ids of the notebook already there are kept.
    """
    for cell in nb.cells:
        outputs = []
        for out in cell.get("outputs", []):
            last = outputs[-1] if outputs else None
            if last and out.output_type == last.output_type == "stream" and out.name == last.name:
                last.text += out.text
            else:
                outputs.append(out)
        if cell.cell_type == "code":
            cell.outputs = outputs
    nb.metadata["ta40_calib"] = {"executed_source_sha256": source_digest(nb)}
    if path.exists():
        old = nbformat.read(path, as_version=4)
        matcher = difflib.SequenceMatcher(a=cells(old), b=cells(nb), autojunk=False)
        for block in matcher.get_matching_blocks():
            for k in range(block.size):
                nb.cells[block.b + k].id = old.cells[block.a + k].id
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


NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
PRINTED_RTOL, PRINTED_ATOL = 1e-3, 1e-6
"""How far a number a notebook prints may move between machines (BLAS, platform; round-off
residuals of 1e-10 mm move by orders of magnitude): a
committed output further from a fresh run's is stale."""


def printed(nb) -> list[str]:
    """What each code cell printed: its stdout, and the plain text of its result. Displays
    (figures, a scene's still picture, which needs Chromium) and stderr are left aside."""
    texts = []
    for cell in (c for c in nb.cells if c.cell_type == "code"):
        text = ""
        for out in cell.get("outputs", []):
            if out.output_type == "stream" and out.name == "stdout":
                text += out.text
            elif out.output_type == "execute_result":
                text += out.get("data", {}).get("text/plain", "") + "\n"
        texts.append(text)
    return texts


def stale_outputs(committed, fresh) -> list[str]:
    """Where the committed notebook's printed output is not a fresh run's: its text (numbers
    aside) differs, or a number is beyond PRINTED_RTOL / PRINTED_ATOL of the fresh one."""
    found = []
    for k, (old, new) in enumerate(zip(printed(committed), printed(fresh), strict=True)):
        if NUMBER.sub("#", old) != NUMBER.sub("#", new):
            found.append(f"code cell {k + 1} prints other text: {old[:200]!r} -> {new[:200]!r}")
            continue
        for a, b in zip(map(float, NUMBER.findall(old)), map(float, NUMBER.findall(new))):
            if not math.isclose(a, b, rel_tol=PRINTED_RTOL, abs_tol=PRINTED_ATOL):
                found.append(f"code cell {k + 1} printed {a:g}, a fresh run prints {b:g}")
                break
    return found


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_notebook_executes_from_its_source_and_prints_what_its_ipynb_shows(source):
    """Every cell runs, its asserts included (CellExecutionError otherwise), and prints what
    the committed .ipynb shows, its numbers to PRINTED_RTOL: a library change that moves a
    number the notebook prints makes the committed outputs stale, and this fails (issue 20;
    the digest test below sees only the sources)."""
    nb = execute(source)
    if UPDATE:
        write_executed(nb, source.with_suffix(".ipynb"))
        return
    committed = nbformat.read(source.with_suffix(".ipynb"), as_version=4)
    stale = stale_outputs(committed, nb)
    assert stale == [], (f"{source.with_suffix('.ipynb').name} is stale: {stale[:3]}; "
                         "TA40_UPDATE_NOTEBOOKS=1 pytest tests/test_notebooks.py")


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


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_committed_ipynb_is_executed_small_and_machine_independent(source):
    """The outputs come from running the current source, every code cell in order, without
    error; no output names this checkout or the temporary directory (they differ between
    machines); a notebook stays under MAX_NOTEBOOK_BYTES."""
    committed = source.with_suffix(".ipynb")
    nb = nbformat.read(committed, as_version=4)
    nbformat.validate(nb)
    executed = nb.metadata.get("ta40_calib", {}).get("executed_source_sha256")
    assert executed == source_digest(jupytext.read(source)), (
        f"the outputs of {committed.name} are not those of {source.name} as it is now: "
        "TA40_UPDATE_NOTEBOOKS=1 pytest tests/test_notebooks.py"
    )
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert [cell.execution_count for cell in code] == list(range(1, len(code) + 1)), (
        f"{committed.name} is not executed top to bottom: TA40_UPDATE_NOTEBOOKS=1 pytest "
        "tests/test_notebooks.py"
    )
    errors = [k for k, cell in enumerate(nb.cells) for out in cell.get("outputs", [])
              if out.output_type == "error"]
    assert errors == [], f"{committed.name}: cells {errors} hold errors"
    outputs = json.dumps([cell.get("outputs", []) for cell in nb.cells])
    for place in (str(REPO), tempfile.gettempdir()):
        assert place not in outputs, f"{committed.name}: an output names {place}"
    size = committed.stat().st_size
    assert size < MAX_NOTEBOOK_BYTES, f"{committed.name} is {size} bytes: embed less"


def _printing(*texts):
    """A notebook whose code cells printed ``texts`` (a stream on stdout each)."""
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("print()", outputs=[nbformat.v4.new_output(
        "stream", name="stdout", text=text)]) for text in texts]
    return nb


def test_a_committed_output_whose_numbers_or_text_moved_is_stale():
    committed = _printing("RMS 0.0500 mm after 3 iterations\n", "written: ['report.json']\n")
    assert stale_outputs(committed, _printing("RMS 0.05000001 mm after 3 iterations\n",
                                              "written: ['report.json']\n")) == []
    moved = stale_outputs(committed, _printing("RMS 0.0600 mm after 3 iterations\n",
                                               "written: ['model.json', 'report.json']\n"))
    assert len(moved) == 2 and "printed 0.05, a fresh run prints 0.06" in moved[0]
    assert "code cell 2 prints other text" in moved[1]
