"""No function in the packages is over 80 lines (issue 20): a long function is several ideas."""

from __future__ import annotations

import ast

import pytest

from .conftest import REPO

LIMIT = 80
FILES = sorted(p for package in ("identification", "ta40_pin") for p in (REPO / package).rglob("*.py"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_function_is_over_80_lines(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
            for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno is not None and node.end_lineno - node.lineno + 1 > LIMIT]
    assert long == [], f"{path.relative_to(REPO)}: {long}"
