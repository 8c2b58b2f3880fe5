"""The linters as tests, so CI enforces them: ruff (style, imports, likely bugs) and mypy
(pyproject.toml [tool.mypy]: both packages, every def annotated, every body checked; not
``--strict``, and the README and docs/testing.md say exactly which settings are on).

Both are in the ``test`` extra. mypy takes about 15 s on a cold cache, its cache
(.mypy_cache) makes later runs a few seconds.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True)


def test_mypy_is_clean_on_both_packages_with_the_settings_the_readme_states():
    import tomllib

    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["mypy"]
    stated = {"files", "ignore_missing_imports", "disallow_untyped_defs", "check_untyped_defs"}
    assert set(config) == stated, "the README and docs/testing.md name every mypy setting: update them"
    assert config["disallow_untyped_defs"] and config["check_untyped_defs"]
    assert set(config["files"]) == {"ta40_pin", "identification"}
    result = _run("mypy")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success: no issues found" in result.stdout


def test_ruff_is_clean():
    result = _run("ruff", "check", ".")
    assert result.returncode == 0, result.stdout + result.stderr
