"""One output policy for every command that writes (issue 19, item 1): no output is an input,
a file of the calibration directory read, a file of the package, a link, a device or a FIFO;
an existing file is replaced only with --force. Each refusal: exit 2, one line naming the
path, nothing changed.

The commands run in this process (:func:`identification.cli.main`): a refusal comes before
any work, so the matrix takes seconds."""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import pytest

from identification import outputs
from identification.cli import main
from identification.outputs import OutputLocationError, check_output_dir, check_output_file

from .test_cli import run

REPO = Path(__file__).resolve().parent.parent
BUNDLED_URDF = REPO / "urdf" / "ta40.urdf"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A calibration directory (demo), and the inputs every command reads."""
    work = tmp_path_factory.mktemp("policy")
    code, _, err = run("demo", "--out", work / "demo", "--poses", "40", "--heldout", "5")
    assert code == 0, err
    (work / "poses.csv").write_text("q1,q2,q3,q4,q5,q6\n0.1,0.2,0.3,0.1,0.2,0.3\n")
    (work / "targets.csv").write_text("x,y,z\n1000,100,500\n")
    shutil.copy(BUNDLED_URDF, work / "robot.urdf")
    return work


CAL = "demo/calibration"
COMMANDS = {  # command: (argv before --out, relative to the work directory; kind of output)
    "predict": (("predict", CAL, "poses.csv"), "file"),
    "compensate": (("compensate", f"{CAL}/calibrated.urdf", "targets.csv"), "file"),
    "export-dh": (("export-dh", CAL, "--configurations", "10"), "file"),
    "plan": (("plan", "--poses", "30", "--candidates", "300", "--urdf", "robot.urdf"), "file"),
    "view": (("view", CAL, "--no-serve"), "file"),
    "make-urdf": (("make-urdf",), "file"),
    "calibrate": (("calibrate", "demo/data/calibration.csv"), "dir"),
    "simulate": (("simulate", "--urdf", "robot.urdf", "--poses", "30", "--heldout", "5"), "dir"),
    "demo": (("demo", "--urdf", "robot.urdf", "--poses", "40", "--heldout", "5"), "dir"),
    "export-ros": (("export-ros", CAL), "dir"),
}
INPUT = {"predict": "poses.csv", "compensate": "targets.csv", "export-dh": f"{CAL}/report.json",
         "plan": "robot.urdf", "view": f"{CAL}/report.json", "calibrate": "demo/data/calibration.csv",
         "simulate": "robot.urdf", "demo": "robot.urdf", "export-ros": f"{CAL}/report.json"}
"""A file each command reads (make-urdf reads none)."""
IN_CALIBRATION = {"predict": f"{CAL}/nominal.urdf", "compensate": f"{CAL}/model.json",
                  "export-dh": f"{CAL}/report.json", "view": f"{CAL}/calibrated.urdf"}
"""A file of the calibration directory each command reads, that it does not name."""


def _snapshot(*roots: Path) -> dict[str, tuple]:
    """Every entry under ``roots``: its type, inode, mtime and (a regular file) its bytes."""
    seen = {}
    for root in roots:
        for path in [root, *root.rglob("*")] if root.is_dir() and not root.is_symlink() else [root]:
            if not (path.exists() or path.is_symlink()):
                continue
            info = path.lstat()
            body = path.read_bytes() if stat.S_ISREG(info.st_mode) else None
            seen[str(path)] = (stat.S_IFMT(info.st_mode), info.st_ino, info.st_mtime_ns, body)
    return seen


def _run(capsys, argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


@pytest.fixture(autouse=True)
def _in_work(work, monkeypatch):
    monkeypatch.chdir(work)  # the commands' own paths are relative to the work directory


def _assert_refused(capsys, work, command, out, force=False, watch=None):
    """``command --out out`` exits 2 with one line naming ``out``, and changes nothing under the
    work directory and ``watch`` (default: the directory of ``out``)."""
    argv = [*COMMANDS[command][0], "--out", out, *(["--force"] if force else [])]
    roots = (work, *([out.parent] if watch is None else watch))
    before = _snapshot(*roots)
    code, err = _run(capsys, argv)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and str(out) in err and "Traceback" not in err, err
    assert _snapshot(*roots) == before


WRITERS = sorted(COMMANDS)
FILE_WRITERS = sorted(c for c in COMMANDS if COMMANDS[c][1] == "file")


@pytest.mark.parametrize("command", sorted(INPUT))
def test_no_command_writes_over_a_file_it_reads(capsys, work, command):
    _assert_refused(capsys, work, command, work / INPUT[command])


@pytest.mark.parametrize("command", sorted(IN_CALIBRATION))
def test_no_command_writes_into_the_calibration_directory_it_reads(capsys, work, command):
    """predict cal poses.csv --out cal/nominal.urdf, compensate ... --out cal/model.json, export-dh cal
    --out cal/report.json broke the calibration they read."""
    _assert_refused(capsys, work, command, work / IN_CALIBRATION[command])


@pytest.mark.parametrize("command", WRITERS)
def test_no_command_writes_over_a_file_of_the_package(capsys, work, command):
    """plan --poses 10 --out urdf/ta40.urdf broke every default command afterwards. make-urdf's
    own file is the bundled URDF: a file of the package it does not own stands for it."""
    target = REPO / "identification" / "py.typed" if command == "make-urdf" else BUNDLED_URDF
    kept = target.read_bytes()
    try:
        _assert_refused(capsys, work, command, target, watch=(target,))
    finally:
        if target.read_bytes() != kept:  # the test failed: put the package's file back
            target.write_bytes(kept)


@pytest.mark.parametrize("command", WRITERS)
def test_no_command_replaces_a_fifo_with_a_file(capsys, work, tmp_path, command):
    """As root, the rename replaced /dev/null with a regular file; a FIFO stands for it here."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    _assert_refused(capsys, work, command, fifo, force=True)
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


@pytest.mark.parametrize("check", [check_output_file, check_output_dir])
def test_dev_null_is_refused_as_an_output(check):
    """Only checked, never written: a failure here must not replace the machine's /dev/null."""
    with pytest.raises(OutputLocationError, match="/dev/null is a character device"):
        check("/dev/null")


@pytest.mark.parametrize("command", WRITERS)
def test_no_command_replaces_a_symbolic_link_even_with_force(capsys, work, tmp_path, command):
    (tmp_path / "precious.txt").write_text("precious")
    (tmp_path / "link").symlink_to(tmp_path / "precious.txt")
    _assert_refused(capsys, work, command, tmp_path / "link", force=True)


@pytest.mark.parametrize("command", WRITERS)
def test_an_existing_file_is_replaced_only_with_force(capsys, work, tmp_path, command):
    """plan --out precious.txt replaced it without a word. A directory output never replaces a
    regular file, --force or not."""
    precious = tmp_path / "precious.txt"
    precious.write_text("precious")
    _assert_refused(capsys, work, command, precious)
    if COMMANDS[command][1] == "dir":
        _assert_refused(capsys, work, command, precious, force=True)
        return
    code, err = _run(capsys, [*COMMANDS[command][0], "--out", precious, "--force"])
    assert code == 0, err
    assert precious.read_text() != "precious" and stat.S_ISREG(precious.lstat().st_mode)


def test_every_one_file_output_command_has_force():
    """A new command that writes one file gets the policy's --force too (the parser says)."""
    from identification.cli import _parser

    sub = next(a for a in _parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():
        options = {o for a in parser._actions for o in a.option_strings}
        if "--out" in options:
            assert "--force" in options, name
    # import-bag and detect need a bag, images: tests/test_bags.py and test_images.py hold them to it
    assert set(FILE_WRITERS) | {"calibrate", "simulate", "demo", "export-ros", "import-bag", "detect"} == {
        n for n, p in sub.choices.items() if "--out" in {o for a in p._actions for o in a.option_strings}}


def test_commands_write_files_only_through_the_output_policy():
    """No command module writes a file past :func:`identification.outputs.write_output_file`."""
    sources = sorted((REPO / "identification" / "cli").glob("*.py"))
    assert len(sources) > 17  # a module per command
    for source in sources:
        text = source.read_text()
        for writer in ("write_text_atomic", "write_text(", "write_bytes(", '"w"'):
            assert writer not in text, f"{source.name} writes with {writer}"


def test_the_package_directories_are_where_the_bundled_files_are():
    import ta40_pin

    roots = outputs.bundled_directories()
    assert BUNDLED_URDF.parent.resolve() in roots
    assert Path(ta40_pin.__file__).resolve().parent in roots
