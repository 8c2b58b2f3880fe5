"""Output directories: recognised before they are replaced, never replacing what is not ours,
checked before any work, and no temporaries left behind by killed runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from identification import outputs
from identification.outputs import (
    OUTPUT_KINDS,
    OutputExistsError,
    OutputLocationError,
    atomic_output_dir,
    check_output_dir,
    check_output_file,
    recognise_output,
    remove_stale_temporaries,
)
from identification.spelling import command_line_spelling
from ta40_pin.errors import CalibrationError

from .conftest import REPO
from .test_cli import run


def _calibration_dir(path, extra=()):
    """A directory shaped like calibrate's output (the files' content does not matter but
    report.json's keys)."""
    path.mkdir(parents=True)
    marker = {"robot": {}, "estimates": {}, "identifiable_parameters": []}
    (path / "report.json").write_text(json.dumps(marker))
    for name in ("calibrated.urdf", "nominal.urdf", *extra):
        (path / name).write_text("<robot/>")
    return path


def _write_into(out, **kwargs):
    with atomic_output_dir(out, **kwargs) as tmp:
        (tmp / "new.txt").write_text("new")


@pytest.fixture(scope="module")
def real_outputs(tmp_path_factory):
    """What the commands really write: demo (data/ and calibration/), then report."""
    demo = tmp_path_factory.mktemp("kinds") / "demo"
    code, _, err = run("demo", "--out", demo, "--poses", "40", "--heldout", "5")
    assert code == 0, err
    code, _, err = run("report", demo / "calibration")
    assert code == 0, err
    return demo


def test_every_kind_of_output_the_tool_writes_is_recognised(real_outputs):
    demo = real_outputs
    assert recognise_output(demo) is OUTPUT_KINDS["demo"]
    assert recognise_output(demo / "data") is OUTPUT_KINDS["simulate"]
    assert recognise_output(demo / "calibration") is OUTPUT_KINDS["calibrate"]  # with report/, scene.html
    assert (demo / "calibration" / "scene.html").is_file()
    assert recognise_output(demo / "calibration" / "report") is OUTPUT_KINDS["report"]


def test_the_report_kind_lists_the_files_the_report_writes():
    from identification.report import FIGURES, HISTORY_FIGURE, PAGE, SCENE

    kind = OUTPUT_KINDS["report"]
    written = {PAGE, SCENE, HISTORY_FIGURE, *FIGURES.values()}
    earlier = {name.replace(".svg", ".png") for name in (HISTORY_FIGURE, *FIGURES.values())}  # PNG figures
    assert {kind.marker, *kind.files} == written | earlier


def test_one_foreign_file_makes_a_directory_unrecognised(tmp_path):
    out = _calibration_dir(tmp_path / "out")
    assert recognise_output(out) is OUTPUT_KINDS["calibrate"]
    (out / "notes.txt").write_text("mine")
    assert recognise_output(out) is None
    (out / "notes.txt").unlink()
    (out / "report.json").write_text("{}")  # a report.json, but not ours
    assert recognise_output(out) is None


def test_force_replaces_a_previous_output_of_the_tool(tmp_path):
    out = _calibration_dir(tmp_path / "out", extra=["scene.html"])
    with pytest.raises(OutputExistsError, match=r"pass force=True to replace it"):
        _write_into(out)
    _write_into(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_message_names_force_as_its_caller_spells_it(tmp_path):
    """Python's keyword from the API, the flag on the command line (issue 20)."""
    out = _calibration_dir(tmp_path / "out")
    with pytest.raises(OutputExistsError) as from_python:
        check_output_dir(out)
    with command_line_spelling(), pytest.raises(OutputExistsError) as from_the_command_line:
        check_output_dir(out)
    assert str(from_python.value) == f"{out} already exists: choose another output path or pass " \
        "force=True to replace it"
    assert str(from_the_command_line.value) == f"{out} already exists: choose another --out or pass " \
        "--force to replace it"
    code, _, err = run("simulate", "--out", str(out), "--poses", "4")
    assert code == 2 and "pass --force to replace it" in err and "force=True" not in err


def test_force_never_replaces_a_directory_holding_other_files(tmp_path):
    out = _calibration_dir(tmp_path / "out", extra=["thesis.tex"])
    with pytest.raises(OutputLocationError, match=r"holds files ta40-calib did not write \(thesis.tex\)") \
            as caught:
        _write_into(out, force=True)
    assert caught.value.in_the_way == ("thesis.tex",)
    assert "force=True replaces only a previous output" in str(caught.value)
    assert (out / "thesis.tex").read_text() == "<robot/>"
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "a.csv").write_text("1")
    with pytest.raises(OutputLocationError, match=r"plain already exists and holds files .*\(a.csv\)"):
        check_output_dir(plain)  # and without --force the message does not suggest it
    assert isinstance(caught.value, CalibrationError)


def test_force_never_replaces_a_directory_holding_an_input(tmp_path):
    sim = tmp_path / "s"
    sim.mkdir()
    for name in ("calibration.csv", "heldout.csv"):
        (sim / name).write_text("q1,x,y,z\n")
    (sim / "truth.json").write_text(json.dumps({"true_errors": {}, "seed": 0, "noise_mm": 0.05}))
    assert recognise_output(sim) is OUTPUT_KINDS["simulate"]
    with pytest.raises(OutputLocationError, match=r"holds .*calibration.csv, an input of this command"):
        _write_into(sim, force=True, inputs=[sim / "calibration.csv"])
    with pytest.raises(OutputLocationError, match="an input"):  # the same file by another path
        _write_into(tmp_path / "s", force=True, inputs=[tmp_path / "s" / ".." / "s" / "heldout.csv"])
    assert sorted(p.name for p in sim.iterdir()) == ["calibration.csv", "heldout.csv", "truth.json"]
    _write_into(sim, force=True, inputs=["<memory>", tmp_path / "elsewhere.csv"])  # not inside: fine


def test_force_never_replaces_the_current_directory_a_file_or_a_link(tmp_path, monkeypatch):
    out = _calibration_dir(tmp_path / "out")
    monkeypatch.chdir(out)
    with pytest.raises(OutputLocationError, match="is the current directory"):
        check_output_dir(".", force=True)
    monkeypatch.chdir(out.parent)
    with pytest.raises(OutputLocationError, match="is a file, not a directory"):
        check_output_dir(out / "report.json", force=True)
    (tmp_path / "link").symlink_to(out)
    with pytest.raises(OutputLocationError, match="is a symbolic link"):
        check_output_dir(tmp_path / "link", force=True)
    assert recognise_output(out) is OUTPUT_KINDS["calibrate"]


def test_an_output_under_a_regular_file_or_in_a_read_only_directory_is_refused(tmp_path, monkeypatch):
    (tmp_path / "data.csv").write_text("x")
    with pytest.raises(OutputLocationError, match=r"data.csv is a file, not a directory"):
        check_output_dir(tmp_path / "data.csv" / "deeper" / "out")
    with pytest.raises(OutputLocationError, match=r"data.csv is a file, not a directory"):
        check_output_file(tmp_path / "data.csv" / "scene.html")

    def read_only(path, mode):  # what access(2) says in a read-only directory (root ignores modes)
        return False

    monkeypatch.setattr(outputs.os, "access", read_only)
    with pytest.raises(OutputLocationError, match=rf"{tmp_path} is not writable"):
        check_output_dir(tmp_path / "new" / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_a_one_file_output_is_never_a_directory_or_an_input(tmp_path):
    (tmp_path / "report.json").write_text("{}")
    with pytest.raises(OutputLocationError, match="is a directory"):
        check_output_file(tmp_path)
    with pytest.raises(OutputLocationError, match="is an input of this command"):
        check_output_file(tmp_path / "report.json", inputs=[tmp_path / "report.json"])
    (tmp_path / "scene.html").write_text("old")
    with pytest.raises(OutputExistsError, match="pass force=True"):  # replaced only with force (issue 19)
        check_output_file(tmp_path / "scene.html")
    assert check_output_file(tmp_path / "scene.html", force=True) == tmp_path / "scene.html"


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temporaries_of_killed_runs_are_removed_by_the_next_run(tmp_path):
    dead = tmp_path / f".out.tmp-{_dead_pid()}-abc123"
    dead_old = tmp_path / f".out.old-{_dead_pid()}-def456"
    running = tmp_path / f".out.tmp-{os.getppid()}-ghi789"  # a process that still runs
    other = tmp_path / f".other.tmp-{_dead_pid()}-jkl012"  # another target's
    for d in (dead, dead_old, running, other):
        d.mkdir()
        (d / "report.json").write_text("{}")
    _write_into(tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", running.name, other.name])
    assert remove_stale_temporaries(tmp_path / "other") == [other]


def test_the_temporary_directory_is_named_after_its_process(tmp_path):
    with atomic_output_dir(tmp_path / "out") as tmp:
        assert tmp.name.startswith(f".out.tmp-{os.getpid()}-")
    assert not tmp.exists()


def test_an_output_that_is_not_written_leaves_no_directory_made_for_it(tmp_path):
    """The parents an output needed are made for it and, should it fail (an error, an
    interrupt), taken away again; a parent that was there, or that something else has filled
    meanwhile, stays. Found by the signal test: an interrupted ``demo --out new/`` left new/."""
    from ta40_pin.files import write_text_atomic

    for failure in (KeyboardInterrupt, CalibrationError):
        with pytest.raises(failure), atomic_output_dir(tmp_path / "new" / "deeper" / "out") as tmp:
            (tmp / "report.json").write_text("{}")
            raise failure("stopped")
        assert list(tmp_path.iterdir()) == []
    with pytest.raises(TypeError):
        write_text_atomic(tmp_path / "new" / "deeper" / "a.txt", 3)  # type: ignore[arg-type]  # no text
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(KeyboardInterrupt), atomic_output_dir(tmp_path / "new" / "deeper" / "out"):
        (tmp_path / "new" / "theirs.txt").write_text("written meanwhile")
        raise KeyboardInterrupt
    assert [p.name for p in (tmp_path / "new").iterdir()] == ["theirs.txt"]
    with atomic_output_dir(tmp_path / "made" / "out") as tmp:
        (tmp / "report.json").write_text("{}")
    assert (tmp_path / "made" / "out" / "report.json").is_file()


def test_a_demo_stopped_before_its_calibration_is_written_leaves_no_data_either(tmp_path, monkeypatch):
    """demo writes data/ then calibration/ under --out: one output, so stopped in between (here
    by an interrupt in the calibration) it takes data/ away again, and --out if it made it."""
    from identification import workflow
    from identification.cli import main

    def interrupted(*args, **kwargs):
        assert (tmp_path / "out" / "data" / "calibration.csv").is_file()  # the simulation was written
        raise KeyboardInterrupt

    monkeypatch.setattr(workflow, "calibrate_measurements", interrupted)
    assert main(["demo", "--poses", "30", "--out", str(tmp_path / "out")]) == 130
    assert list(tmp_path.iterdir()) == []


def test_a_demo_force_stopped_before_its_calibration_is_written_keeps_the_previous_one(tmp_path, monkeypatch):
    """With --force over a previous demo, the old data/ is put back when the new run stops
    before its calibration is written: nothing written, nothing lost."""
    from identification import workflow
    from identification.cli import main

    out = tmp_path / "out"
    assert main(["demo", "--poses", "30", "--out", str(out), "--json"]) == 0
    before = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(workflow, "calibrate_measurements", interrupted)
    assert main(["demo", "--poses", "40", "--seed", "3", "--out", str(out), "--force"]) == 130
    assert {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before
    assert sorted(p.name for p in out.iterdir()) == ["calibration", "data"]


def test_a_second_interrupt_while_the_previous_data_is_put_back_waits_until_it_is_back(tmp_path, monkeypatch):
    """demo --force stopped before its calibration: while its new data/ is removed and the
    previous one put back, a second SIGTERM (sent here from inside that removal) is held until
    both are done: the previous output is whole (before, it was deleted with the new one)."""
    import shutil
    import signal

    from identification import workflow
    from identification.cli import main

    out = tmp_path / "out"
    assert main(["demo", "--poses", "30", "--out", str(out), "--json"]) == 0
    before = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    rmtree, sent = shutil.rmtree, []

    def second_interrupt(path, *args, **kwargs):
        if Path(path) == out / "data" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)
        return rmtree(path, *args, **kwargs)

    monkeypatch.setattr(workflow, "calibrate_measurements", interrupted)
    monkeypatch.setattr(shutil, "rmtree", second_interrupt)
    assert main(["demo", "--poses", "40", "--seed", "3", "--out", str(out), "--force"]) == 130
    after = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    assert sent and after == before and sorted(p.name for p in out.iterdir()) == ["calibration", "data"]


def test_an_interrupt_between_the_renames_of_a_replaced_output_waits_for_the_second(tmp_path, monkeypatch):
    """atomic_output_dir replaces an output by setting the old one aside and renaming the new one
    in: a SIGTERM between the two (sent here by the first) is delivered after the second, so
    the new output is in place (before, the old one was aside and the new one removed)."""
    import pathlib
    import signal

    out = _calibration_dir(tmp_path / "out")
    rename, sent = pathlib.Path.rename, []

    def interrupted_after(self, target):
        moved = rename(self, target)
        if not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)
        return moved

    monkeypatch.setattr(pathlib.Path, "rename", interrupted_after)
    with pytest.raises(KeyboardInterrupt):
        with atomic_output_dir(out, force=True) as tmp:
            (tmp / "new.txt").write_text("new")
    assert sent and sorted(p.name for p in out.iterdir()) == ["new.txt"]


def test_a_report_with_the_png_figures_of_before_is_still_a_report(tmp_path):
    """Reports were PNG figures before they were SVG: `report DIR --force` replaces one."""
    from identification.report import FIGURES, HISTORY_FIGURE, PAGE

    old = tmp_path / "report"
    old.mkdir()
    for name in (PAGE, *(n.replace(".svg", ".png") for n in (HISTORY_FIGURE, *FIGURES.values()))):
        (old / name).write_text("")
    assert recognise_output(old) is OUTPUT_KINDS["report"]


TERMINATED_IN_EXEC = """
import os, signal, sys
from identification.outputs import terminate_as_interrupt
try:
    with terminate_as_interrupt():
        exec("os.kill(os.getpid(), signal.SIGTERM)\\nfor _ in range(10 ** 7): pass")
except KeyboardInterrupt as err:
    print(type(err).__name__, err)
    sys.exit(130)
"""


def test_a_sigterm_inside_an_exec_of_a_string_still_ends_the_process_with_status_130(tmp_path):
    """A SIGTERM during a lazy import (dataclasses build their methods by ``exec`` of a string)
    was caught and answered ('interrupted; nothing was written'), and ``python -m
    identification.cli`` then ended by SIGINT (status -2): CPython 3.11 marks an exact
    KeyboardInterrupt leaving such an exec as an unhandled Ctrl-C, caught or not, and a module
    run by ``-m`` exits through that mark. The handler raises its own subclass, not marked."""
    (tmp_path / "terminated_in_exec.py").write_text(TERMINATED_IN_EXEC)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "terminated_in_exec"], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path, env=env)
    assert (proc.returncode, proc.stdout) == (130, "Terminated signal 15\n"), proc.stderr


SWALLOWED = """
import os, signal, sys, time
from identification.outputs import terminate_as_interrupt

def swallowing():  # as numpy.random's first import does with an exception raised in abc.register
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)
    except BaseException:
        pass

try:
    with terminate_as_interrupt():
        swallowing()
        started = time.monotonic()
        try:
            while time.monotonic() - started < 30:
                pass
        finally:  # a cleanup longer than the redelivery period runs to its end
            cleanup = time.monotonic()
            while time.monotonic() - cleanup < 1.5:
                pass
            print("cleaned up")
except KeyboardInterrupt as err:
    print(type(err).__name__, err, "within 10 s" if time.monotonic() - started < 10 else "late")
    sys.exit(130)
"""


def test_an_interrupt_that_some_code_swallowed_is_raised_again_and_not_during_its_cleanup(tmp_path):
    """CI: a 'demo' ignored its SIGTERM and ran to its end: numpy.random's first import (a
    compiled module) cleared the KeyboardInterrupt raised while it ran abc.register. Here a
    function swallows the interrupt; it is raised again within REDELIVER_S, and not once more
    during the 1.5 s cleanup that follows it (which prints its line)."""
    proc = subprocess.run([sys.executable, "-c", SWALLOWED], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    expected = "cleaned up\nTerminated signal 15 within 10 s\n"
    assert (proc.returncode, proc.stdout) == (130, expected), proc.stderr


NESTED_CLEANUP = """
import os, signal, time
from identification.outputs import _raise_again, terminate_as_interrupt
try:
    with terminate_as_interrupt():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        finally:  # a cleanup with its own except, as shutil.rmtree(ignore_errors=True) has
            try:
                raise OSError("busy")
            except OSError:
                _raise_again(signal.SIGALRM, None)  # the redelivery itself, whatever the timing
                begun = time.monotonic()
                while time.monotonic() - begun < 1.5:  # longer than the redelivery period
                    pass
            print("cleanup finished")
except KeyboardInterrupt as err:
    print(type(err).__name__, err)
"""


def test_an_interrupt_is_not_raised_again_inside_its_cleanups_own_except():
    """The cleanup has begun while a KeyboardInterrupt is the context of the exception being
    handled (a cleanup's ``except OSError``): it runs to its end, and the interrupt ends the run."""
    proc = subprocess.run([sys.executable, "-c", NESTED_CLEANUP], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout == "cleanup finished\nTerminated signal 15\n", proc.stderr


CALLERS_TIMER = """
import signal, sys, time
from pathlib import Path
from identification.outputs import atomic_output_dir
fired = []
def handler(s, f):
    fired.append(s)
signal.signal(signal.SIGALRM, handler)
signal.setitimer(signal.ITIMER_REAL, 60.0)  # the caller's own (a watchdog, pytest-timeout's signal method)
with atomic_output_dir(Path(sys.argv[1]) / "out") as tmp:
    (tmp / "a.txt").write_text("x")
left = signal.getitimer(signal.ITIMER_REAL)[0]
kept = signal.getsignal(signal.SIGALRM) is handler
signal.setitimer(signal.ITIMER_REAL, 0.05)
time.sleep(2)  # the alarm ends the wait's first part; the sleep resumes (PEP 475)
print(left > 0, kept, fired == [signal.SIGALRM])
"""


def test_a_write_without_an_interrupt_leaves_the_callers_timer_and_its_handler_alone(tmp_path):
    """SIGALRM is taken over only once an interrupt came (to raise it again): a library write
    keeps the caller's timer running, and its handler gets the alarm."""
    proc = subprocess.run([sys.executable, "-c", CALLERS_TIMER, str(tmp_path)], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout == "True True True\n", proc.stderr


ANSWERED = """
import os, signal, time
from identification.outputs import interrupt_answered, terminate_as_interrupt

with terminate_as_interrupt():
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    except KeyboardInterrupt:  # the end asked for, as view's Ctrl-C stops its server
        interrupt_answered()
    stopping = time.monotonic()
    while time.monotonic() - stopping < 1.5:  # longer than the redelivery period
        pass
    print("stopped")
"""


def test_an_interrupt_taken_as_the_end_asked_for_is_not_raised_again():
    """view stops its server on Ctrl-C and says 'stopped'; the interrupt is not raised again
    while the server stops (which may take longer than REDELIVER_S)."""
    proc = subprocess.run([sys.executable, "-c", ANSWERED], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert (proc.returncode, proc.stdout) == (0, "stopped\n"), proc.stderr
