"""Bad and degenerate data through the command line: exit 2, one line, nothing written."""

from __future__ import annotations

import errno
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from identification.data import MeasurementSet, format_measurements, write_measurements
from identification.determinability import Determinability
from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate
from ta40_pin import load_ta40

from .test_cli import run


@pytest.fixture(scope="module")
def experiment():
    return simulate(ErrorModel(load_ta40()), n_poses=80, n_heldout=1, noise_mm=0.05, seed=8)


def _write(tmp_path, q, p, name="data.csv"):
    path = tmp_path / name
    write_measurements(path, MeasurementSet(np.asarray(q), np.asarray(p)))
    return path


def _refused(tmp_path, data, *flags):
    code, out, err = run("calibrate", data, "--out", tmp_path / "out", *flags)
    assert code == 2, (out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    return err


def test_angles_in_degrees_are_refused_with_the_flag_that_fixes_them(tmp_path, experiment):
    q, p = experiment.calibration.q_rad, experiment.calibration.positions_mm
    err = _refused(tmp_path, _write(tmp_path, np.degrees(q), p))
    assert "data.csv" in err and "read as degrees" in err and "--angle-unit deg" in err
    code, _, err = run("calibrate", tmp_path / "data.csv", "--angle-unit", "deg", "--out", tmp_path / "ok")
    assert code == 0, err


def test_positions_in_metres_are_refused_with_the_flag_that_fixes_them(tmp_path, experiment):
    q, p = experiment.calibration.q_rad, experiment.calibration.positions_mm
    err = _refused(tmp_path, _write(tmp_path, q, p / 1000.0))
    assert "look like metres" in err and "--length-unit m" in err
    code, _, err = run("calibrate", tmp_path / "data.csv", "--length-unit", "m", "--out", tmp_path / "ok")
    assert code == 0, err


def test_joint_values_beyond_the_limits_warn_or_are_refused_with_strict(tmp_path, experiment):
    q = experiment.calibration.q_rad.copy()
    q[4, 1] = 2.5  # joint 2 limit is +-120 deg = 2.09 rad
    data = _write(tmp_path, q, experiment.calibration.positions_mm)
    code, out, err = run("calibrate", data, "--out", tmp_path / "ok")
    assert code == 0, err
    assert "warning:" in err and "outside the robot's limits" in err and "data row 5" in err
    report = json.loads((tmp_path / "ok" / "report.json").read_text())
    assert any("limits" in w for w in report["warnings"])
    code, _, err = run("calibrate", data, "--strict", "--out", tmp_path / "strict")
    assert code == 2 and "data row 5, column q2" in err and not (tmp_path / "strict").exists()


def test_duplicated_rows_warn(tmp_path, experiment):
    q = np.vstack([experiment.calibration.q_rad, experiment.calibration.q_rad[:3]])
    p = np.vstack([experiment.calibration.positions_mm, experiment.calibration.positions_mm[:3]])
    code, _, err = run("calibrate", _write(tmp_path, q, p), "--out", tmp_path / "ok")
    assert code == 0 and "3 duplicated rows" in err


def test_equal_rows_are_found_as_np_unique_finds_them():
    """The duplicate check's groups of equal rows (a stable sort, not np.unique over rows as
    records): each group's first row and size, as np.unique gives them; 0.0 equals -0.0."""
    from identification.checks import _equal_rows

    rng = np.random.default_rng(2)
    rows = np.round(rng.normal(size=(3000, 4)), 1)  # many equal rows, in any order
    rows[::7, 2] = -0.0
    rows[3::7, 2] = 0.0
    first, counts = _equal_rows(rows)
    _, expected_first, expected_counts = np.unique(rows, axis=0, return_index=True, return_counts=True)
    assert sorted(zip(first.tolist(), counts.tolist())) == sorted(zip(expected_first.tolist(),
                                                                     expected_counts.tolist()))
    assert (counts > 1).any() and (counts == 1).any()
    assert [a.tolist() for a in _equal_rows(np.zeros((0, 4)))] == [[], []]
    distinct = rng.normal(size=(2000, 6))  # first numbers nearly all alone: few candidates
    distinct[9::9] = distinct[np.arange(9, 2000, 9) // 3]  # every ninth row a copy of an earlier one
    first, counts = _equal_rows(distinct)
    _, expected_first, expected_counts = np.unique(distinct, axis=0, return_index=True, return_counts=True)
    assert sorted(zip(first.tolist(), counts.tolist())) == sorted(zip(expected_first.tolist(),
                                                                     expected_counts.tolist()))
    assert (counts > 1).sum() > 100
    signed = np.array([[0.0, 1.0], [-0.0, 1.0], [1.0, -0.0], [1.0, 0.0], [2.0, 0.0]])
    assert sorted(zip(*(a.tolist() for a in _equal_rows(signed)))) == [(0, 2), (2, 2), (4, 1)]


def test_a_joint_that_never_moved_keeps_its_parameters_at_nominal_and_says_which_joint(tmp_path, experiment):
    q = experiment.calibration.q_rad.copy()
    q[:, 5] = 0.3
    data = _write(tmp_path, q, experiment.calibration.positions_mm)
    code, out, err = run("calibrate", data, "--out", tmp_path / "fixed")
    assert code == 0, err
    assert "frame6.trans_x, frame6.trans_y" in err and "joint 'joint6' (q6) moves by only 0 rad" in err
    report = json.loads((tmp_path / "fixed" / "report.json").read_text())
    assert report["fixed_parameters"] == ["frame6.trans_x", "frame6.trans_y"]
    assert [u["cause"] for u in report["undetermined"]] == ["joint", "joint"]
    assert "frame6.trans_x" not in report["identifiable_parameters"]
    err = _refused(tmp_path, data, "--strict")
    assert "cannot determine frame6.trans_x, frame6.trans_y" in err and "drop --strict" in err


def test_same_inputs_give_byte_identical_outputs(tmp_path):
    for name in ("a", "b"):
        assert run("simulate", "--out", tmp_path / f"sim_{name}", "--seed", "5", "--poses", "50")[0] == 0
    for f in ("calibration.csv", "heldout.csv", "truth.json"):
        assert (tmp_path / "sim_a" / f).read_bytes() == (tmp_path / "sim_b" / f).read_bytes()
    data = tmp_path / "sim_a" / "calibration.csv"
    for name in ("a", "b"):
        assert run("calibrate", data, "--out", tmp_path / f"cal_{name}")[0] == 0
    for f in ("calibrated.urdf", "report.json", "poses.csv", "nominal.urdf"):
        assert (tmp_path / "cal_a" / f).read_bytes() == (tmp_path / "cal_b" / f).read_bytes()


def wait_for_line(stream, text: str, timeout_s: float = 120.0) -> str | None:
    """The first line read from ``stream`` that holds ``text``, waiting at most ``timeout_s``;
    None if the stream ends first (the command finished)."""
    deadline = time.monotonic() + timeout_s
    while True:
        ready, _, _ = select.select([stream], [], [], max(0.0, deadline - time.monotonic()))
        assert ready, f"no line with {text!r} within {timeout_s} s"
        line = stream.readline()
        if not line:
            return None
        if text in line:
            return line


INTERRUPTS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def _as_at_a_terminal() -> None:
    """In the child before exec: the interrupting signals at their defaults, as a command
    typed at a terminal has them. The suite itself may run as a background job of a script,
    which ignores SIGINT, and a child inherits an ignored signal (it would run on regardless)."""
    for sig in INTERRUPTS:
        signal.signal(sig, signal.SIG_DFL)


def _under_nohup() -> None:
    _as_at_a_terminal()
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


def _calibrate_from(data, out, preexec=_as_at_a_terminal, **env):
    return subprocess.Popen(
        [sys.executable, "-m", "identification.cli", "calibrate", str(data), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **env},
        preexec_fn=preexec,
    )


def _stop(proc) -> None:
    """Kill ``proc`` if it still runs (a test that failed half-way)."""
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def _open_writer(fifo, proc, timeout_s: float = 120.0) -> int:
    """The write end of ``fifo``, opened once ``proc`` has opened it to read (a FIFO cannot
    be opened to write without a reader: ENXIO until then)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        except OSError as err:
            if err.errno != errno.ENXIO:
                raise
            assert proc.poll() is None, f"the command ended before reading its input: {proc.communicate()}"
            assert time.monotonic() < deadline, f"the command did not open {fifo} within {timeout_s} s"
            time.sleep(0.01)
            continue
        os.set_blocking(fd, True)
        return fd


@pytest.mark.parametrize("sig", INTERRUPTS)
def test_an_interrupted_calibration_leaves_no_directory(tmp_path, sig):
    """Interrupted while a stage of the fit is under way (after the first progress line, which
    a run prints once it has taken 2 s: the data are read, a stage is under way). A machine
    fast enough to finish 50,000 poses before the signal arrives gets 8 times as many."""
    data = tmp_path / "big.csv"
    for n_poses in (50_000, 400_000):
        ex = simulate(ErrorModel(load_ta40()), n_poses=n_poses, n_heldout=1, noise_mm=0.05, seed=1)
        write_measurements(data, ex.calibration)
        proc = _calibrate_from(data, tmp_path / "out", TA40_CALIB_PROGRESS="1")  # stderr is a pipe: ask
        try:
            first = wait_for_line(proc.stderr, "ta40-calib calibrate: [")
            if first is not None:
                os.kill(proc.pid, sig)
            _, err = proc.communicate(timeout=60)
        finally:
            _stop(proc)
        if first is not None and proc.returncode != 0:
            break
        shutil.rmtree(tmp_path / "out")  # it finished before the signal: nothing was interrupted
    err = f"{first}{err}"
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv"]


def _stream(writer: int, proc, rows: bytes, seconds: float) -> None:
    """Write ``rows`` again and again, every 50 ms, while ``proc`` runs, for ``seconds`` at most."""
    deadline = time.monotonic() + seconds
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            os.write(writer, rows)
        except BrokenPipeError:  # the command has closed its input
            return
        time.sleep(0.05)


@pytest.fixture(scope="module")
def csv_rows(experiment):
    """The lines of the experiment's measurement file: header first."""
    data = experiment.calibration
    return format_measurements(data.q_rad, data.positions_mm).splitlines(keepends=True)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes are POSIX")
@pytest.mark.parametrize("sig", INTERRUPTS)
def test_a_calibration_interrupted_while_reading_its_input_leaves_nothing(tmp_path, sig, csv_rows):
    """The input is a named pipe this test holds open, never closed while the command
    runs: it cannot get past reading it (no end of file), so the signal provably arrives
    in the middle of its work, however slow or loaded the machine. The writer streams
    rows before the signal and goes on after it, as a slow producer would: the signal
    must not wait for the end of the input (it did: Python's read of a whole pipe stays
    in C while data keep coming, and runs the handler only at the end)."""
    fifo = tmp_path / "big.csv"
    os.mkfifo(fifo)
    proc = _calibrate_from(fifo, tmp_path / "out")
    half = len(csv_rows) // 2
    try:
        writer = _open_writer(fifo, proc)
        try:
            os.write(writer, "".join(csv_rows[:half]).encode())
            rows = "".join(csv_rows[1:]).encode()
            _stream(writer, proc, rows, seconds=1.0)
            assert proc.poll() is None
            os.kill(proc.pid, sig)
            _stream(writer, proc, rows, seconds=10.0)
            _, err = proc.communicate(timeout=60)  # a run that did not stop fails here
        finally:
            os.close(writer)
    finally:
        _stop(proc)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip() == "ta40-calib calibrate: interrupted; nothing was written"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes are POSIX")
def test_a_measurement_file_read_from_a_named_pipe_is_the_file(tmp_path, csv_rows):
    """The chunked read of a stream gives what the file gives, whatever the writer's chunks."""
    import threading

    from identification.data import read_measurements

    (tmp_path / "file.csv").write_text("".join(csv_rows))
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)

    def write() -> None:
        with open(fifo, "wb", buffering=0) as f:
            text = "".join(csv_rows).encode()
            for start in range(0, len(text), 1000):
                f.write(text[start: start + 1000])

    writer = threading.Thread(target=write)
    writer.start()
    streamed = read_measurements(fifo, 6)
    writer.join()
    read = read_measurements(tmp_path / "file.csv", 6)
    np.testing.assert_array_equal(streamed.q_rad, read.q_rad)
    np.testing.assert_array_equal(streamed.positions_mm, read.positions_mm)
    assert streamed.lines == read.lines and len(read) == len(csv_rows) - 1


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes are POSIX")
def test_a_calibration_started_under_nohup_survives_the_terminal_closing(tmp_path, csv_rows):
    """SIGHUP ignored at the start (nohup) stays ignored: the run reads the rest of its
    input after the hang-up and writes its output."""
    fifo = tmp_path / "data.csv"
    os.mkfifo(fifo)
    proc = _calibrate_from(fifo, tmp_path / "out", preexec=_under_nohup)
    try:
        writer = _open_writer(fifo, proc)
        try:
            half = len(csv_rows) // 2
            os.write(writer, "".join(csv_rows[:half]).encode())
            os.kill(proc.pid, signal.SIGHUP)
            os.write(writer, "".join(csv_rows[half:]).encode())
        finally:
            os.close(writer)
        _, err = proc.communicate(timeout=120)
    finally:
        _stop(proc)
    assert proc.returncode == 0, err
    assert (tmp_path / "out" / "report.json").is_file()


def test_a_solver_that_does_not_converge_names_the_file_and_the_likely_cause(tmp_path, experiment):
    from identification.estimation import calibrate
    from identification.record import write_calibration
    from identification.workflow import Calibration
    from ta40_pin import CalibrationError

    em = ErrorModel(load_ta40())
    data = experiment.calibration
    stopped = calibrate(em, data.q_rad, data.positions_mm, max_evaluations=2)
    assert not stopped.converged
    with pytest.raises(CalibrationError, match=r"^<simulated calibration>: the solver did not converge "
                       r".*last RMS residual .* mm; .*Nothing was written"):
        write_calibration(tmp_path / "out", em.robot, Calibration(stopped, data))
    assert list(tmp_path.iterdir()) == []


def test_a_joint_with_too_small_a_range_warns_and_names_the_weak_parameters(tmp_path, experiment):
    """Joint 6 moving by +-3 mrad: identifiable in exact arithmetic, poorly in practice."""
    em = ErrorModel(load_ta40())
    q = experiment.calibration.q_rad.copy()
    q[:, 5] = 0.3 + np.random.default_rng(0).uniform(-0.003, 0.003, len(q))
    p = experiment.instrument.apply(em.positions_mm(experiment.true_x, q))
    p += np.random.default_rng(1).normal(0, 0.05, p.shape)
    code, _, err = run("calibrate", _write(tmp_path, q, p), "--out", tmp_path / "ok")
    assert code == 0, err
    assert "determine some parameters poorly" in err and "frame6.trans_" in err


def test_non_convergence_on_another_robots_data_points_to_the_urdf(tmp_path, experiment):
    """TA-40 rows fitted as a UR5 for two evaluations: residuals far beyond any arm error."""
    from identification.estimation import calibrate
    from identification.record import write_calibration
    from identification.workflow import Calibration
    from ta40_pin import CalibrationError
    from ta40_pin.robots import load_robot_by_name

    ur5 = ErrorModel(load_robot_by_name("ur5"))
    data = experiment.calibration
    stopped = calibrate(ur5, data.q_rad, data.positions_mm, max_evaluations=2)
    with pytest.raises(CalibrationError, match=r"another robot \(pass its URDF with --urdf\)"):
        write_calibration(tmp_path / "out", ur5.robot, Calibration(stopped, data))


# --------------------------------------------------------------------------- output locations
# Checked before anything is read or fitted: each case gives a data file that does not exist,
# so an error about the output (not about the data) shows the order.


def _listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _one_line_refusal(root, *args, cwd=None):
    """Exit 2, one line on stderr, no traceback, and nothing under ``root`` changed."""
    before = _listing(root)
    code, out, err = run(*args, cwd=cwd)
    assert code == 2, (out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert _listing(root) == before
    return err


@pytest.fixture
def simulated(tmp_path):
    """A previous simulate output, s/, the input of the calibrations below."""
    assert run("simulate", "--out", tmp_path / "s", "--poses", "40", "--heldout", "5")[0] == 0
    return tmp_path / "s"


def test_force_never_replaces_the_directory_that_holds_the_input(tmp_path, simulated):
    err = _one_line_refusal(tmp_path, "calibrate", simulated / "calibration.csv", "--out", simulated,
                            "--force")
    assert "calibration.csv, an input of this command: it is never replaced" in err
    err = _one_line_refusal(tmp_path, "calibrate", "s/calibration.csv", "--out", ".", "--force",
                            cwd=tmp_path)
    assert "current directory" in err


def test_force_never_replaces_a_file_or_a_directory_of_other_files(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    err = _one_line_refusal(tmp_path, "calibrate", tmp_path / "none.csv", "--out", tmp_path / "notes.txt",
                            "--force")
    assert "notes.txt is a file, not a directory: it is never replaced" in err
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("years of work")
    for command in (("calibrate", tmp_path / "none.csv"), ("simulate",)):
        err = _one_line_refusal(tmp_path, *command, "--out", tmp_path / "mine", "--force")
        assert "holds files ta40-calib did not write (thesis.tex)" in err


@pytest.mark.parametrize("command", [
    ("calibrate", "none.csv", "--out", "notes.txt/out"),
    ("simulate", "--out", "notes.txt/out"),
    ("demo", "--out", "notes.txt/out"),
    ("view", "cal", "--out", "notes.txt/scene.html"),
    ("make-urdf", "--out", "notes.txt/ta40.urdf"),
], ids=lambda c: c[0])
def test_every_command_refuses_an_output_under_a_regular_file_before_any_work(tmp_path, command):
    (tmp_path / "notes.txt").write_text("mine")
    err = _one_line_refusal(tmp_path, *command, cwd=tmp_path)
    assert "notes.txt is a file, not a directory" in err


def test_an_existing_output_is_refused_before_the_data_are_read(tmp_path, simulated):
    err = _one_line_refusal(tmp_path, "calibrate", tmp_path / "none.csv", "--out", simulated)
    assert "already exists" in err and "--force" in err and "none.csv" not in err
    err = _one_line_refusal(tmp_path, "simulate", "--out", simulated)
    assert "already exists" in err
    shutil.copytree(simulated, tmp_path / "d" / "data")  # a previous demo's data
    err = _one_line_refusal(tmp_path, "demo", "--out", tmp_path / "d")
    assert "data already exists" in err
    (tmp_path / "cal" / "report").mkdir(parents=True)
    (tmp_path / "cal" / "report" / "todo.txt").write_text("mine")
    err = _one_line_refusal(tmp_path, "report", tmp_path / "cal", "--force")
    assert "holds files ta40-calib did not write (todo.txt)" in err


def test_view_never_writes_its_html_over_an_input_or_a_directory(tmp_path):
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "report.json").write_text("{}")
    err = _one_line_refusal(tmp_path, "view", tmp_path / "cal", "--out", tmp_path / "cal" / "report.json")
    assert "is an input of this command" in err
    err = _one_line_refusal(tmp_path, "view", tmp_path / "cal", "--out", tmp_path)
    assert "is a directory" in err


AS_NOBODY = """
import importlib, locale, os, pkgutil, sys, warnings
import identification
with warnings.catch_warnings():  # every module, read while the interpreter's files can still be read
    warnings.simplefilter("ignore")
    for module in pkgutil.walk_packages(identification.__path__, "identification."):
        if not module.name.endswith(".__main__"):  # cli/__main__ would run the command, as root
            importlib.import_module(module.name)
from identification.cli import main
os.setgroups([])
os.setgid(65534)
os.setuid(65534)
sys.exit(main(sys.argv[1:]))
"""
"""The command line run as ``nobody`` (uid and gid 65534) after its modules are loaded: root
writes into read-only directories, and the interpreter (under /root) is not nobody's to read."""


def test_an_output_in_a_read_only_directory_is_refused_before_any_work(tmp_path):
    """As a user (and, under root as in CI, as nobody): a read-only directory for --out is
    refused, naming it, before the data file (which does not exist) is read."""
    if os.geteuid() != 0:
        home = tmp_path
        command = [sys.executable, "-m", "identification.cli"]
    else:  # pytest's tmp_path is root's alone (0700): a directory nobody can enter
        home = Path(tempfile.mkdtemp(prefix="ta40-nobody-"))
        home.chmod(0o755)
        command = [sys.executable, "-c", AS_NOBODY]
    locked = home / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        before = _listing(home)
        proc = subprocess.run([*command, "calibrate", str(home / "none.csv"), "--out", str(locked / "out")],
                              capture_output=True, text=True, cwd=home, timeout=300)
        assert proc.returncode == 2, (proc.stdout, proc.stderr)
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "is not writable" in proc.stderr and str(locked) in proc.stderr
        assert _listing(home) == before
    finally:
        locked.chmod(0o755)
        if home != tmp_path:
            shutil.rmtree(home)


def test_an_output_where_nothing_can_be_written_is_refused_before_any_work(tmp_path):
    """/proc takes no new directories, even from root (whom access(2) lets through)."""
    if not os.path.isdir("/proc/self"):
        pytest.skip("no /proc")
    err = _one_line_refusal(tmp_path, "calibrate", tmp_path / "none.csv", "--out", "/proc/ta40-out")
    assert "cannot be created: cannot write in /proc" in err


def test_a_temporary_directory_left_by_a_killed_run_is_removed_by_the_next_run(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    stale = tmp_path / f".sim.tmp-{proc.pid}-x1y2z3"
    stale.mkdir()
    (stale / "calibration.csv").write_text("half a file")
    assert run("simulate", "--out", tmp_path / "sim", "--poses", "30", "--heldout", "2")[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]


# --------------------------------------------------------------------------- numbers on the command line


@pytest.mark.parametrize("args, expected", [
    (("simulate", "--poses", "-5"), "--poses: must be at least 1, got -5"),
    (("simulate", "--poses", "2.5"), "--poses: must be a whole number, got '2.5'"),
    (("simulate", "--heldout", "0"), "--heldout: must be at least 1"),
    (("simulate", "--noise-mm", "-1"), "--noise-mm: must be between 0 and 100 mm, got -1"),
    (("simulate", "--noise-mm", "nan"), "--noise-mm: must be between 0 and 100 mm"),
    (("simulate", "--noise-mm", "inf"), "--noise-mm: must be between 0 and 100 mm"),
    (("simulate", "--seed", "-1"), "--seed: must be at least 0"),
    (("demo", "--poses", "0"), "--poses: must be at least 1"),
    (("verify", "--configurations", "0"), "--configurations: must be at least 1"),
    (("verify", "--seed", "x"), "--seed: must be a whole number"),
    (("parameters", "--axis-tolerance-mm", "-1"), "--axis-tolerance-mm: must be a finite number >= 0"),
], ids=lambda a: " ".join(a) if isinstance(a, tuple) else "")
def test_numbers_out_of_range_are_refused_in_one_line(tmp_path, args, expected):
    command = (*args, "--out", tmp_path / "out") if args[0] in ("simulate", "demo") else args
    err = _one_line_refusal(tmp_path, *command)
    assert expected in err and f"see ta40-calib {args[0]} --help" in err


# --------------------------------------------------------------------------- validate, report


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("validate")
    assert run("simulate", "--out", root / "sim", "--poses", "40", "--heldout", "10")[0] == 0
    assert run("calibrate", root / "sim" / "calibration.csv", "--out", root / "cal")[0] == 0
    return root


@pytest.mark.parametrize("content, expected", [
    ('{"robot": {"tool_fr', "report.json, line 1: not valid JSON"),
    ("{}", "report.json: key 'schema' is missing"),
    ("[]", "report.json: must hold a JSON object"),
    ("null", "report.json: must hold a JSON object"),
    (None, "report.json: key 'robot.tool_frame' is missing"),
], ids=["truncated", "{}", "[]", "null", "no tool frame"])
def test_validate_beside_a_malformed_report_json_names_the_file_and_what_is_wrong(
        tmp_path, calibration_dir, content, expected):
    cal = tmp_path / "cal"
    shutil.copytree(calibration_dir / "cal", cal)
    if content is None:  # the real report without the one key validate needs
        report = json.loads((cal / "report.json").read_text())
        del report["robot"]["tool_frame"]
        content = json.dumps(report)
    (cal / "report.json").write_text(content)
    err = _one_line_refusal(tmp_path, "validate", cal / "calibrated.urdf",
                            calibration_dir / "sim" / "heldout.csv")
    assert str(cal / "report.json") in err and expected in err


def test_report_with_no_singular_values_draws_the_rest_and_says_so(tmp_path, calibration_dir):
    cal = tmp_path / "cal"
    shutil.copytree(calibration_dir / "cal", cal)
    report = json.loads((cal / "report.json").read_text())
    report["observability"]["singular_values"] = []
    (cal / "report.json").write_text(json.dumps(report))
    code, out, err = run("report", cal, "--accept-modified")  # edited by hand: accepted, with a warning
    assert code == 0, err
    page = (cal / "report" / "report.html").read_text(encoding="utf-8")
    assert "L = 0: no singular values" in page and "Estimates" in page
    assert all((cal / "report" / name).stat().st_size > 1000
               for name in ("estimates.svg", "errors_histogram.svg"))
    assert "no singular values" in (cal / "report" / "singular_values.svg").read_text(encoding="utf-8")


# --------------------------------------------------------------------------- odd but valid input


def test_a_urdf_path_with_xml_comment_and_markup_characters_gives_a_valid_calibrated_urdf(
        tmp_path, experiment):
    import xml.etree.ElementTree as ET

    import pinocchio as pin

    from ta40_pin.urdf_gen import TA40_URDF_PATH

    odd = tmp_path / "arm -- <v2> & co" / "ta40--copy-.urdf"
    odd.parent.mkdir()
    shutil.copyfile(TA40_URDF_PATH, odd)
    data = _write(tmp_path, experiment.calibration.q_rad, experiment.calibration.positions_mm)
    code, _, err = run("calibrate", data, "--urdf", odd, "--out", tmp_path / "out")
    assert code == 0, err
    text = (tmp_path / "out" / "calibrated.urdf").read_text()
    comment = text.splitlines()[1]
    assert comment.startswith("<!-- ") and comment.endswith(" -->") and "--" not in comment[4:-3]
    assert "arm - - <v2> & co" in comment
    assert ET.fromstring(text).find("link").get("name") == "instrument"
    assert pin.buildModelFromXML(text).nq == 6


# --------------------------------------------------------------------------- the CSV reader


def _valid_csv(experiment) -> str:
    from identification.data import format_measurements

    return format_measurements(experiment.calibration.q_rad, experiment.calibration.positions_mm)


@pytest.mark.parametrize("cell, expected", [
    ("1_9_3_4.8", "'1_9_3_4.8' is not a number"),  # float() reads 19348.0
    ("\u0661\u0669\u0663", "is not a number"),  # Arabic-Indic digits: float() reads 193
    ("\uff11\uff19\uff13", "is not a number"),  # fullwidth digits
    ("0x1f", "'0x1f' is not a number"),
    ("", "'' is not a number"),
    ("nan", "nan is not a finite number"),
    ("-Infinity", "-Infinity is not a finite number"),
    ("INF", "INF is not a finite number"),
], ids=["separators", "arabic-indic", "fullwidth", "hex", "empty", "nan", "-infinity", "INF"])
def test_a_cell_that_is_not_a_plain_ascii_decimal_is_refused_with_file_line_and_column(
        tmp_path, experiment, cell, expected):
    lines = _valid_csv(experiment).splitlines()
    cells = lines[3].split(",")  # data row 3, file line 4
    cells[6] = cell
    lines[3] = ",".join(cells)
    (tmp_path / "data.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    err = _refused(tmp_path, tmp_path / "data.csv")
    assert "data.csv, line 4, column x: " in err and expected in err and "data row 3" in err


def test_a_utf8_byte_order_mark_is_accepted(tmp_path, experiment):
    (tmp_path / "data.csv").write_bytes(b"\xef\xbb\xbf" + _valid_csv(experiment).encode())
    code, _, err = run("calibrate", tmp_path / "data.csv", "--out", tmp_path / "out")
    assert code == 0, err
    assert json.loads((tmp_path / "out" / "report.json").read_text())["data"]["n_rows"] == 80


@pytest.mark.parametrize("separator, decimal, expected", [
    (";", ",", "separated by semicolons (';'), not commas, and the numbers have decimal commas"),
    (";", ".", "separated by semicolons (';'), not commas: save it as comma-separated"),
    ("\t", ".", "separated by tabs ('\\t'), not commas"),
], ids=["excel-de", "semicolons", "tabs"])
def test_a_file_with_another_separator_or_decimal_commas_says_which(
        tmp_path, experiment, separator, decimal, expected):
    text = _valid_csv(experiment).replace(",", separator).replace(".", decimal)
    (tmp_path / "data.csv").write_text(text)
    err = _refused(tmp_path, tmp_path / "data.csv")
    assert "data.csv, line 1: " in err and expected in err


def test_rows_with_another_separator_or_a_file_in_another_encoding_say_so(tmp_path, experiment):
    lines = _valid_csv(experiment).splitlines()
    lines[5] = lines[5].replace(",", ";")
    (tmp_path / "data.csv").write_text("\n".join(lines) + "\n")
    err = _refused(tmp_path, tmp_path / "data.csv")
    assert "line 6: expected 9 cells, found 1 (data row 5) (separated by semicolons?" in err
    (tmp_path / "data.csv").write_text(_valid_csv(experiment), encoding="utf-16")
    err = _refused(tmp_path, tmp_path / "data.csv")
    assert "UTF-16 text: save it as CSV UTF-8" in err
    (tmp_path / "data.csv").write_bytes(b"# r\xe9glage\n" + _valid_csv(experiment).encode())
    err = _refused(tmp_path, tmp_path / "data.csv")
    assert "data.csv, line 1: byte 0xe9 is not UTF-8 text" in err


# --------------------------------------------------------------------------- robots


def test_a_mimic_joint_on_the_measured_chain_is_refused_with_both_joints_named(tmp_path, experiment):
    from ta40_pin.urdf_gen import TA40_URDF_PATH

    text = TA40_URDF_PATH.read_text()
    joint6 = text.index('<joint name="joint6"')
    coupled = text[:joint6] + text[joint6:].replace("<axis", '<mimic joint="joint5"/><axis', 1)
    (tmp_path / "coupled.urdf").write_text(coupled)
    data = _write(tmp_path, experiment.calibration.q_rad, experiment.calibration.positions_mm)
    err = _refused(tmp_path, data, "--urdf", tmp_path / "coupled.urdf")
    assert "coupled.urdf: joint 'joint6' is a mimic joint (it follows joint 'joint5')" in err
    assert "mimic joints are not supported" in err


def test_a_mimic_joint_off_the_measured_chain_changes_nothing():
    """The Panda's second finger mimics the first: measuring the hand, it plays no part."""
    from ta40_pin import URDFError
    from ta40_pin.robots import example_robots_dir, load_robot_by_name

    hand = load_robot_by_name("panda")
    assert "panda_finger_joint2" not in hand.chain_joint_names and len(hand.chain_joint_names) == 7
    with pytest.raises(URDFError, match=r"'panda_finger_joint2' is a mimic joint \(it follows joint "
                                        r"'panda_finger_joint1'\) on the chain to 'panda_rightfinger'"):
        hand.from_urdf(example_robots_dir() / "panda_description/urdf/panda.urdf", "panda_rightfinger")


# --------------------------------------------------------------------------- found by test_fuzz


def test_points_on_a_line_are_refused_naming_the_file(tmp_path, experiment):
    q = experiment.calibration.q_rad
    line = np.outer(np.linspace(0.0, 1500.0, len(q)), [1.0, 2.0, 2.0]) + [2000.0, 0.0, 500.0]
    err = _refused(tmp_path, _write(tmp_path, q, line))
    assert "data.csv: the measured points are (nearly) on a line" in err


def test_data_that_determine_no_parameter_are_refused_instead_of_crashing_the_solver(tmp_path, monkeypatch):
    """Nine poses whose points are off by 50 mm: every parameter is undetermined, which
    emptied the identifiable set and crashed the solver (an IndexError, exit 1)."""
    import identification.workflow as workflow
    from ta40_pin import CalibrationError

    em = ErrorModel(load_ta40())
    q = em.random_configurations(9, seed=2)
    p = em.positions_mm(np.zeros(em.n_parameters), q) + np.random.default_rng(2).normal(0, 50.0, (9, 3))
    err = _refused(tmp_path, _write(tmp_path, q, p))
    assert "data.csv: " in err and "internal error" not in err
    # the guard itself, whatever the checks before it refuse first
    experiment = simulate(em, n_poses=40, n_heldout=1, noise_mm=0.05, seed=3)
    everything = [workflow.Undetermined(name, "poses", "too few poses, say") for name in
                  workflow.analytical_elimination(em, "position").names]
    monkeypatch.setattr(workflow, "determinability", lambda *args: Determinability(tuple(everything), None))
    with pytest.raises(CalibrationError, match=r"^<simulated calibration>: these data determine none of "
                                               r"the 25 identifiable parameters \(too few poses, say\)$"):
        workflow.calibrate_measurements(em.robot, experiment.calibration, model="geometric")


def test_errors_carry_their_data_through_the_layers_that_name_the_file(experiment):
    """The errors a calibration raises keep their class and fields when the workflow adds
    the file's name (CalibrationError.at), instead of becoming a bare CalibrationError."""
    from identification.data import DataFileError, MeasurementSet
    from identification.estimation import RegistrationError
    from identification.workflow import calibrate_measurements

    robot = load_ta40()
    q = experiment.calibration.q_rad
    line = np.outer(np.linspace(0.0, 1500.0, len(q)), [1.0, 2.0, 2.0]) + [2000.0, 0.0, 500.0]
    with pytest.raises(RegistrationError) as caught:
        calibrate_measurements(robot, MeasurementSet(q, line, "line.csv"), model="geometric")
    assert (caught.value.source, caught.value.n_poses) == ("line.csv", len(q))
    assert str(caught.value).startswith("line.csv: the measured points are (nearly) on a line")

    five = MeasurementSet(q[:, :5], experiment.calibration.positions_mm, "five.csv")  # a six-joint arm
    with pytest.raises(DataFileError) as caught:
        calibrate_measurements(robot, five, model="geometric")
    assert caught.value.path == "five.csv" and str(caught.value).startswith("five.csv: 5 joint columns")

    with pytest.raises(DataFileError, match="a pose measurement needs orientations") as caught:
        calibrate_measurements(robot, experiment.calibration, measurement="pose", model="geometric")
    assert caught.value.path == experiment.calibration.source


def test_a_block_of_rows_keeps_its_file_lines_however_it_is_chosen(experiment):
    """subset by a slice (the blocks of poses) gives what the same rows as indices or a mask give."""
    data = experiment.calibration
    numbered = MeasurementSet(data.q_rad, data.positions_mm, "x.csv", tuple(range(3, 3 + 2 * len(data), 2)))
    for rows in (slice(5, 40), slice(None, None, 3), slice(-7, None)):
        index = np.arange(len(data))[rows]
        mask = np.zeros(len(data), bool)
        mask[index] = True
        by_slice, by_index, by_mask = numbered.subset(rows), numbered.subset(index), numbered.subset(mask)
        assert by_slice.lines == by_index.lines == by_mask.lines == tuple(3 + 2 * i for i in index)
        np.testing.assert_array_equal(by_slice.q_rad, by_index.q_rad)
    assert data.subset(slice(2, 9)).lines == data.subset(np.arange(2, 9)).lines
