"""pyproject.toml against the code: what the packages import is declared, what is declared is
used, the license is an SPDX expression, and a wheel holds every subpackage."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("ta40_pin", "identification")
DISTRIBUTION = {"pinocchio": "pin", "PIL": "pillow", "zmq": "pyzmq", "IPython": "ipython",
                "typing_extensions": "typing-extensions", "cv2": "opencv-python-headless", "yaml": "pyyaml",
                "sklearn": "scikit-learn", "umsgpack": "u-msgpack-python"}
"""Import name -> distribution, where they differ."""
NOTEBOOK_ONLY = {"ipython": "viewer.inline_html runs inside a notebook, whose kernel is IPython"}
OPTIONAL = {"dask": "cluster", "rosbags": "ros"}
"""Imported only by an optional feature (rehearse --scheduler, import-bag): declared in this extra instead."""
TYPE_CHECKING_ONLY = {
    "typing-extensions": "Unpack (typing.Unpack from Python 3.11) under TYPE_CHECKING: mypy reads it, "
                         "and mypy depends on it",
}
USED_WITHOUT_IMPORT = {
    "example-robot-data": "its robot files (ta40_pin.robots), never imported",
    "pycollada": "trimesh's reader of the Collada meshes the viewer loads",
}


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def _name(requirement: str) -> str:
    return re.split(r"[\s<>=!~;\[(]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _imported_distributions() -> dict[str, set[str]]:
    """Third-party distributions the packages import (at module level or inside functions)."""
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    modules = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    modules = [node.module]
                else:
                    continue
                for module in modules:
                    top = module.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in PACKAGES:
                        found.setdefault(DISTRIBUTION.get(top, top).lower(), set()).add(
                            str(path.relative_to(REPO)))
    return found


def test_every_distribution_the_packages_import_is_a_declared_dependency():
    declared = {_name(r) for r in _pyproject()["project"]["dependencies"]}
    imported = _imported_distributions()
    missing = {name: sorted(files) for name, files in imported.items()
               if name not in declared and name not in NOTEBOOK_ONLY and name not in TYPE_CHECKING_ONLY
               and name not in OPTIONAL}
    assert not missing, f"imported but not in [project] dependencies: {missing}"
    extras = _pyproject()["project"]["optional-dependencies"]
    for name, extra in OPTIONAL.items():
        assert name in {_name(r) for r in extras[extra]} and name in {_name(r) for r in extras["test"]}


def test_every_declared_dependency_is_used():
    declared = {_name(r) for r in _pyproject()["project"]["dependencies"]}
    unused = declared - set(_imported_distributions()) - set(USED_WITHOUT_IMPORT)
    assert not unused, f"declared but never imported: {sorted(unused)}"


def test_the_license_is_an_spdx_expression_and_the_packages_include_their_subpackages():
    project = _pyproject()
    assert project["project"]["license"] == "MIT"  # not the deprecated {text = ...} table
    include = project["tool"]["setuptools"]["packages"]["find"]["include"]
    for init in REPO.glob("*/**/__init__.py"):
        package = ".".join(init.parent.relative_to(REPO).parts)
        if package.split(".")[0] in PACKAGES:
            assert any(re.fullmatch(pattern.replace(".", r"\.").replace("*", ".*"), package)
                       for pattern in include), package


def test_nothing_cites_a_file_outside_the_repository():
    """The code, templates and docs reach a user's clone (and the report every user's
    browser): they cite papers and the repository's own files, not notes kept elsewhere."""
    outside = re.compile("(DOMAIN|STYLE)" + r"\.md")
    generated = REPO / "notebooks" / "scenes"  # what the notebooks write (not committed)
    cited = [str(path.relative_to(REPO))
             for folder in (*PACKAGES, "docs", "notebooks", "benchmarks", "scripts")
             for path in (REPO / folder).rglob("*") if path.is_file() and path.suffix in
             {".py", ".md", ".j2", ".html", ".ipynb", ".sh", ".toml"}
             and generated not in path.parents
             if outside.search(path.read_text(encoding="utf-8", errors="replace"))]
    cited += [name for name in ("README.md", "pyproject.toml") if outside.search((REPO / name).read_text())]
    assert cited == [], f"files citing notes outside the repository: {cited}"


def test_every_data_file_of_the_packages_is_package_data():
    """A file the packages read at run time (templates, py.typed) goes into the wheel: each
    committed file of a package that is not Python is matched by its package's package-data,
    expanded as setuptools does (``glob`` from the package's directory, where ``*`` stops at ``/``)."""
    import glob
    import subprocess

    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: the committed files are unknown")
    package_data = _pyproject()["tool"]["setuptools"]["package-data"]
    files = subprocess.run(["git", "ls-files", "-z", *PACKAGES], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split("\0")
    shipped = {str(Path(*package.split(".")) / match)
               for package, patterns in package_data.items() for pattern in patterns
               for match in glob.glob(pattern, root_dir=REPO / Path(*package.split(".")), recursive=True)}
    missing = [name for name in files if name and not name.endswith(".py") and name not in shipped]
    assert missing == [], f"not in [tool.setuptools.package-data]: {missing}"
