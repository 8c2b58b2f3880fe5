"""The linters as tests, so CI enforces them: ruff (style, imports, likely bugs) and mypy
(strict for both packages: every def typed, bodies checked; pyproject.toml [tool.mypy]).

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


def test_mypy_is_strict_and_clean_on_both_packages():
    import tomllib

    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["mypy"]
    assert config["disallow_untyped_defs"] and config["check_untyped_defs"]
    assert set(config["files"]) == {"ta40_pin", "identification"}
    result = _run("mypy")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success: no issues found" in result.stdout


def test_ruff_is_clean():
    result = _run("ruff", "check", ".")
    assert result.returncode == 0, result.stdout + result.stderr
