"""The layers of docs/architecture.md, read off every import of the modules (ast).

Every import counts: at module level, under ``TYPE_CHECKING`` and inside a function (an
import inside a function hides a cycle; it does not remove it).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "identification"

ABOVE_MEASUREMENTS = ("estimation", "redundancy", "workflow", "record", "cli")
"""What the instrument contract layer sits below: the estimator and the redundancy
analysis that call it, and the workflow, the record and the command line on top."""
ABOVE_TERMS = ("record", "cli")
"""What the joint terms sit below."""


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> set[str]:
    """Every module that ``path`` imports, absolute (``identification.x.y``), at any depth of
    the tree; ``from . import name`` counts as the module ``package.name`` as well."""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            out.add(module)
            out.update(f"{module}.{alias.name}" for alias in node.names)
    return out


def offending(path: Path, forbidden: tuple[str, ...]) -> list[str]:
    """The imports of ``path`` of ``identification.<f>`` (or below it) for ``f`` in ``forbidden``."""
    banned = tuple(f"identification.{f}" for f in forbidden)
    return sorted(m for m in imported_modules(path)
                  if any(m == b or m.startswith(b + ".") for b in banned))


def test_imports_are_resolved_to_absolute_modules() -> None:
    """The reader itself: relative imports resolve against the module's package."""
    found = imported_modules(PACKAGE / "instruments" / "point.py")
    assert "identification.registration" in found and "identification.instruments.base" in found
    assert "identification.estimation" in imported_modules(PACKAGE / "workflow.py")


@pytest.mark.parametrize("path", sorted((PACKAGE / "instruments").glob("*.py")), ids=lambda p: p.name)
def test_measurements_import_nothing_above_them(path: Path) -> None:
    """The instrument contract layer imports neither the estimator nor the redundancy
    analysis (which call it), nor the workflow, record or command line."""
    assert offending(path, ABOVE_MEASUREMENTS) == []


@pytest.mark.parametrize("path", sorted((PACKAGE / "terms").glob("*.py")), ids=lambda p: p.name)
def test_joint_terms_import_neither_record_nor_cli(path: Path) -> None:
    assert offending(path, ABOVE_TERMS) == []


def test_registration_and_elimination_are_below_measurements() -> None:
    """The modules measurements/ registers and eliminates with import no measurement model."""
    for name in ("registration.py", "elimination.py"):
        assert offending(PACKAGE / name, ("instruments",) + ABOVE_MEASUREMENTS) == []
