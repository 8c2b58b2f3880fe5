"""The README is a front door and docs/ the manual: every relative link and anchor resolves,
the README stays short, every option a command prints in ``--help`` is named in
docs/cli.md, the README's Python example runs twice in a row, and (when mkdocs is installed)
the site builds with warnings as errors."""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO

README_MAX_LINES = 250
PAGES = [REPO / "README.md", REPO / "benchmarks" / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)


def _anchor(heading: str) -> str:
    """GitHub's (and mkdocs' toc) slug of a heading: lower case, punctuation dropped,
    spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = CODE.sub("", page.read_text(encoding="utf-8"))
    return {_anchor(line.lstrip("#")) for line in text.splitlines() if re.match(r"#{1,6} ", line)}


def _links(page: Path) -> list[str]:
    return LINK.findall(CODE.sub("", page.read_text(encoding="utf-8")))


def test_readme_is_at_most_250_lines():
    lines = (REPO / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines: the manual belongs in docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_and_anchor_resolves(page: Path):
    broken = []
    for target in _links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ... : not ours to check
            continue
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            broken.append(f"{target}: no file {resolved.relative_to(REPO)}")
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            broken.append(f"{target}: no heading #{anchor} in {resolved.relative_to(REPO)}")
    assert broken == [], f"{page.relative_to(REPO)}: broken links {broken}"


def test_docs_index_links_every_page():
    index = REPO / "docs" / "index.md"
    linked = {Path(target.partition("#")[0]).name for target in _links(index)}
    pages = {page.name for page in (REPO / "docs").glob("*.md")} - {"index.md"}
    assert pages - linked == set(), "docs/index.md is the map of docs/: every page is on it"


def _commands_and_options() -> dict[str, set[str]]:
    """Each command's long options, as its ``--help`` prints them (in process: the console
    script's ``main``)."""
    from identification.cli import main

    def help_text(argv: list[str]) -> str:
        out = io.StringIO()
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
            main([*argv, "--help"])
        return out.getvalue()

    top = help_text([])
    commands = re.findall(r"^ {4}([a-z][a-z0-9-]+)", top, re.M)
    assert len(commands) >= 17, top
    return {command: set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]+)", help_text([command]))) - {"--help"}
            for command in commands}


def test_every_command_and_option_is_in_docs_cli():
    cli = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    missing = [f"{command} {option}" for command, options in _commands_and_options().items()
               for option in sorted(options) if not re.search(re.escape(option) + r"(?![\w-])", cli)]
    missing += [command for command in _commands_and_options() if f"`{command}" not in cli
                and f"ta40-calib {command}" not in cli]
    assert missing == [], f"options in --help but not in docs/cli.md: {missing}"


def test_readme_keeps_the_two_quick_start_commands():
    """CI (.ci/run) runs the README's test command; the quick start is what a newcomer types."""
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert "bash scripts/setup.sh && .venv/bin/ta40-calib demo" in readme
    assert 'bash scripts/setup.sh && .venv/bin/python -m pytest -q -m "not slow"' in readme
    assert ".venv/bin/python -m pytest -q -m slow" in readme


def _readme_python() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(encoding="utf-8"), re.S)
    assert len(blocks) == 1, "the README has one Python example"
    return blocks[0]


def test_readme_example_is_at_most_15_lines():
    assert len(_readme_python().strip().splitlines()) <= 15


@pytest.mark.slow
def test_readme_example_runs_twice_in_a_row(tmp_path: Path):
    """A newcomer runs the example, then runs it again: the second run replaces its own
    outputs (``force=True``) instead of failing with OutputExistsError."""
    work = tmp_path / "clone"
    work.mkdir()
    (work / "data").symlink_to(REPO / "data")
    script = work / "example.py"
    script.write_text(_readme_python(), encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    for run in (1, 2):
        done = subprocess.run([sys.executable, str(script)], cwd=work, env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"run {run}: {done.stderr[-2000:]}"
    assert (work / "out" / "report.json").is_file()
    assert (work / "ur5-report" / "report.html").is_file()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mkdocs") is None and not (Path(sys.executable).parent / "mkdocs").exists(),
                    reason="mkdocs is not installed (pip install -e '.[docs]')")
def test_mkdocs_site_builds_with_warnings_as_errors(tmp_path: Path):
    mkdocs = Path(sys.executable).parent / "mkdocs"
    command = [str(mkdocs) if mkdocs.exists() else "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)]
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
