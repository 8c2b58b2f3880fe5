"""Build the notebooks in this folder from Python source, with nbformat.

    python notebooks/make_notebooks.py             # rewrite notebooks/*.ipynb in place
    python notebooks/make_notebooks.py OUT_DIR     # write them into OUT_DIR instead

The notebooks are generated so that their source is reviewable as Python: edit the
builder function here, run this script, commit both. They are written with no outputs
and no execution counts (outputs are never committed), with fixed cell ids and a pinned
format version, so the same source always gives byte-identical files;
``tests/test_notebooks.py`` checks that and executes every notebook.

Each notebook's cells are built by a function in its own module here (``nb01_ta40_model.py``,
``nb02_identification.py``, ``nb05_other_robot.py``; cell helpers in ``cells.py``). To add a
notebook, write such a module and register its function in :data:`NOTEBOOKS`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import nbformat
from cells import notebook
from nb01_ta40_model import ta40_model
from nb02_identification import identification_walkthrough
from nb05_other_robot import other_robot
from nbformat.notebooknode import NotebookNode

NOTEBOOK_DIR = Path(__file__).resolve().parent

NOTEBOOKS: dict[str, Callable[[], list[NotebookNode]]] = {
    "01_ta40_model.ipynb": ta40_model,
    "02_identification.ipynb": identification_walkthrough,
    "05_other_robot.ipynb": other_robot,
}
"""File name -> function returning its cells, in reading order."""


def write_notebooks(out_dir: Path = NOTEBOOK_DIR) -> list[Path]:
    """Write every notebook in :data:`NOTEBOOKS` into ``out_dir``; return the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, build in NOTEBOOKS.items():
        path = out_dir / name
        text = nbformat.writes(notebook(build()))
        path.write_text(text if text.endswith("\n") else text + "\n", encoding="utf-8",
                        newline="\n")
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "out_dir", nargs="?", type=Path, default=NOTEBOOK_DIR,
        help=f"where to write the notebooks (default: {NOTEBOOK_DIR})",
    )
    args = parser.parse_args(argv)
    for path in write_notebooks(args.out_dir):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
