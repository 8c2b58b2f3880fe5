"""Measurement files: joint angles and measured tool positions, as CSV.

Format::

    # comment lines start with '#'
    q1,q2,...,qn,x,y,z
    0.1,0.2,...,0.6,1234.5,-20.25,310.0

One header row naming the n joints of the chain (in chain order) ``q1 .. qn`` and the
position columns ``x, y, z`` (or another registered instrument's columns: each
:class:`~identification.instruments.MeasurementModel` states its own and parses their
cells), optionally followed by ``payload_kg``, the mass the tool carries in that pose (kg,
>= 0; the compliance models of :mod:`identification.terms` bend the arm under it, the
geometric model ignores it); then one data row per pose. A point file may add, before
``payload_kg``, ``sigma_x_mm,sigma_y_mm,sigma_z_mm``: each row's standard error in mm
(``MeasurementSet.sigma_mm``; the fit weighs each row by them).
By default joint angles are in rad and positions in mm, in the instrument's frame; ``angle_unit="deg"`` and
``length_unit`` ("m", "dm", "cm", "in") read other units (they are converted here,
once). A prismatic joint's column is a length, in the same unit as the positions (mm by
default); given the joint types, it is converted to m, Pinocchio's configuration unit,
and the angle unit applies to revolute columns only. Row numbers in errors count data
rows, 1-based, and lines of the file.

The file is UTF-8 text, with or without the byte-order mark Excel's "CSV UTF-8" writes.
Cells are plain ASCII decimals (``-12.5``, ``1.2e-3``): no digit separators (``1_000``),
no other scripts' digits, no decimal commas; ``nan`` and ``inf`` are refused as not
finite. A file separated by semicolons or tabs (Excel in many European locales) is
refused with a message that says so.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
import select
import signal
import stat
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, ParameterError

if TYPE_CHECKING:
    from .instruments import MeasurementModel

__all__ = ["DataFileError", "JointTable", "MeasurementSet", "read_joint_table", "read_measurements",
           "write_measurements", "read_columns"]

log = logging.getLogger(__name__)

ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
LENGTH_UNITS = {"mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0, "in": 25.4}
"""Millimetres per unit of the position columns."""


_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
"""A plain ASCII decimal: what ``float()`` should accept here (it also takes ``1_0`` and
non-ASCII digits)."""
_NOT_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_SEPARATORS = {";": "semicolons", "\t": "tabs"}


class DataFileError(CalibrationError):
    """A measurement file that cannot be used, with where and why."""

    def __init__(self, path: str | Path, message: str, line: int | None = None, column: str | None = None):
        self.path, self.line, self.column = str(path), line, column
        where = self.path + (f", line {line}" if line else "") + (f", column {column}" if column else "")
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class MeasurementSet:
    """Poses and measured positions: ``q_rad`` (N, n), ``positions_mm`` (N, 3).

    ``q_rad`` is the chain's configuration as Pinocchio takes it: rad for a revolute
    joint, m for a prismatic one.
    """

    q_rad: NDArray[np.float64]
    positions_mm: NDArray[np.float64]
    source: str = "<memory>"
    lines: tuple[int, ...] = ()
    """File line of each data row (for messages)."""
    orientations_xyzw: NDArray[np.float64] | None = None
    """(N, 4) unit quaternions, scalar last, of a pose measurement (NaN rows: a pose whose
    orientation was not measured); None for points."""
    readings: NDArray[np.float64] | None = None
    """(N, k) the raw columns of an instrument other than a point or a pose (several
    reflectors: x1, y1, z1, ... mm; a camera: u1, v1, ... px; planes: the plane id), NaN
    where an entry was not seen; ``positions_mm`` is then NaN where it has no meaning."""
    kind: str = ""
    """The measurement kind when ``readings`` are given (``reflectors``, ``camera``, ``planes``)."""
    payload_kg: NDArray[np.float64] | None = None
    """(N,) mass on the tool per pose, kg; None when the file has no ``payload_kg`` column."""
    cameras: int = 1
    """Cameras of a camera file: 2 when camera 2's columns u1_cam2, v1_cam2, ... follow camera 1's."""
    sigma_mm: NDArray[np.float64] | None = None
    """(N, 3) each row's standard error of x, y, z in mm (a point file's ``sigma_x_mm,sigma_y_mm,
    sigma_z_mm``: the scatter of the samples a row averages over the square root of their
    number); None when the file has none."""

    def __post_init__(self) -> None:
        q, p = np.asarray(self.q_rad, float), np.asarray(self.positions_mm, float)
        if q.ndim != 2 or q.shape[0] < 1 or q.shape[1] < 1:
            raise DataFileError(self.source, f"joint data must be (N >= 1, n) values, got shape {q.shape}")
        if p.shape != (q.shape[0], 3):
            raise DataFileError(self.source, f"positions must be ({q.shape[0]}, 3), got shape {p.shape}")
        if self.readings is not None:
            readings = np.asarray(self.readings, float)
            if readings.ndim != 2 or len(readings) != len(q):
                raise DataFileError(self.source, f"readings must be ({len(q)}, k), got {readings.shape}")
            if np.isinf(readings).any():
                raise DataFileError(self.source, "a reading is infinite")
            object.__setattr__(self, "readings", readings)
        checked = ((q, "joint"),) if self.readings is not None else ((q, "joint"), (p, "position"))
        for values, label in checked:
            bad = np.argwhere(~np.isfinite(values))
            if bad.size:
                raise DataFileError(self.source, f"{label} value at data row {bad[0][0] + 1}, "
                                    f"column {bad[0][1] + 1} is not finite")
        object.__setattr__(self, "q_rad", q)
        object.__setattr__(self, "positions_mm", p)
        if self.orientations_xyzw is not None:
            quat = np.asarray(self.orientations_xyzw, float)
            if quat.shape != (q.shape[0], 4):
                raise DataFileError(self.source, f"orientations must be ({q.shape[0]}, 4) quaternions "
                                    f"(x, y, z, w), got shape {quat.shape}")
            norm = np.linalg.norm(quat, axis=1)
            off = np.flatnonzero(~np.isnan(norm) & (~np.isfinite(norm) | (np.abs(norm - 1.0) > 1e-6)))
            if off.size:
                raise DataFileError(self.source, f"the quaternion at data row {off[0] + 1} is not a unit "
                                    f"quaternion (norm {norm[off[0]]:.6g})")
            object.__setattr__(self, "orientations_xyzw", quat)
        if self.payload_kg is not None:
            payload = np.asarray(self.payload_kg, float)
            if payload.shape != (q.shape[0],):
                raise DataFileError(self.source, f"payload_kg must be ({q.shape[0]},), got shape "
                                    f"{payload.shape}", column="payload_kg")
            wrong = np.flatnonzero(~np.isfinite(payload) | (payload < 0))
            if wrong.size:
                raise DataFileError(self.source, f"payload_kg at data row {wrong[0] + 1} is "
                                    f"{payload[wrong[0]]:.6g}: a mass in kg >= 0", column="payload_kg")
            object.__setattr__(self, "payload_kg", payload)
        if self.sigma_mm is not None:
            self._check_sigma(np.asarray(self.sigma_mm, float))

    def _check_sigma(self, sigma: NDArray[np.float64]) -> None:
        """Per-row standard errors: (N, 3), finite and > 0, named by row and column when not."""
        if sigma.shape != (len(self.q_rad), 3):
            raise DataFileError(self.source, f"sigma_mm must be ({len(self.q_rad)}, 3), got shape "
                                f"{sigma.shape}")
        bad = np.argwhere(~np.isfinite(sigma) | (sigma < MIN_SIGMA_MM) | (sigma > MAX_POSITION_MM))
        if bad.size:
            row, col = int(bad[0][0]), int(bad[0][1])
            raise DataFileError(self.source, f"sigma_{'xyz'[col]}_mm at data row {row + 1} is "
                                f"{sigma[row, col]:.6g}: a standard error in mm > 0, from {MIN_SIGMA_MM:g} "
                                f"to {MAX_POSITION_MM:g} (the fit weighs a row by 1/sigma^2)",
                                line=self.lines[row] if self.lines else None, column=f"sigma_{'xyz'[col]}_mm")
        object.__setattr__(self, "sigma_mm", sigma)

    def __len__(self) -> int:
        return len(self.q_rad)

    @property
    def measurement_kind(self) -> str:
        """``pose`` when orientations were measured, the instrument's ``kind`` for other
        readings, else ``point``."""
        if self.kind:
            return self.kind
        return "point" if self.orientations_xyzw is None else "pose"

    def subset(self, rows: slice | Sequence[int] | NDArray[np.intp] | NDArray[np.bool_]) -> MeasurementSet:
        """The rows ``rows`` (indices or a boolean mask), with their file lines (a slice, as
        every block of poses is: the tuple's own slice, not a loop over 200,000 lines)."""
        index = np.arange(len(self))[rows]
        lines = () if not self.lines else (
            self.lines[rows] if isinstance(rows, slice) else tuple(self.lines[i] for i in index))
        return MeasurementSet(
            self.q_rad[index], self.positions_mm[index], self.source, lines,
            None if self.orientations_xyzw is None else self.orientations_xyzw[index],
            None if self.readings is None else self.readings[index],
            self.kind,
            None if self.payload_kg is None else self.payload_kg[index],
            self.cameras,
            None if self.sigma_mm is None else self.sigma_mm[index],
        )

    @property
    def n_joints(self) -> int:
        return self.q_rad.shape[1]


QUATERNION_TOLERANCE = 1e-3
"""A quaternion whose norm is this close to 1 is normalised (printed digits); further: refused."""


def _instruments() -> dict[str, type[MeasurementModel]]:
    """The registered instruments (:data:`identification.instruments.MEASUREMENT_MODELS`): each
    states its own columns (``MeasurementModel.columns``) and how its cells are read (``parse``).
    Imported when a file is read or written, not with this module: the instruments' files sit
    on the data types here."""
    from .instruments import MEASUREMENT_MODELS

    return MEASUREMENT_MODELS


def expected_header(n_joints: int, kind: str = "point", count: int = 1, cameras: int = 1) -> list[str]:
    """q1..qn and the columns of instrument ``kind`` (``count`` targets, ``cameras`` cameras)."""
    return _instruments()[kind].columns(n_joints, count, cameras)


PAYLOAD_COLUMN = "payload_kg"
"""The optional last column: the tool's payload in that pose, kg."""


def _header_kind(names: list[str]) -> tuple[int, str, int] | None:
    """(number of joints, measurement kind, cameras) of a header, or None if it is not one we read
    (an optional last ``payload_kg`` column aside)."""
    if names and names[-1] == PAYLOAD_COLUMN:
        names = names[:-1]
    n = sum(1 for name in names if re.fullmatch(r"q[0-9]+", name))
    if n < 1:
        return None
    for kind, instrument in _instruments().items():
        optional = len(instrument.optional_columns)
        if optional and names[-optional:] == list(instrument.optional_columns):
            if names[:-optional] == instrument.columns(n, 1, 1):
                return n, kind, 1
        for count, cameras in instrument.header_sizes(len(names) - n):
            if names == instrument.columns(n, count, cameras):
                return n, kind, cameras
    return None


def read_measurements(
    path: str | Path,
    n_joints: int | None = None,
    angle_unit: str = "rad",
    length_unit: str = "mm",
    joint_types: tuple[str, ...] | None = None,
) -> MeasurementSet:
    """Read a measurement CSV; ``n_joints`` (if given) must match the header.

    The header names the measurement: ``q1..qn,x,y,z`` (a point) or
    ``q1..qn,x,y,z,qx,qy,qz,qw`` (a pose; quaternions within 1e-3 of unit norm are
    normalised, others refused with their row). ``joint_types`` ("revolute" /
    "prismatic" per column, default all revolute) decides which columns are angles and
    which are lengths (module docstring).
    """
    path = Path(path)
    if angle_unit not in ANGLE_UNITS:
        raise ParameterError(f"angle unit must be one of {sorted(ANGLE_UNITS)}, got {angle_unit!r}")
    if length_unit not in LENGTH_UNITS:
        raise ParameterError(f"length unit must be one of {sorted(LENGTH_UNITS)}, got {length_unit!r}")
    text = _read_text(path)
    rows = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise DataFileError(path, "the file is empty (no header, no data)")
    header_line, header = rows[0]
    names = [c.strip() for c in header.split(",")]
    found = _header_kind(names)
    if found is None:
        _refuse_other_separators(path, header_line, header, [line for _, line in rows[1:]])
        raise DataFileError(
            path,
            f"header must be q1,...,qn,x,y,z (a point), q1,...,qn,x,y,z,qx,qy,qz,qw (a pose), "
            f"q1,...,qn,x1,y1,z1,x2,y2,z2,... (several reflectors), "
            f"q1,...,qn,u1,v1,...[,u1_cam2,v1_cam2,...] (one or two cameras) "
            f"or q1,...,qn,plane (plane touches), optionally followed by {PAYLOAD_COLUMN}; "
            f"got {header.strip()!r}",
            line=header_line,
        )
    n, kind, cameras = found
    if n_joints is not None and n != n_joints:
        raise DataFileError(
            path,
            f"the header names {n} joints but the robot's chain has {n_joints}: "
            f"expected {','.join([f'q{i + 1}' for i in range(n_joints)] + names[n:])}",
            line=header_line,
        )
    if len(rows) == 1:
        raise DataFileError(path, "the file has a header but no data rows")
    instrument = _instruments()[kind]
    values = _cells(path, names, rows[1:], n, instrument.optional_groups(names[n:]),
                    blank_rows=kind == "camera")
    values, lines = _without_blank_rows(path, kind, names, values, tuple(number for number, _ in rows[1:]), n)
    payload = None
    if names[-1] == PAYLOAD_COLUMN:
        payload, values = values[:, -1], values[:, :-1]
        negative = np.flatnonzero(payload < 0)
        if negative.size:
            i = int(negative[0])
            raise DataFileError(path, f"{payload[i]:.6g} is not a payload (data row {i + 1}): a mass "
                                "in kg >= 0", line=lines[i], column=PAYLOAD_COLUMN)
    q_rad = values[:, :n] * joint_factors(joint_types or ("revolute",) * n, angle_unit, length_unit)
    fields = instrument.parse(str(path), values[:, n:], lines, LENGTH_UNITS[length_unit])
    if "readings" in fields:  # an instrument's own readings: no tool position
        fields = {"positions_mm": np.full((len(q_rad), 3), np.nan), "cameras": cameras, **fields}
    return MeasurementSet(q_rad=q_rad, source=str(path), lines=lines, payload_kg=payload, **fields)


def _cells(path: Path, names: list[str], rows: list[tuple[int, str]], n: int = 0,
           groups: Sequence[Sequence[int]] = (), blank_rows: bool = False) -> np.ndarray:
    """The numbers of data ``rows`` ((file line, text) pairs) under the header ``names``:
    one clear error naming the line, row and column for a cell that is not a plain decimal.
    ``groups`` (column indices after the ``n`` joint columns) may be left empty together
    (an unseen target, a pose's orientation): NaN. ``blank_rows``: every group of a row may
    be empty (an image in which no target was found)."""
    width = len(names)
    plain = _plain_row(width)
    values = np.empty((len(rows), width))
    plain_rows: list[int] = []
    for r, (number, line) in enumerate(rows):
        if plain.fullmatch(line):  # the usual row, every cell a plain decimal: one match, no checks
            plain_rows.append(r)
            continue
        cells = line.split(",")
        if len(cells) != width:
            hint = next((f" (separated by {name}? cells must be separated by commas)"
                         for sep, name in _SEPARATORS.items() if sep in line), "")
            if not hint and len(cells) > width:
                hint = " (decimal commas? numbers must use '.')"
            raise DataFileError(
                path, f"expected {width} cells, found {len(cells)} (data row {r + 1}){hint}", line=number
            )
        empty = [c for c, cell in enumerate(cells) if not cell.strip(" \t")]
        _check_empty(path, number, r, names, n, empty, groups, blank_rows)
        for c, cell in enumerate(cells):
            cell = cell.strip(" \t")
            if not cell and groups:
                values[r, c] = np.nan
                continue
            if _NOT_FINITE.fullmatch(cell):
                raise DataFileError(
                    path, f"{cell} is not a finite number (data row {r + 1})",
                    line=number, column=names[c],
                )
            if not _NUMBER.fullmatch(cell):
                raise DataFileError(
                    path, f"{cell!r} is not a number (data row {r + 1}): cells are plain decimals "
                    "such as -12.5 or 1.2e-3", line=number, column=names[c],
                )
            values[r, c] = float(cell)
    if plain_rows:
        values[plain_rows] = _plain_numbers([rows[r][1] for r in plain_rows], width)
    return values


def _plain_numbers(lines: list[str], width: int) -> np.ndarray:
    """Rows that :func:`_plain_row` matched, as an (N, width) array: numpy's text reader,
    whose conversion is Python's ``float()`` (``PyOS_string_to_double``, blanks around a
    number allowed), so the same doubles as a ``float()`` per cell, 3x faster at 100,000 rows."""
    return np.loadtxt(lines, delimiter=",", dtype=np.float64, ndmin=2, comments=None,
                      encoding=None).reshape(len(lines), width)


@functools.cache
def _plain_row(width: int) -> re.Pattern[str]:
    """A row of ``width`` plain decimals separated by commas, blanks around them allowed."""
    cell = rf"[ \t]*{_NUMBER.pattern}[ \t]*"
    return re.compile(rf"{cell}(?:,{cell}){{{width - 1}}}")


def _check_empty(path: Path, line: int, row: int, names: list[str], n: int, empty: list[int],
                 groups: Sequence[Sequence[int]], blank_rows: bool = False) -> None:
    """Refuse an empty cell unless its whole group is empty (a target not seen, a pose
    without orientation), and a row that saw nothing (unless ``blank_rows``)."""
    if not empty or not groups:  # no cell of this kind may be empty: the number check says so
        return
    for c in empty:
        group = next((g for g in groups if c - n in g), None)
        if group is None:
            raise DataFileError(path, f"empty cell (data row {row + 1}): only a whole unseen target "
                                "or a pose's whole orientation may be left empty", line=line,
                                column=names[c])
        missing = [names[n + g] for g in group if n + g not in empty]
        if missing:
            raise DataFileError(path, f"empty cell (data row {row + 1}) beside {', '.join(missing)}: "
                                "leave all of a target's (or an orientation's) cells empty, or none",
                                line=line, column=names[c])
    if groups and all(n + g in empty for group in groups for g in group) and len(groups) > 1 \
            and not blank_rows:
        raise DataFileError(path, f"data row {row + 1} saw no target: every cell after the joints is "
                            "empty", line=line)


def _without_blank_rows(path: Path, kind: str, names: list[str], values: np.ndarray, lines: tuple[int, ...],
                        n: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """A camera file's rows without the ones whose every pixel cell is empty (an image in which
    ``detect`` found no target keeps its row): they hold no reading. A file of such rows only
    is refused. Other kinds' rows as they are."""
    if kind != "camera":
        return values, lines
    pixels = slice(n, len(names) - (names[-1] == PAYLOAD_COLUMN))
    blank = np.isnan(values[:, pixels]).all(axis=1)
    if blank.all():
        raise DataFileError(path, "no data row holds a pixel: every cell after the joints is empty")
    if blank.any():
        log.info("%s: %d row(s) without a pixel (lines %s) left out", path, int(blank.sum()),
                 ", ".join(str(lines[i]) for i in np.flatnonzero(blank)[:5]))
    return values[~blank], tuple(line for line, b in zip(lines, blank) if not b)


MAX_POSITION_MM = 1e7
"""No instrument measures a point 10 km away (nor does a prismatic joint travel that far, nor
is a calibration's number of mm beyond it)."""

MIN_SIGMA_MM = 1e-100
"""A stated standard error below this is a glitch: below about 1e-154 mm its inverse square
(the row's weight) overflows, and the fit's linear algebra failed (no instrument resolves
1e-12 mm; a scatter of identical float samples is above 1e-20)."""

MAX_PLANE_ID = 1e6
"""Plane ids are small whole numbers (a 1e308 one overflowed numpy's integers)."""


def check_plane_ids(path: str | Path, ids: np.ndarray, lines: tuple[int, ...]) -> None:
    bad = np.flatnonzero((ids != np.round(ids)) | (ids < 0) | (ids > MAX_PLANE_ID))
    if bad.size:
        i = int(bad[0])
        raise DataFileError(path, f"the plane id of data row {i + 1} is {ids[i]:g}: plane ids are "
                            f"whole numbers from 0 to {MAX_PLANE_ID:g}", line=lines[i], column="plane")


def read_columns(path: str | Path, columns: list[str], what: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """The numbers of a CSV whose header is exactly ``columns`` (``#`` lines are comments):
    (N, len(columns)) values and the file line of each row; ``what`` names the file's kind
    in messages ("targets", "poses"). Cells as in a measurement file."""
    path = Path(path)
    rows = [(number, line) for number, line in enumerate(_read_text(path).splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise DataFileError(path, f"the file is empty (no header, no {what})")
    header_line, header = rows[0]
    names = [c.strip() for c in header.split(",")]
    if names != columns:
        separated = next((name for sep, name in _SEPARATORS.items() if sep in header), None)
        hint = f" (separated by {separated}? cells must be separated by commas)" if separated else ""
        raise DataFileError(path, f"the header of a {what} file must be {','.join(columns)}; got "
                            f"{header.strip()!r}{hint}", line=header_line)
    if len(rows) == 1:
        raise DataFileError(path, f"the file has a header but no {what}")
    return _cells(path, names, rows[1:]), tuple(number for number, _ in rows[1:])


@dataclass(frozen=True)
class JointTable:
    """Joint configurations to predict at: ``q_rad`` (N, n), optional ``payload_kg`` (N,)."""

    q_rad: NDArray[np.float64]
    payload_kg: NDArray[np.float64] | None
    source: str
    lines: tuple[int, ...]


def read_joint_table(path: str | Path, n_joints: int, angle_unit: str = "rad",
                     joint_types: tuple[str, ...] | None = None) -> JointTable:
    """Read a CSV of poses to predict: header ``q1..qn`` and optionally ``payload_kg``.

    The same cells as :func:`read_measurements` (plain decimals, commas, UTF-8); a
    prismatic joint's column in mm. Errors name the file, line and column.
    """
    path = Path(path)
    if angle_unit not in ANGLE_UNITS:
        raise ParameterError(f"angle unit must be one of {sorted(ANGLE_UNITS)}, got {angle_unit!r}")
    rows = [(number, line) for number, line in enumerate(_read_text(path).splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise DataFileError(path, "the file is empty (no header, no data)")
    header_line, header = rows[0]
    names = [c.strip() for c in header.split(",")]
    joints = [f"q{i + 1}" for i in range(n_joints)]
    if names not in (joints, joints + [PAYLOAD_COLUMN]):
        raise DataFileError(path, f"header must be {','.join(joints)} (and optionally {PAYLOAD_COLUMN}) "
                            f"for this robot's {n_joints} joints; got {header.strip()!r}", line=header_line)
    if len(rows) == 1:
        raise DataFileError(path, "the file has a header but no data rows")
    values = _cells(path, names, rows[1:])
    lines = tuple(number for number, _ in rows[1:])
    payload = values[:, n_joints] if len(names) > n_joints else None
    if payload is not None and (payload < 0).any():
        i = int(np.flatnonzero(payload < 0)[0])
        raise DataFileError(path, f"{payload[i]:.6g} is not a payload (data row {i + 1}): a mass in kg >= 0",
                            line=lines[i], column=PAYLOAD_COLUMN)
    q = values[:, :n_joints] * joint_factors(joint_types or ("revolute",) * n_joints, angle_unit)
    return JointTable(q, payload, str(path), lines)


def unit_quaternions(path: str | Path, xyzw: NDArray[np.float64],
                     lines: tuple[int, ...]) -> NDArray[np.float64]:
    """Unit quaternions from the file's columns; a norm off 1 by more than printed digits
    can explain is refused with its row."""
    with np.errstate(over="ignore"):  # a 1e308 cell: norm inf, refused below
        norm = np.linalg.norm(xyzw, axis=1)
    off = np.flatnonzero(~np.isnan(norm) & (np.abs(norm - 1.0) > QUATERNION_TOLERANCE))
    if off.size:
        i = int(off[0])
        raise DataFileError(path, f"the quaternion qx,qy,qz,qw of data row {i + 1} has norm "
                            f"{norm[i]:.6g}, not 1: write unit quaternions (scalar last, x y z w)",
                            line=lines[i], column="qw")
    return xyzw / norm[:, None]


def _read_bytes(path: Path) -> bytes:
    """The file's bytes; a pipe or FIFO (``calibrate <(ssh robot cat data.csv)``) as its
    writer sends them, answering Ctrl-C and SIGTERM at once.

    CPython runs a signal's handler between bytecodes, and ``read()`` of a whole pipe
    (``FileIO.readall``) stays in C until the end of the input: a signal that arrives
    with data (the usual case while a writer streams) waits for the writer to finish,
    forever if it stalls. So a stream is read a chunk at a time, each wait a ``select()``
    on it and on a wakeup pipe (``signal.set_wakeup_fd``) that a signal writes to at any
    moment: the wait ends, and the handler runs (KeyboardInterrupt: nothing is written).
    """
    with path.open("rb") as f:
        if stat.S_ISREG(os.fstat(f.fileno()).st_mode) or os.name == "nt":  # select: sockets only there
            return f.read()
        wake_r, wake_w = os.pipe()
        try:
            for fd in (wake_r, wake_w):
                os.set_blocking(fd, False)
            try:
                previous = signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
            except ValueError:  # not the main thread, where signal handlers do not run
                previous = None
            try:
                chunks: list[bytes] = []
                while True:
                    readable, _, _ = select.select([f.fileno(), wake_r], [], [])
                    if wake_r in readable:  # a signal whose handler returned: read on
                        os.read(wake_r, 512)
                    if f.fileno() in readable:
                        chunk = os.read(f.fileno(), 1 << 20)
                        if not chunk:
                            return b"".join(chunks)
                        chunks.append(chunk)
            finally:
                if previous is not None:
                    signal.set_wakeup_fd(previous)
        finally:
            os.close(wake_r)
            os.close(wake_w)


def _read_text(path: Path) -> str:
    """The file as text: UTF-8, a leading byte-order mark (Excel's "CSV UTF-8") dropped."""
    try:
        raw = _read_bytes(path)
    except FileNotFoundError as err:
        raise DataFileError(path, "no such file") from err
    except OSError as err:
        raise DataFileError(path, f"cannot read it ({err.__class__.__name__}: {err.strerror})") from err
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise DataFileError(path, "the file is UTF-16 text: save it as CSV UTF-8 (or plain CSV)")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise DataFileError(path, f"byte 0x{raw[err.start]:02x} is not UTF-8 text: save the file as "
                            "CSV UTF-8 (or plain CSV)", line=line) from None


def _refuse_other_separators(path: Path, header_line: int, header: str, data: list[str]) -> None:
    """Name the separator of a file whose header is right but for it (Excel in European locales
    separates by ';' and writes decimal commas)."""
    for sep, name in _SEPARATORS.items():
        names = [c.strip() for c in header.split(sep)]
        if len(names) > 3 and names == expected_header(len(names) - 3):
            commas = any("," in line for line in data[:20])
            raise DataFileError(
                path, f"the columns are separated by {name} ({sep!r}), not commas"
                + (", and the numbers have decimal commas" if commas else "")
                + ": save it as comma-separated values with '.' decimals", line=header_line)


def joint_factors(joint_types: Sequence[str], angle_unit: str = "rad",
                  length_unit: str = "mm") -> NDArray[np.float64]:
    """Per joint column, the factor from the file's unit to Pinocchio's (rad, or m)."""
    return np.array([ANGLE_UNITS[angle_unit] if kind == "revolute" else LENGTH_UNITS[length_unit] / 1000.0
                     for kind in joint_types])


def format_measurements(
    q_rad: NDArray[np.float64], positions_mm: NDArray[np.float64], comment: str = "",
    joint_types: Sequence[str] | None = None,
    orientations_xyzw: NDArray[np.float64] | None = None, payload_kg: NDArray[np.float64] | None = None,
    sigma_mm: NDArray[np.float64] | None = None,
) -> str:
    """CSV text in the default units (rad, mm; a prismatic joint's column in mm); a pose's
    quaternion columns follow the position when ``orientations_xyzw`` is given, a point's
    ``sigma_x_mm,sigma_y_mm,sigma_z_mm`` when ``sigma_mm`` is, and the ``payload_kg`` column
    comes last when ``payload_kg`` is."""
    kind = "point" if orientations_xyzw is None else "pose"
    instrument = _instruments()[kind]
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append(",".join(expected_header(q_rad.shape[1], kind)
                          + (list(instrument.optional_columns) if sigma_mm is not None else [])
                          + ([PAYLOAD_COLUMN] if payload_kg is not None else [])))
    q_file = q_rad / joint_factors(joint_types or ("revolute",) * q_rad.shape[1])
    measured = positions_mm if orientations_xyzw is None else np.hstack([positions_mm, orientations_xyzw])
    if sigma_mm is not None:
        if orientations_xyzw is not None:
            raise ParameterError("per-row sigma columns are a point file's, not a pose file's")
        measured = np.hstack([measured, sigma_mm])
    if payload_kg is not None:
        measured = np.hstack([measured, np.reshape(payload_kg, (-1, 1))])
    for q, p in zip(q_file, measured):
        lines.append(",".join(repr(float(v)) for v in (*q, *p)))
    return "\n".join(lines) + "\n"


def format_readings(data: MeasurementSet, comment: str = "", joint_types: Sequence[str] | None = None) -> str:
    """CSV text of an instrument's readings (several reflectors, a camera, planes): an
    unseen entry is an empty cell; a plane id is written as a whole number."""
    if data.readings is None:
        raise ParameterError(f"{data.source}: no instrument readings to write")
    kind, width = data.kind, data.readings.shape[1]
    instrument = _instruments()[kind]
    count = width // len(instrument.reading_columns) // data.cameras if instrument.numbered else 1
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append(",".join(expected_header(data.n_joints, kind, count, data.cameras)))
    q_file = data.q_rad / joint_factors(joint_types or ("revolute",) * data.n_joints)
    for q, reading in zip(q_file, data.readings):
        cells = [repr(float(v)) for v in q]
        cells += ["" if np.isnan(v) else str(int(v)) if instrument.whole_readings else repr(float(v))
                  for v in reading]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def write_measurements(path: str | Path, data: MeasurementSet, comment: str = "",
                       joint_types: Sequence[str] | None = None) -> None:
    if data.readings is not None:
        Path(path).write_text(format_readings(data, comment, joint_types))
        return
    quats = data.orientations_xyzw
    text = format_measurements(data.q_rad, data.positions_mm, comment, joint_types, quats, data.payload_kg,
                               data.sigma_mm)
    if quats is not None:  # a pose row without orientation: its four cells empty
        text = text.replace("nan", "")
    Path(path).write_text(text)
