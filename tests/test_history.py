"""The calibration history: stored, listed, refused when not ours, and drift judged right.

Drift is checked against a known truth: a TA-40 twin calibrated twice from independent
measurements of the same true arm (no drift), and once after a known 0.3 mm change of the
true arm, whose tool-position change the test computes itself (scipy's Kabsch alignment,
not the library's)."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import multiprocessing
import os
import shutil
import sqlite3
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from identification import history
from identification.data import MeasurementSet
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot

NOISE_MM = 0.05
DRIFT_FRAME, DRIFT_MM = 3, 0.3
"""The drifted twin: frame 3's x translation error grows by 0.3 mm (a link stretched)."""


@functools.cache
def _truth():
    robot = load_robot()
    em = ErrorModel(robot)
    return robot, em, simulate(em, 80, 5, noise_mm=NOISE_MM, seed=3)


def _drifted_x(em: ErrorModel, x: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[em.layout.index(f"frame{DRIFT_FRAME}.trans_x")] += DRIFT_MM
    return out


def _measure(true_x: np.ndarray, seed: int) -> MeasurementSet:
    """A re-measure of the true arm ``true_x`` at new poses with new noise, same instrument."""
    _, em, experiment = _truth()
    q = simulate(em, 80, 5, seed=seed).calibration.q_rad
    points = experiment.instrument.apply(em.positions_mm(true_x, q))
    noise = np.random.default_rng([seed, 2]).normal(0.0, NOISE_MM, points.shape)
    return MeasurementSet(q, points + noise)


def _calibrated(directory: Path, data: MeasurementSet) -> Path:
    robot, _, _ = _truth()
    calibration = calibrate_measurements(robot, data, model="geometric")
    return CalibrationRecord.from_calibration(robot, calibration).write(directory)


@pytest.fixture(scope="module")
def calibrations(tmp_path_factory) -> dict[str, Path]:
    """first, again (same arm, new poses), drifted (the arm after the known change)."""
    _, em, experiment = _truth()
    work = tmp_path_factory.mktemp("history")
    return {"first": _calibrated(work / "first", experiment.calibration),
            "again": _calibrated(work / "again", _measure(experiment.true_x, seed=11)),
            "drifted": _calibrated(work / "drifted", _measure(_drifted_x(em, experiment.true_x), seed=12))}


def _true_change_rms_mm(q: np.ndarray) -> float:
    """The true arm's RMS tool change from the drift, after the best rigid alignment (scipy)."""
    _, em, experiment = _truth()
    a = em.positions_mm(experiment.true_x, q)
    b = em.positions_mm(_drifted_x(em, experiment.true_x), q)
    rotation, _ = Rotation.align_vectors(a - a.mean(axis=0), b - b.mean(axis=0))
    aligned = rotation.apply(b - b.mean(axis=0)) + a.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum((aligned - a) ** 2, axis=1))))


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_appended_calibrations_are_listed_oldest_first_with_their_numbers(tmp_path, calibrations):
    db = tmp_path / "h.db"
    data = tmp_path / "data.csv"
    data.write_text("q1\n")
    first = history.append(db, calibrations["first"], "ta40-1", data_file=data,
                           created="2026-01-01T00:00:00+00:00")
    second = history.append(db, calibrations["again"], "ta40-1")
    other = history.append(db, calibrations["first"], "ta40-2")
    listed = history.entries(db)
    assert [e.id for e in listed] == [first, second, other] == [1, 2, 3]
    assert [e.id for e in history.entries(db, "ta40-1")] == [1, 2]
    record = CalibrationRecord.read(calibrations["first"])
    entry = listed[0]
    assert (entry.robot, entry.created, entry.instrument, entry.model) == (
        "ta40-1", "2026-01-01T00:00:00+00:00", "point", "geometric")
    assert entry.poses == record.n_poses and entry.residual_rms_mm == record.residuals.rms_mm
    assert entry.data_sha256 == hashlib.sha256(b"q1\n").hexdigest() and listed[1].data_sha256 is None
    assert history.last_two(db, "ta40-1") == (1, 2)
    with pytest.raises(history.HistoryError, match="has 1 calibration"):
        history.last_two(db, "ta40-2")
    with pytest.raises(history.HistoryError, match="two robots"):
        history.diff(db, 1, 3, 0.1)
    with pytest.raises(history.HistoryError, match="no calibration 9"):
        history.diff(db, 1, 9, 0.1)


def test_a_re_measure_without_drift_is_within_tolerance_and_its_parameters_agree(tmp_path, calibrations):
    db = tmp_path / "h.db"
    a = history.append(db, calibrations["first"], "ta40")
    b = history.append(db, calibrations["again"], "ta40")
    drift = history.diff(db, a, b, tolerance_mm=0.15)
    # independent calibrations of one arm: the change is the two estimates' errors, whose RMS
    # is u (a slight overestimate); the chi-square of the common parameters is chi2(dof), its
    # p-value below 0.001 by chance once in a thousand
    assert drift.change_rms_mm < 2 * drift.uncertainty_mm
    assert drift.p_value > 1e-3
    assert drift.dof == len(drift.parameters) - 6 > 0  # six rigid motions: the registrations take them up
    assert drift.verdict == "within tolerance"
    z = np.array([p.z for p in drift.parameters])
    assert np.nanmean(z**2) < 2.0  # E[z^2] = 1
    assert max(abs(p.b - p.a) for p in drift.parameters) > 0.1  # the raw values moved with the gauge
    assert history.diff(db, a, b, tolerance_mm=0.01).verdict == "cannot tell"  # u > the tolerance


def test_a_drift_of_0_3_mm_is_found_with_its_size_and_judged_drifted(tmp_path, calibrations):
    db = tmp_path / "h.db"
    a = history.append(db, calibrations["first"], "ta40")
    b = history.append(db, calibrations["drifted"], "ta40")
    drift = history.diff(db, a, b, tolerance_mm=0.15)
    record = CalibrationRecord.read(calibrations["first"])
    from identification.calibrated_model import CalibratedModel

    ranges = CalibratedModel.load(calibrations["first"]).calibrated_range
    assert ranges is not None and record.n_poses == 80
    q = np.random.default_rng(1).uniform(ranges.lower, ranges.upper, (2000, len(ranges.lower)))
    true = _true_change_rms_mm(q)
    assert 0.1 < true < 0.35
    assert abs(drift.change_rms_mm - true) < 3 * drift.uncertainty_mm
    assert drift.verdict == "drifted" and drift.p_value < 1e-6
    changed = max(drift.parameters, key=lambda p: abs(p.z))
    assert changed.name.startswith(f"frame{DRIFT_FRAME}") or abs(changed.z) > 5


def test_a_database_not_ours_or_corrupt_is_refused_and_never_written(tmp_path, calibrations):
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as connection:
        connection.execute("CREATE TABLE orders (id INTEGER)")
    connection.close()
    corrupt = tmp_path / "corrupt.db"
    corrupt.write_bytes(b"not a database at all" * 100)
    for path in (other, corrupt):
        before = _sha(path)
        with pytest.raises(history.HistoryError, match=str(path)):
            history.append(path, calibrations["first"], "ta40")
        with pytest.raises(history.HistoryError, match=str(path)):
            history.entries(path)
        assert _sha(path) == before
    newer = tmp_path / "newer.db"
    history.append(newer, calibrations["first"], "ta40")
    with sqlite3.connect(newer) as connection:
        connection.execute("UPDATE meta SET value = '99' WHERE key = 'version'")
    connection.close()
    with pytest.raises(history.HistoryError, match="newer ta40-calib"):
        history.append(newer, calibrations["first"], "ta40")
    with pytest.raises(history.HistoryError, match="no such history"):
        history.entries(tmp_path / "missing.db")
    with pytest.raises(history.HistoryError, match="robot id is empty"):
        history.append(tmp_path / "x.db", calibrations["first"], " ")
    assert not (tmp_path / "x.db").exists()


@contextlib.contextmanager
def _read_only(path: Path):
    """``path`` read-only for this process: immutable (chattr +i) as root, whom a file mode
    does not stop, else mode 0444 (0555 for a directory)."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(path)]).returncode:
            pytest.skip("root, and no chattr +i here: nothing makes a file read-only")
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(path)], check=True)
        return
    mode = path.stat().st_mode
    path.chmod(0o555 if path.is_dir() else 0o444)
    try:
        yield
    finally:
        path.chmod(mode)


def test_a_database_that_cannot_be_written_or_is_locked_is_refused_before_any_work(tmp_path, calibrations,
                                                                                   monkeypatch, capsys):
    """check_database (calibrate runs it before the fit) refuses a read-only database, one in a
    read-only directory (WAL needs its -wal and -shm beside it) and one another process holds
    locked longer than the busy timeout, in one line naming the file; nothing is written."""
    from identification.cli import main

    db = tmp_path / "h.db"
    history.append(db, calibrations["first"], "ta40")
    before = _sha(db)
    with _read_only(db), pytest.raises(history.HistoryError, match=f"{db}: .*read-only"):
        history.check_database(db)
    with _read_only(db):  # calibrate: one line before the fit (the data file need not even exist)
        code = main(["calibrate", str(tmp_path / "data.csv"), "--out", str(tmp_path / "cal"),
                     "--history", str(db), "--robot", "ta40"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith(f"ta40-calib calibrate: error: {db}: is read-only"), err
    assert "\n" not in err and not (tmp_path / "cal").exists()
    with _read_only(tmp_path), pytest.raises(history.HistoryError, match=f"{db}: .*read-only"):
        history.check_database(db)
    new = tmp_path / "new.db"
    with _read_only(tmp_path), pytest.raises(history.HistoryError, match=f"{new}: .*read-only"):
        history.check_database(new)
    monkeypatch.setattr(history, "BUSY_TIMEOUT_S", 600.0)  # the check does not wait for it
    holder = sqlite3.connect(db, isolation_level=None)
    try:
        holder.execute("BEGIN IMMEDIATE")
        started = time.monotonic()
        with pytest.raises(history.HistoryError, match=f"{db}: .*locked by another process .still after 2 s"):
            history.check_database(db)
        assert history.CHECK_TIMEOUT_S <= time.monotonic() - started < 60
    finally:
        holder.close()
    history.check_database(db)  # the lock released: fine
    assert _sha(db) == before and sorted(p.name for p in tmp_path.iterdir()) == ["h.db"]


def test_calibrate_whose_history_append_fails_leaves_no_calibration_directory(tmp_path, calibrations,
                                                                              monkeypatch, capsys):
    """The row is inserted while the calibration's files sit in their staging directory, and
    committed once that became DIR: an append that fails leaves neither a new DIR (an old one
    replaced with --force stays as it was) nor a row, and says nothing was written."""
    from identification.cli import main
    from identification.data import write_measurements

    _, em, experiment = _truth()
    data = tmp_path / "data.csv"
    write_measurements(data, experiment.calibration, "simulated", em.joint_types)
    db, out = tmp_path / "h.db", tmp_path / "cal"
    history.append(db, calibrations["first"], "ta40")

    def failing(*args):
        raise sqlite3.OperationalError("disk I/O error")

    monkeypatch.setattr(history, "_insert", failing)
    command = ["calibrate", str(data), "--out", str(out), "--model", "geometric", "--history", str(db),
               "--robot", "ta40"]
    report = None
    for force in ([], ["--force"]):  # a new DIR; then an old one that --force would replace
        code = main(command + force)
        err = capsys.readouterr().err
        assert code == 2 and f"{db}: " in err and "nothing written" in err, err
        assert len(err.strip().splitlines()) == 1, err
        assert [e.id for e in history.entries(db)] == [1]
        assert (out / "report.json").read_bytes() == report if force else not out.exists()
        if not force:
            report = (_calibrated(out, experiment.calibration) / "report.json").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("h.db")) == ["cal", "data.csv"]


def _state(directory: Path) -> dict[str, tuple[str, int]]:
    """Every file of ``directory``: its SHA-256 and modification time (ns)."""
    return {p.name: (_sha(p), p.stat().st_mtime_ns) for p in sorted(directory.iterdir())}


def test_listing_and_diffing_never_modify_the_database_or_its_directory(tmp_path, calibrations, capsys):
    """``history DB`` and ``--diff`` leave the database's bytes and its directory's listing as
    they were (no -wal or -shm beside it), read a database in a read-only directory, and see
    the rows a writer still holding the database open has committed (they are in its WAL)."""
    from identification.cli import main

    db = tmp_path / "h.db"
    history.append(db, calibrations["first"], "ta40")
    history.append(db, calibrations["again"], "ta40")
    before = _state(tmp_path)
    assert list(before) == ["h.db"]
    history.entries(db)
    history.diff(db, 1, 2, 0.1)
    assert main(["history", str(db)]) == 0 and main(["history", str(db), "--diff", "1", "2"]) == 0
    assert "verdict" in capsys.readouterr().out
    assert _state(tmp_path) == before
    with _read_only(tmp_path):
        assert [e.id for e in history.entries(db)] == [1, 2]
    writer = sqlite3.connect(db, isolation_level=None)
    try:
        writer.execute("INSERT INTO calibrations (robot, created, instrument, model, poses, residual_rms_mm, "
                       "report_json, model_json, nominal_urdf, calibrated_urdf) SELECT 'other', created, "
                       "instrument, model, poses, residual_rms_mm, report_json, model_json, nominal_urdf, "
                       "calibrated_urdf FROM calibrations WHERE id = 1")
        assert (tmp_path / "h.db-wal").stat().st_size > 0  # committed, not yet in h.db
        assert [e.robot for e in history.entries(db)] == ["ta40", "ta40", "other"]
    finally:
        writer.close()
    assert list(_state(tmp_path)) == ["h.db"]


def _append_many(args: tuple[str, str, str, int]) -> list[int]:
    db, directory, robot, count = args
    return [history.append(db, directory, robot) for _ in range(count)]


def test_two_processes_appending_at_once_lose_nothing(tmp_path, calibrations):
    db = str(tmp_path / "h.db")
    history.append(db, calibrations["first"], "seed")  # the schema exists before the race
    jobs = [(db, str(calibrations["first"]), robot, 8) for robot in ("left", "right")]
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        ids = pool.map(_append_many, jobs)
    assert sorted(ids[0] + ids[1]) == list(range(2, 18))
    listed = history.entries(db)
    assert len(listed) == 17
    assert [e.id for e in history.entries(db, "left")] == sorted(ids[0])


def _cli(*argv) -> tuple[int, str, str]:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "identification.cli", *map(str, argv)], capture_output=True,
                          text=True, timeout=300)
    return proc.returncode, proc.stdout, proc.stderr


def test_calibrate_history_then_history_lists_and_judges_from_the_command_line(tmp_path, calibrations):
    """calibrate --history appends (the data file's hash kept); history lists, --robot --diff
    compares the last two; bad pairs of options and a database not ours are one line, before
    any work (no calibration directory written)."""
    from identification.data import write_measurements

    _, em, experiment = _truth()
    data = tmp_path / "data.csv"
    write_measurements(data, experiment.calibration, "simulated", em.joint_types)
    db = tmp_path / "h.db"
    for out in ("one", "two"):
        code, stdout, err = _cli("calibrate", data, "--out", tmp_path / out, "--model", "geometric",
                                 "--history", db, "--robot", "ta40-7")
        assert code == 0, err
        assert f"added to {db} as calibration" in stdout
    code, stdout, _ = _cli("history", db)
    assert code == 0 and stdout.count("ta40-7") == 2
    code, stdout, _ = _cli("history", db, "--robot", "ta40-7", "--diff", "--json")
    import json

    drift = json.loads(stdout)
    assert code == 0 and drift["change_rms_mm"] < 1e-9 and drift["verdict"] == "within tolerance"
    assert history.entries(db)[0].data_sha256 == hashlib.sha256(data.read_bytes()).hexdigest()
    code, _, err = _cli("calibrate", data, "--out", tmp_path / "three", "--history", db)
    assert code == 2 and "--history DB and --robot ID go together" in err
    assert not (tmp_path / "three").exists()
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as connection:
        connection.execute("CREATE TABLE orders (id INTEGER)")
    connection.close()
    code, _, err = _cli("calibrate", data, "--out", tmp_path / "four", "--history", other, "--robot", "x")
    assert code == 2 and "not a ta40-calib history" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "four").exists()
    code, _, err = _cli("history", db, "--diff", "1")
    assert code == 2 and "--diff takes two ids" in err


# ---- the report's trend (issue 23, item 2) ------------------------------------------------------

def _history_of_three(tmp_path: Path, calibrations: dict[str, Path]) -> Path:
    db = tmp_path / "h.db"
    for month, name in enumerate(("first", "again", "drifted"), start=1):
        history.append(db, calibrations[name], "ta40", created=f"2026-0{month}-01T00:00:00+00:00")
    return db


def _page_tables(page: Path) -> dict[str, list[list[str]]]:
    from .test_report import _parse

    return _parse(page).tables


def test_the_report_draws_the_trend_with_the_numbers_of_history_diff(tmp_path, calibrations):
    """Three calibrations of one arm, the third after a 0.3 mm drift: the report of the third
    (its robot found from its report.json) lists all three and, for each neighbouring pair,
    the numbers ``history --diff`` prints; the database is not modified."""
    import json
    import shutil

    db = _history_of_three(tmp_path, calibrations)
    before = _sha(db)
    directory = tmp_path / "drifted"
    shutil.copytree(calibrations["drifted"], directory)
    code, out, err = _cli("report", directory, "--history", db)
    assert code == 0, err
    page = directory / "report" / "report.html"
    figure = (directory / "report" / "history_trend.svg").read_text(encoding="utf-8")
    assert all(f">#{i}</tspan>" in figure for i in (1, 2, 3)) and "tolerance" in figure  # the SVG text
    tables = _page_tables(page)
    entries = tables["history-entries"][1:]
    assert [row[0] for row in entries] == ["1", "2", "3"] and entries[2][-1] == "this report"
    assert [row[5] for row in entries] == [f"{e.residual_rms_mm:.4f}" for e in history.entries(db)]
    rows = tables["history-drifts"][1:]
    assert [row[0] for row in rows] == ["1 -> 2", "2 -> 3"]
    for row, (a, b) in zip(rows, [(1, 2), (2, 3)]):
        code, out, _ = _cli("history", db, "--diff", a, b, "--json")
        drift = json.loads(out)
        assert code == 0
        assert row[1:] == [f"{drift['change_rms_mm']:.4f}", f"{drift['change_max_mm']:.4f}",
                           f"{drift['uncertainty_mm']:.4f}", f"{drift['chi2']:.3g} ({drift['dof']})",
                           f"{drift['p_value']:.3g}", drift["verdict"]]
    assert rows[1][-1] == "drifted"
    code, _, err = _cli("report", directory, "--history", db, "--force")  # its own figure: replaced
    assert code == 0, err
    assert _sha(db) == before  # read only


def test_a_report_without_history_has_no_history_section_and_a_missing_database_is_one_line(
        tmp_path, calibrations):
    import shutil

    directory = tmp_path / "first"
    shutil.copytree(calibrations["first"], directory)
    code, _, err = _cli("report", directory, "--history", tmp_path / "missing.db")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no such history database" in err
    assert not (directory / "report").exists() and not (tmp_path / "missing.db").exists()
    code, _, err = _cli("report", directory, "--robot", "ta40")
    assert code == 2 and "--robot ID goes with --history DB" in err
    db = _history_of_three(tmp_path, calibrations)
    code, _, err = _cli("report", directory, "--history", db, "--robot", "nobody")
    assert code == 2 and "has no calibrations of robot 'nobody'" in err
    code, out, err = _cli("history", db, "--robot", "nobody")  # a mistyped robot, as report says
    assert code == 2 and "has no calibrations of robot 'nobody' (robots there: " in err and not out
    code, _, err = _cli("report", directory)
    assert code == 0, err
    assert "history" not in _page_tables(directory / "report" / "report.html")
    assert 'id="history"' not in (directory / "report" / "report.html").read_text()
    assert not (directory / "report" / "history_trend.svg").exists()



@contextlib.contextmanager
def _held_exclusively(db: Path):
    """Another connection holding ``db`` in exclusive locking mode: even a read waits for it."""
    holder = sqlite3.connect(db, isolation_level=None)
    try:
        holder.execute("PRAGMA locking_mode=EXCLUSIVE")
        holder.execute("BEGIN EXCLUSIVE")
        holder.execute("SELECT * FROM meta").fetchall()
        yield
    finally:
        holder.close()


def test_a_database_another_process_holds_exclusively_is_refused_as_locked(tmp_path, calibrations,
                                                                           monkeypatch):
    """An exclusive holder blocks even the check's first read (its tables): the refusal says the
    database is locked after CHECK_TIMEOUT_S, not that it is unusable; so does an append after
    the fit once BUSY_TIMEOUT_S is out."""
    db = tmp_path / "h.db"
    history.append(db, calibrations["first"], "ta40")
    locked = f"{db}: is locked by another process .still after"
    with _held_exclusively(db):
        started = time.monotonic()
        with pytest.raises(history.HistoryError, match=f"{locked} 2 s"):
            history.check_database(db)
        assert time.monotonic() - started < 60
        monkeypatch.setattr(history, "BUSY_TIMEOUT_S", 0.2)
        with pytest.raises(history.HistoryError, match=f"{locked} 0.2 s"):
            history.append(db, calibrations["first"], "ta40")
    history.check_database(db)


@pytest.mark.parametrize("where", ["/dev/null", "directory"])
def test_a_history_that_is_not_a_file_is_refused_before_the_fit(tmp_path, capsys, where):
    """--history /dev/null passed the check, the fit ran and DIR was written, then the commit
    failed ('hx was written, but not recorded'); a directory said 'cannot be opened (unable to
    open database file)'. Both are refused before any work, naming the path, nothing written."""
    from identification.cli import main

    database = Path(where) if where.startswith("/") else tmp_path
    with pytest.raises(history.HistoryError, match=f"{database}: is not a file"):
        history.check_database(database)
    code = main(["calibrate", str(tmp_path / "data.csv"), "--out", str(tmp_path / "cal"),
                 "--history", str(database), "--robot", "ta40"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and f"error: {database}: is not a file" in err and "\n" not in err, err
    assert not (tmp_path / "cal").exists()
