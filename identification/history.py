"""A calibration history in SQLite, and drift judged against the calibrations' uncertainties.

A calibration is not done once: months later the arm is measured again, and someone must
decide whether it has drifted enough to recalibrate. :func:`append` stores a calibration
directory (written by ``calibrate``) in a database: every number of report.json and
model.json (their texts), the nominal and calibrated URDFs, the data file's SHA-256, the
instrument, the model, the date. :func:`entries` lists them; :func:`diff` compares two.

The database (stdlib ``sqlite3``), schema ``ta40-calib/history`` version :data:`VERSION`:

* ``meta(key, value)``: ``schema``, ``version``;
* ``calibrations``: ``id`` (1, 2, ...), ``robot`` (the user's id of the arm), ``created``
  (UTC, ISO 8601), ``instrument`` (point, pose, reflectors, camera, planes), ``model``
  (geometric, ..., harmonic+gp), ``poses`` (in the final fit), ``heldout_rms_mm`` (the chosen
  model's cross-validated RMS, mm; NULL without model choice), ``residual_rms_mm`` (the fit's,
  mm), ``data_file``, ``data_sha256``, and the texts ``report_json``, ``model_json``,
  ``nominal_urdf``, ``calibrated_urdf``.

It is written in WAL mode, each append one ``BEGIN IMMEDIATE`` transaction with a 30 s busy
timeout, so two processes appending at once both land. A file that is not a SQLite database,
or a database without our ``meta`` table, or one written by a newer version, is refused in one
line and never written; :func:`check_database` refuses it before any work, and also one that
is read-only (or sits in a read-only directory) or stays locked by another process.
``calibrate --history`` inserts the row while the calibration's files sit in their staging
directory and commits once that has become the calibration directory (:func:`appending`):
an append that fails leaves neither. Listing and diffing never modify the database or its
directory (no -wal or -shm left beside it; :func:`_read`).

Drift (:func:`diff` of calibrations A and B of one arm):

* the parameters identified in both. Their covariances are conditional on each calibration's
  instrument registration, and six combinations of them move the whole tool cloud rigidly,
  which the registration takes up (a gauge): b - a along those is not a change of the arm.
  So the change is read off the tool points: r, B's points rigidly aligned onto A's minus A's,
  at :data:`CHI2_POSES` poses, against the model of it r = P J d (J the position Jacobian of
  the common parameters, P the projector that removes rigid motions) with d ~ N(0, C_A + C_B)
  (independent calibrations: their covariances add). Whitened, P J L = U S V^T
  (C_A + C_B = L L^T): chi^2 = |S^-1 U^T r|^2 over the k directions whose singular value is
  :data:`SEEN_FRACTION` of the median or more, with k degrees of freedom and its p-value; per
  parameter the change L V S^-1 U^T r with its std from L V V^T L^T and z;
* the tool-position change over the workspace both calibrations cover (the intersection of
  their calibrated joint ranges; :data:`DRIFT_POSES` quasi-uniform poses): each model's tool
  points in its robot base frame, B's rigidly aligned onto A's (Kabsch: a rigid move of the
  whole arm is what each calibration's instrument registration absorbs, not observable),
  then the RMS and max of the difference; its uncertainty u is the RMS over the poses of
  sqrt(trace(S_A(q)) + trace(S_B(q))), S the models' position covariances (a slight
  overestimate: the alignment takes up part of it);
* the verdict against a tolerance t on the RMS change d: ``drifted`` when d - 2u > t;
  ``within tolerance`` when d + 2u <= t; else ``cannot tell`` (d is within 2u of t, or the
  uncertainty is larger than half the tolerance: 2u > t never concludes "within").
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import os
import sqlite3
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from .metrics import rms

if TYPE_CHECKING:
    from .calibrated_model import CalibratedModel

__all__ = ["SCHEMA", "VERSION", "DRIFT_POSES", "HistoryError", "Entry", "ParameterChange", "Drift",
           "Appending", "append", "appending", "check_database", "entries", "diff", "find_entry", "last_two"]

Array = NDArray[np.float64]
T = TypeVar("T")

SCHEMA = "ta40-calib/history"
VERSION = 1
BUSY_TIMEOUT_S = 30.0
"""How long a writer waits for another's transaction."""
CHECK_TIMEOUT_S = 2.0
"""How long :func:`check_database`, before a calibration's work, waits for another's write lock:
an append holds it for milliseconds, so one still held then is a long transaction (a database
browser, say), refused at once rather than after :data:`BUSY_TIMEOUT_S`."""
DRIFT_POSES = 2000
"""Poses over the common calibrated workspace at which the tool-position change is computed."""
SEEN_FRACTION = 0.2
"""The chi-square keeps the directions of the common parameters along which a 1-sigma change
moves the tool points by this fraction of the median direction's or more. A direction that
the common workspace hardly sees (a joint that hardly moved in one calibration: 0.15 of the
median, down to 1e-9) is poorly determined in one calibration, and there the linearised
model r = P J d is not exact enough to test: kept, such a direction made an unchanged arm's
chi-square 4e5 on 19 degrees of freedom (p = 0). Two calibrations of 80 poses over the whole
workspace see every direction at 0.6 of the median or more: none is left out."""
CHI2_POSES = 500
"""The first of them, at which the parameters' chi-square is computed (any number of poses
that determines the parameters gives the same chi-square)."""

_COLUMNS = ("id", "robot", "created", "instrument", "model", "poses", "heldout_rms_mm", "residual_rms_mm",
            "data_file", "data_sha256")
_TABLES = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE calibrations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    created TEXT NOT NULL,
    instrument TEXT NOT NULL,
    model TEXT NOT NULL,
    poses INTEGER NOT NULL,
    heldout_rms_mm REAL,
    residual_rms_mm REAL NOT NULL,
    data_file TEXT,
    data_sha256 TEXT,
    report_json TEXT NOT NULL,
    model_json TEXT NOT NULL,
    nominal_urdf TEXT NOT NULL,
    calibrated_urdf TEXT NOT NULL
);
CREATE INDEX calibrations_robot ON calibrations (robot, id);
"""


class HistoryError(CalibrationError):
    """A history database that cannot be used, or an entry that is not in it: names the file."""

    def __init__(self, path: str | Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = str(path), reason


@dataclass(frozen=True)
class Entry:
    """One calibration of the history (its listing; the texts stay in the database)."""

    id: int
    robot: str
    created: str
    """UTC, ISO 8601."""
    instrument: str
    model: str
    poses: int
    heldout_rms_mm: float | None
    """The chosen model's cross-validated RMS (None without model choice)."""
    residual_rms_mm: float
    data_file: str | None
    data_sha256: str | None


def _open(path: Path, write: bool, immutable: bool = False, timeout_s: float | None = None
          ) -> sqlite3.Connection:
    """A connection to ``path``, read-only unless ``write`` (``immutable``: read as a file no
    one changes, :func:`_read`), waiting ``timeout_s`` (:data:`BUSY_TIMEOUT_S`) for another's
    lock; one that fails names the file."""
    if not write and not path.is_file():
        raise HistoryError(path, "no such history database (ta40-calib calibrate --history writes one)")
    uri = f"file:{path.resolve()}?mode={'rwc' if write else 'ro'}" + ("&immutable=1" if immutable else "")
    try:
        return sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_S if timeout_s is None else timeout_s,
                               isolation_level=None)
    except sqlite3.Error as err:
        raise HistoryError(path, f"cannot be opened ({err})") from err


@contextmanager
def _one_line(path: Path, timeout_s: float | None = None) -> Iterator[None]:
    """SQLite's errors in the block as one :class:`HistoryError` naming ``path``: a lock another
    process still held after ``timeout_s`` (:data:`BUSY_TIMEOUT_S`) is said to be one."""
    try:
        yield
    except sqlite3.DatabaseError as err:
        if isinstance(err, sqlite3.OperationalError) and ("locked" in str(err) or "busy" in str(err)):
            waited_s = BUSY_TIMEOUT_S if timeout_s is None else timeout_s
            raise HistoryError(path, f"is locked by another process (still after {waited_s:g} s); "
                                     "nothing written") from err
        raise HistoryError(path, f"is not a usable SQLite database ({err}); nothing written") from err


@contextmanager
def _connect(path: Path, write: bool, immutable: bool = False, timeout_s: float | None = None
             ) -> Iterator[sqlite3.Connection]:
    """A connection to ``path`` for the block (:func:`_open`), its errors one line naming the file."""
    connection = _open(path, write, immutable, timeout_s)
    try:
        with _one_line(path, timeout_s):
            yield connection
    finally:
        connection.close()


def _check_ours(connection: sqlite3.Connection, path: Path, new_ok: bool) -> bool:
    """Whether the database is ours (True) or new and empty (False, only if ``new_ok``); else
    refused naming what it holds."""
    tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if not tables and new_ok:
        return False
    if "meta" not in tables or "calibrations" not in tables:
        held = ", ".join(sorted(tables)) or "no tables"
        raise HistoryError(path, f"is not a ta40-calib history (it holds {held}); nothing written")
    meta = dict(connection.execute("SELECT key, value FROM meta").fetchall())
    if meta.get("schema") != SCHEMA:
        raise HistoryError(path, f"is not a ta40-calib history (schema {meta.get('schema')!r}); "
                                 "nothing written")
    if not str(meta.get("version", "")).isdigit() or int(meta["version"]) > VERSION:
        raise HistoryError(path, f"was written by a newer ta40-calib (history version {meta.get('version')}, "
                                 f"this one reads {VERSION}); nothing written")
    return True


def _row_values(directory: Path, robot: str, data_file: str | Path | None,
                created: str | None) -> dict[str, Any]:
    """The columns of one calibration directory's row."""
    from .record import read_calibration

    record = read_calibration(directory)
    if not record.model_json:
        raise HistoryError(directory, "has no model.json (an old calibration): re-run ta40-calib calibrate")
    chosen = [c for c in record.model.candidates if c.name == record.model.name]
    data_hash = None
    if data_file is not None:
        try:
            data_hash = hashlib.sha256(Path(data_file).read_bytes()).hexdigest()
        except OSError as err:
            raise HistoryError(data_file, f"cannot be read for its hash ({err.strerror})") from err
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return {"robot": robot, "created": created or now,
            "instrument": record.measurement.kind, "model": record.model.name, "poses": record.n_poses,
            "heldout_rms_mm": chosen[0].cv_rms if chosen else None,
            "residual_rms_mm": record.residuals.rms_mm,
            "data_file": None if data_file is None else str(data_file), "data_sha256": data_hash,
            "report_json": (directory / "report.json").read_text(encoding="utf-8"),
            "model_json": record.model_json, "nominal_urdf": record.nominal_urdf,
            "calibrated_urdf": record.calibrated_urdf}


def append(database: str | Path, directory: str | Path, robot: str, data_file: str | Path | None = None,
           created: str | None = None) -> int:
    """Store the calibration in ``directory`` as the newest of arm ``robot`` in ``database``
    (created if it does not exist). ``data_file``: the measurement file, whose SHA-256 is
    kept; ``created``: the date (default now, UTC). Returns the new entry's id.

    Args:
        database: the SQLite file.
        directory: a calibration directory written by ``calibrate`` (report.json, model.json...).
        robot: the user's id of the arm (a serial number, a cell name); not empty.
        data_file: the measurement file it was calibrated from, or None.
        created: ISO 8601 date, or None for now.

    Returns:
        The id that :func:`entries` lists and :func:`diff` takes.
    """
    with appending(database, directory, robot, data_file, created) as add:
        add()
    return add.id


class Appending:
    """The function :func:`appending` yields: ``add(files)`` inserts the calibration's row
    (``files``: where its files are now, default its directory), not yet committed."""

    def __init__(self, database: Path, directory: Path, robot: str, data_file: str | Path | None,
                 created: str | None):
        self.database, self.directory, self.robot = database, directory, robot
        self.data_file, self.created = data_file, created
        self.connection: sqlite3.Connection | None = None
        self.id = 0

    def __call__(self, files: str | Path | None = None) -> None:
        values = _row_values(Path(files or self.directory), self.robot, self.data_file, self.created)
        self.connection = connection = _open(self.database, write=True)
        with _one_line(self.database):
            _check_ours(connection, self.database, new_ok=True)  # before anything is written to it
            connection.execute("PRAGMA journal_mode = WAL")
            connection.execute("BEGIN IMMEDIATE")  # then again inside: another process may have created it
            self.id = _insert(connection, self.database, values)


@contextmanager
def appending(database: str | Path, directory: str | Path, robot: str, data_file: str | Path | None = None,
              created: str | None = None) -> Iterator[Appending]:
    """Append one calibration (:func:`append`'s arguments) in two steps: the block calls the
    yielded :class:`Appending` once the calibration's files are complete, which inserts its
    row in a transaction; the row is committed when the block ends, rolled back if it raises.

    ``calibrate --history`` calls it with the files in their staging directory, then renames
    that into ``directory``: an error before the rename leaves neither the directory nor the
    row. Only a commit that fails after the rename leaves the directory not recorded, and
    the error says so.
    """
    if not robot.strip():
        raise HistoryError(database, "the robot id is empty: pass --robot ID")
    add = Appending(Path(database), Path(directory), robot, data_file, created)
    try:
        yield add
        if add.connection is not None:
            try:
                add.connection.execute("COMMIT")
            except sqlite3.Error as err:
                raise HistoryError(database, f"{directory} was written, but not recorded in this history: "
                                             f"the commit failed ({err})") from err
    finally:
        if add.connection is not None:
            with contextlib.suppress(sqlite3.Error):  # the error under way is the one to tell
                if add.connection.in_transaction:
                    add.connection.execute("ROLLBACK")
            add.connection.close()


def _insert(connection: sqlite3.Connection, path: Path, values: dict[str, Any]) -> int:
    """Insert one row (the tables first if the database is new), inside the caller's transaction."""
    if not _check_ours(connection, path, new_ok=True):
        for statement in filter(str.strip, _TABLES.split(";")):  # not executescript: it commits
            connection.execute(statement)
        connection.executemany("INSERT INTO meta VALUES (?, ?)",
                               [("schema", SCHEMA), ("version", str(VERSION))])
    marks = ", ".join("?" * len(values))
    cursor = connection.execute(f"INSERT INTO calibrations ({', '.join(values)}) VALUES ({marks})",
                                tuple(values.values()))
    return int(cursor.lastrowid or 0)


def check_database(database: str | Path) -> None:
    """Refuse, before any work, a database :func:`append` could not write: not ours, corrupt,
    newer, read-only (the file, or its directory, where SQLite keeps the -wal and -shm files
    beside it), or locked by another process for longer than :data:`CHECK_TIMEOUT_S`. A
    missing one is fine if its directory can take it (append creates it). Nothing is written."""
    path = Path(database)
    directory = path.parent
    if not path.exists():
        if not directory.is_dir():
            raise HistoryError(path, f"its directory {directory} does not exist")
        if not os.access(directory, os.W_OK):
            raise HistoryError(path, f"cannot be created: its directory {directory} is read-only")
        return
    if not path.is_file():  # /dev/null opens, and fails only at the commit, after the calibration
        raise HistoryError(path, "is not a file (a directory or a device): give a history database's file")
    if not os.access(path, os.R_OK | os.W_OK):
        raise HistoryError(path, "is read-only (or unreadable) for this user: a calibration cannot be "
                                 "appended")
    if not os.access(directory, os.W_OK):
        raise HistoryError(path, f"cannot be written: its directory {directory} is read-only (SQLite keeps "
                                 "the database's -wal and -shm files beside it)")
    with _connect(path, write=True, timeout_s=CHECK_TIMEOUT_S) as connection:  # a lock: refused, one line
        _check_ours(connection, path, new_ok=True)  # (an exclusive holder blocks even this read)
        connection.execute("BEGIN IMMEDIATE")  # the write lock, taken and given back
        connection.execute("ROLLBACK")


def _read(path: Path, query: Callable[[sqlite3.Connection], T]) -> T:
    """``query`` on ``path`` opened so that neither the database nor its directory changes.

    SQLite's plain read-only mode (``mode=ro``) on a WAL database creates the -wal and -shm
    files beside it and, read-only, cannot remove them (and fails in a read-only directory).
    With no -wal beside it, every committed row is in the file itself, which is then read as
    ``immutable=1`` (no -shm, no locks); a writer that began meanwhile changes the file or
    creates a -wal, and the read is made again. A -wal already there (a writer has the
    database open, or one was killed) holds committed rows the file lacks: ``mode=ro`` reads
    them through the -shm that writer keeps.
    """
    wal = path.with_name(path.name + "-wal")
    for _ in range(3):
        if wal.exists():
            break
        with _connect(path, write=False, immutable=True) as connection:  # no file yet: refused here
            before = _file_state(path)
            result = query(connection)
        if not wal.exists() and _file_state(path) == before:
            return result
    with _connect(path, write=False) as connection:
        return query(connection)


def _file_state(path: Path) -> tuple[int, int, int]:
    stat = path.stat()
    return stat.st_ino, stat.st_size, stat.st_mtime_ns


def entries(database: str | Path, robot: str | None = None) -> list[Entry]:
    """The calibrations in ``database``, oldest first (of arm ``robot`` only, if given)."""
    path = Path(database)

    def query(connection: sqlite3.Connection) -> list[Any]:
        _check_ours(connection, path, new_ok=False)
        select = f"SELECT {', '.join(_COLUMNS)} FROM calibrations"
        return (connection.execute(select + " WHERE robot = ? ORDER BY id", (robot,)) if robot is not None
                else connection.execute(select + " ORDER BY id")).fetchall()

    return [Entry(*row) for row in _read(path, query)]


def find_entry(database: str | Path, report_json: str) -> Entry | None:
    """The calibration whose report.json is the text ``report_json`` (the newest, if stored
    twice), or None: which entry a calibration directory is."""
    path = Path(database)

    def query(connection: sqlite3.Connection) -> Any:
        _check_ours(connection, path, new_ok=False)
        return connection.execute(f"SELECT {', '.join(_COLUMNS)} FROM calibrations WHERE report_json = ? "
                                  "ORDER BY id DESC", (report_json,)).fetchone()

    row = _read(path, query)
    return None if row is None else Entry(*row)


def last_two(database: str | Path, robot: str) -> tuple[int, int]:
    """The ids of arm ``robot``'s two newest calibrations (older first)."""
    listed = entries(database, robot)
    if len(listed) < 2:
        raise HistoryError(database, f"robot {robot!r} has {len(listed)} calibration(s): a diff needs two")
    return listed[-2].id, listed[-1].id


@dataclass(frozen=True)
class ParameterChange:
    """One parameter of both calibrations, its values and its gauge-free change (module docstring)."""

    name: str
    unit: str
    a: float
    b: float
    change: float
    """The change the aligned tool points show, in ``unit`` (b - a less what the two
    registrations took up differently)."""
    std: float
    """Its standard deviation from the two covariances; 0 for a parameter the registration
    takes up entirely."""

    @property
    def z(self) -> float:
        """change / std; NaN where the registration takes the parameter up entirely."""
        return self.change / self.std if self.std > 1e-12 * max(1.0, abs(self.change)) else float("nan")


@dataclass(frozen=True)
class Drift:
    """Calibration B against calibration A (module docstring)."""

    a: Entry
    b: Entry
    parameters: tuple[ParameterChange, ...]
    chi2: float
    dof: int
    p_value: float
    change_rms_mm: float
    change_max_mm: float
    uncertainty_mm: float
    """u: the 1-sigma RMS of the change that the two calibrations' uncertainties alone give."""
    tolerance_mm: float
    poses: int

    @property
    def verdict(self) -> str:
        d, u, t = self.change_rms_mm, self.uncertainty_mm, self.tolerance_mm
        if d - 2 * u > t:
            return "drifted"
        return "within tolerance" if d + 2 * u <= t else "cannot tell"


def _stored(connection: sqlite3.Connection, path: Path, entry_id: int) -> tuple[Entry, str, str]:
    row = connection.execute(f"SELECT {', '.join(_COLUMNS)}, model_json, nominal_urdf FROM calibrations "
                             "WHERE id = ?", (entry_id,)).fetchone()
    if row is None:
        raise HistoryError(path, f"has no calibration {entry_id} (ta40-calib history lists them)")
    return Entry(*row[: len(_COLUMNS)]), row[-2], row[-1]


def _model(model_json: str, nominal_urdf: str, source: str) -> CalibratedModel:
    import json

    from ta40_pin.robot import Robot

    from .calibrated_model import CalibratedModel

    tool = json.loads(model_json)["robot"]["tool_frame"]
    return CalibratedModel.from_text(model_json, Robot.from_urdf(nominal_urdf, tool), source)


def diff(database: str | Path, a: int, b: int, tolerance_mm: float, n_poses: int = DRIFT_POSES) -> Drift:
    """How calibration ``b`` differs from ``a`` (ids of ``database``), judged against
    ``tolerance_mm`` (module docstring).

    Args:
        database: the SQLite file.
        a, b: the ids :func:`entries` lists (a the older, usually).
        tolerance_mm: the RMS tool-position change the user accepts, mm (> 0).
        n_poses: poses over the common calibrated workspace.

    Returns:
        The parameters' changes with z, the chi-square, the tool-position change and its
        uncertainty, and the verdict.
    """
    if not tolerance_mm > 0:
        raise HistoryError(database, f"the tolerance must be a positive length in mm, not {tolerance_mm!r}")
    path = Path(database)

    def query(connection: sqlite3.Connection) -> list[tuple[Entry, str, str]]:
        _check_ours(connection, path, new_ok=False)
        return [_stored(connection, path, i) for i in (a, b)]

    (entry_a, json_a, urdf_a), (entry_b, json_b, urdf_b) = _read(path, query)
    if entry_a.robot != entry_b.robot:
        raise HistoryError(path, f"calibrations {a} and {b} are of two robots ({entry_a.robot!r}, "
                                 f"{entry_b.robot!r}): drift compares one arm with itself")
    model_a, model_b = _model(json_a, urdf_a, f"{path} #{a}"), _model(json_b, urdf_b, f"{path} #{b}")
    if model_a.error_model.layout.names != model_b.error_model.layout.names:
        raise HistoryError(path, f"calibrations {a} and {b} are not of the same kinematic model; "
                                 "their parameters cannot be compared")
    q = _common_workspace(model_a, model_b, n_poses)
    residual, u_mm = _position_change(model_a, model_b, q)
    changes, chi2, dof, p_value = _parameter_changes(model_a, model_b, q[:CHI2_POSES], residual[:CHI2_POSES])
    distance = np.linalg.norm(residual, axis=1)
    rms_mm, max_mm = rms(distance), float(distance.max())
    return Drift(entry_a, entry_b, changes, chi2, dof, p_value, rms_mm, max_mm, u_mm, tolerance_mm, n_poses)


def _rigid_basis(points: Array) -> Array:
    """(3N, 6) orthonormal: the tool-point changes of a rigid motion of the whole cloud."""
    centred = points - points.mean(axis=0)
    columns = []
    for axis in np.eye(3):
        columns += [np.tile(axis, (len(points), 1)).ravel(), np.cross(axis, centred).ravel()]
    return np.linalg.qr(np.array(columns).T)[0]


def _parameter_changes(model_a: CalibratedModel, model_b: CalibratedModel, q: Array, residual: Array
                       ) -> tuple[tuple[ParameterChange, ...], float, int, float]:
    """The gauge-free changes of the parameters identified in both and their chi-square (dof,
    p-value), from ``residual`` (N, 3): B's tool points aligned onto A's minus A's, at ``q``."""
    from scipy import stats

    layout = model_a.error_model.layout
    common = [i for i in model_a.identified if i in set(model_b.identified)]
    in_a = [model_a.identified.index(i) for i in common]
    in_b = [model_b.identified.index(i) for i in common]
    covariance = model_a.covariance[np.ix_(in_a, in_a)] + model_b.covariance[np.ix_(in_b, in_b)]
    values, vectors = np.linalg.eigh(covariance)
    root = vectors * np.sqrt(np.clip(values, 0.0, None))  # covariance = root root^T
    jac = model_a.error_model.jacobian(model_a.x, q, columns=tuple(common)).reshape(-1, len(common))
    rigid = _rigid_basis(_base_points(model_a, q))
    free = jac - rigid @ (rigid.T @ jac)  # what the registration cannot take up
    u, sv, vt = np.linalg.svd(free @ root, full_matrices=False)
    rank = sv > 1e-8 * sv[0] if len(sv) and sv[0] > 0 else np.zeros(len(sv), bool)
    kept = rank & (sv >= SEEN_FRACTION * np.median(sv[rank])) if rank.any() else rank
    weights = (u[:, kept].T @ residual.ravel()) / sv[kept]
    change = root @ vt[kept].T @ weights
    std = np.sqrt(np.clip(np.sum((root @ vt[kept].T) ** 2, axis=1), 0.0, None))
    changes = tuple(ParameterChange(layout.names[i], layout[i].unit, float(model_a.x[i]), float(model_b.x[i]),
                                    float(d), float(s)) for i, d, s in zip(common, change, std))
    dof = int(kept.sum())
    chi2 = float(weights @ weights)
    return changes, chi2, dof, float(stats.chi2.sf(chi2, dof)) if dof else 1.0


def _base_points(model: CalibratedModel, q: Array) -> Array:
    """Tool points (N, 3) mm in the model's robot base frame: its instrument registration undone."""
    return np.asarray((model.positions_mm(q) - model.translation_mm) @ model.rotation)


def _common_workspace(model_a: CalibratedModel, model_b: CalibratedModel, n_poses: int) -> Array:
    """``n_poses`` poses uniform over the intersection of the two calibrated ranges."""
    from .workspace import JointRange

    ranges = [m.calibrated_range for m in (model_a, model_b) if m.calibrated_range is not None]
    em = model_a.error_model
    lower = np.max([r.lower for r in ranges] + [em.lower_rad], axis=0)
    upper = np.min([r.upper for r in ranges] + [em.upper_rad], axis=0)
    upper = np.maximum(upper, lower)  # disjoint ranges: the poses sit on the common boundary
    return JointRange(lower, upper).sample(n_poses, seed=5)


def _position_change(model_a: CalibratedModel, model_b: CalibratedModel, q: Array) -> tuple[Array, float]:
    """(B's tool points aligned onto A's minus A's (N, 3) mm, the change's uncertainty u mm)."""
    from .estimation import register_points

    points_a, points_b = _base_points(model_a, q), _base_points(model_b, q)
    residual = register_points(points_b, points_a).apply(points_b) - points_a
    variance = (np.trace(model_a.position_covariance_mm2(q), axis1=1, axis2=2)
                + np.trace(model_b.position_covariance_mm2(q), axis1=1, axis2=2))
    return residual, rms(np.sqrt(variance))
