"""Cell and notebook constructors shared by the notebook builders (nbformat)."""

from __future__ import annotations

import textwrap

import nbformat
from nbformat.notebooknode import NotebookNode

_KERNELSPEC = {"name": "python3", "display_name": "Python 3", "language": "python"}
_LANGUAGE_INFO = {"name": "python"}


def md(text: str) -> NotebookNode:
    """A markdown cell; ``text`` is dedented and stripped."""
    return nbformat.v4.new_markdown_cell(textwrap.dedent(text).strip())


def code(text: str) -> NotebookNode:
    """A code cell with no outputs; ``text`` is dedented and stripped."""
    return nbformat.v4.new_code_cell(textwrap.dedent(text).strip())


def notebook(cells: list[NotebookNode]) -> NotebookNode:
    """A notebook of ``cells`` with deterministic cell ids and metadata."""
    for index, cell in enumerate(cells):
        cell["id"] = f"cell-{index:02d}"
    nb = nbformat.v4.new_notebook(
        cells=cells,
        metadata={"kernelspec": dict(_KERNELSPEC), "language_info": dict(_LANGUAGE_INFO)},
    )
    nb["nbformat"], nb["nbformat_minor"] = 4, 5
    nbformat.validate(nb)
    return nb
