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
(``MeasurementSet.sigma``; the fit weighs each row by them).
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

A file read is a :class:`MeasurementSet`: the joints and one observation matrix, the
instrument's columns by name (whatever the instrument: it is the registered kind's
``parse`` that turns cells into observations), with each row's file line, payload and
stated standard errors; :func:`write_measurements` writes any kind back.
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
from collections.abc import MutableMapping, Sequence
from dataclasses import KW_ONLY, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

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


@dataclass(frozen=True, eq=False)
class MeasurementSet:
    """Poses and what an instrument measured in each: ``q_rad`` (N, n), ``observations`` (N, k).

    ``q_rad`` is the chain's configuration as Pinocchio takes it: rad for a revolute
    joint, m for a prismatic one. ``observations`` are the measured columns of the
    instrument ``kind`` (``columns``: its file's columns after q1..qn), in its units (a
    length in mm, converted once from the file's; a quaternion, a pixel, a plane id as
    written), NaN where an entry was not seen. What the columns mean is the instrument's
    (:class:`~identification.instruments.MeasurementModel`); the views below read them by
    name: ``positions_mm`` (a point's or a pose's x, y, z), ``orientations_xyzw`` (a pose's
    quaternion), ``readings`` (another instrument's columns), ``cameras``.

    A point set is ``MeasurementSet(q_rad, positions_mm)``; a pose set
    :meth:`MeasurementSet.poses`; another instrument's
    ``MeasurementSet(q_rad, readings, kind="reflectors")``.
    """

    q_rad: NDArray[np.float64]
    observations: NDArray[np.float64]
    source: str = "<memory>"
    lines: tuple[int, ...] = ()
    """File line of each data row (for messages)."""
    _: KW_ONLY
    kind: str = "point"
    """The registered instrument whose columns these are (``point``, ``pose``, ``reflectors``...)."""
    columns: tuple[str, ...] = ()
    """The observation columns' names; by default the kind's for their number (one camera)."""
    payload_kg: NDArray[np.float64] | None = None
    """(N,) mass on the tool per pose, kg; None when the file has no ``payload_kg`` column."""
    sigma: NDArray[np.float64] | None = None
    """(N, k) each row's standard error of each observation column, in its unit (a point file's
    ``sigma_x_mm,sigma_y_mm,sigma_z_mm``: the scatter of the samples a row averages over the
    square root of their number); None when the file has none."""

    def __post_init__(self) -> None:
        q, observed = np.asarray(self.q_rad, float), np.asarray(self.observations, float)
        if q.ndim != 2 or q.shape[0] < 1 or q.shape[1] < 1:
            raise DataFileError(self.source, f"joint data must be (N >= 1, n) values, got shape {q.shape}")
        object.__setattr__(self, "q_rad", q)
        object.__setattr__(self, "observations", observed)
        object.__setattr__(self, "columns", self._checked_columns(observed))
        joints = [f"q{j + 1}" for j in range(q.shape[1])]
        self._refuse(~np.isfinite(q), joints, "joint value", "is not finite")
        xyz = self.values("x", "y", "z")
        if xyz is not None:  # a tool point is always seen
            self._refuse(~np.isfinite(xyz), ["x", "y", "z"], "position value", "is not finite")
        self._check_quaternions()
        self._refuse(np.isinf(observed), self.columns, "reading", "is infinite")
        if self.payload_kg is not None:
            self._check_payload(np.asarray(self.payload_kg, float))
        if self.sigma is not None:
            self._check_sigma(np.asarray(self.sigma, float))

    def _checked_columns(self, observed: NDArray[np.float64]) -> tuple[str, ...]:
        """The observations' column names, as given or the kind's for their number; the shape
        (N, k) checked against them."""
        n, instrument = len(self.q_rad), self.instrument_class
        columns = self.columns
        if not columns and observed.ndim == 2 and len(observed) == n:
            sizes = instrument.header_sizes(observed.shape[1])
            columns = tuple(instrument.columns(0, *sizes[0])) if sizes else ()
        if observed.shape != (n, len(columns)) or not columns:
            names, width = ",".join(columns), str(len(columns))
            if not columns:  # numbered targets: any number of them
                names = ",".join(instrument.columns(0)) + ("..." if instrument.numbered else "")
                width = "k" if instrument.numbered else str(len(instrument.reading_columns))
            raise DataFileError(self.source, f"{self.kind} observations must be ({n}, {width}) values "
                                f"({names}), got shape {observed.shape}")
        return tuple(columns)

    def _line(self, row: int) -> int | None:
        return self.lines[row] if self.lines else None

    def _refuse(self, bad: NDArray[np.bool_], names: Sequence[str], what: str, why: str) -> None:
        """Refuse the first True entry of ``bad`` (N, k), naming its row, file line and column."""
        where = np.argwhere(bad)
        if where.size:
            row, col = int(where[0][0]), int(where[0][1])
            raise DataFileError(self.source, f"{what} at data row {row + 1} {why}", line=self._line(row),
                                column=names[col])

    def _check_quaternions(self) -> None:
        """A pose's quaternions: unit (a row not measured: NaN)."""
        quat = self.values("qx", "qy", "qz", "qw")
        if quat is None:
            return
        norm = np.linalg.norm(quat, axis=1)
        off = np.flatnonzero(~np.isnan(norm) & (~np.isfinite(norm) | (np.abs(norm - 1.0) > 1e-6)))
        if off.size:
            raise DataFileError(self.source, f"the quaternion at data row {off[0] + 1} is not a unit "
                                f"quaternion (norm {norm[off[0]]:.6g})", line=self._line(int(off[0])),
                                column="qw")

    def _check_payload(self, payload: NDArray[np.float64]) -> None:
        if payload.shape != (len(self.q_rad),):
            raise DataFileError(self.source, f"payload_kg must be ({len(self.q_rad)},), got shape "
                                f"{payload.shape}", column="payload_kg")
        wrong = np.flatnonzero(~np.isfinite(payload) | (payload < 0))
        if wrong.size:
            raise DataFileError(self.source, f"payload_kg at data row {wrong[0] + 1} is "
                                f"{payload[wrong[0]]:.6g}: a mass in kg >= 0", line=self._line(int(wrong[0])),
                                column="payload_kg")
        object.__setattr__(self, "payload_kg", payload)

    def _check_sigma(self, sigma: NDArray[np.float64]) -> None:
        """Per-row standard errors: (N, k), finite and > 0, named by row and column when not."""
        if sigma.shape != self.observations.shape:
            raise DataFileError(self.source, f"sigma must be {self.observations.shape} (one per "
                                f"observation), got shape {sigma.shape}")
        bad = np.argwhere(~np.isfinite(sigma) | (sigma < MIN_SIGMA_MM) | (sigma > MAX_POSITION_MM))
        if bad.size:
            row, col = int(bad[0][0]), int(bad[0][1])
            name = self.sigma_columns[col]
            unit = " in mm" if name.endswith("_mm") else ""
            raise DataFileError(self.source, f"{name} at data row {row + 1} is {sigma[row, col]:.6g}: "
                                f"a standard error{unit} > 0, from {MIN_SIGMA_MM:g} to {MAX_POSITION_MM:g} "
                                "(the fit weighs a row by 1/sigma^2)",
                                line=self._line(row), column=name)
        object.__setattr__(self, "sigma", sigma)

    @classmethod
    def poses(cls, q_rad: ArrayLike, positions_mm: ArrayLike, orientations_xyzw: ArrayLike,
              source: str = "<memory>", lines: tuple[int, ...] = (),
              payload_kg: NDArray[np.float64] | None = None) -> MeasurementSet:
        """A pose instrument's set: the tool point (N, 3) mm and the tool frame's orientation
        (N, 4) unit quaternions, scalar last (a NaN row: a pose whose orientation was not
        measured)."""
        p, quat = np.asarray(positions_mm, float), np.asarray(orientations_xyzw, float)
        if quat.ndim != 2 or quat.shape != (len(p), 4):
            raise DataFileError(source, f"orientations must be ({len(p)}, 4) quaternions "
                                f"(x, y, z, w), got shape {quat.shape}")
        return cls(np.asarray(q_rad, float), np.hstack([p, quat]), source, lines, kind="pose",
                   payload_kg=payload_kg)

    def __len__(self) -> int:
        return len(self.q_rad)

    @property
    def instrument_class(self) -> type[MeasurementModel]:
        """The registered instrument of ``kind``, which says what the columns mean."""
        instruments = _instruments()
        if self.kind not in instruments:
            raise ParameterError(f"unknown measurement {self.kind!r}; known: {', '.join(instruments)}")
        return instruments[self.kind]

    @property
    def measurement_kind(self) -> str:
        """The instrument's ``kind`` (``point``, ``pose``, ``reflectors``...)."""
        return self.kind

    def values(self, *names: str) -> NDArray[np.float64] | None:
        """The observation columns ``names``, (N, len(names)), or None when the set has not all
        of them (``observations`` itself when they are all its columns, a view when they are
        side by side)."""
        if not all(name in self.columns for name in names):
            return None
        if names == self.columns:
            return self.observations
        index = [self.columns.index(name) for name in names]
        if index == list(range(index[0], index[0] + len(index))):
            return self.observations[:, index[0]:index[0] + len(index)]
        return self.observations[:, index]

    @functools.cached_property
    def positions_mm(self) -> NDArray[np.float64]:
        """(N, 3) the tool point of a point or a pose set (its x, y, z columns), mm; NaN for
        another instrument's readings (several reflectors' x1, y1, z1, ...)."""
        xyz = self.values("x", "y", "z")
        if xyz is None:
            return np.full((len(self), 3), np.nan)
        return xyz if xyz is self.observations else np.ascontiguousarray(xyz)  # a pose's: a copy

    @functools.cached_property
    def orientations_xyzw(self) -> NDArray[np.float64] | None:
        """(N, 4) a pose set's unit quaternions, scalar last (NaN rows: a pose whose orientation
        was not measured); None for another instrument's."""
        quat = self.values("qx", "qy", "qz", "qw")
        return None if quat is None else np.ascontiguousarray(quat)

    @property
    def readings(self) -> NDArray[np.float64] | None:
        """(N, k) the observations of an instrument other than a point or a pose (several
        reflectors: x1, y1, z1, ... mm; a camera: u1, v1, ... px; planes: the plane id); None
        for a point's or a pose's, whose columns are the tool point's (``tool_points``)."""
        return None if self.instrument_class.tool_points else self.observations

    @property
    def cameras(self) -> int:
        """Cameras of a camera set: 2 when camera 2's columns u1_cam2, v1_cam2, ... follow camera 1's."""
        return 2 if any(name.endswith("_cam2") for name in self.columns) else 1

    @property
    def sigma_columns(self) -> tuple[str, ...]:
        """The names of ``sigma``'s columns: the instrument's optional columns (a point's
        ``sigma_x_mm``, ...), else ``sigma_<column>``."""
        stated = self.instrument_class.optional_columns
        if len(stated) == len(self.columns):
            return tuple(stated)
        return tuple(f"sigma_{c}" for c in self.columns)

    def subset(self, rows: slice | Sequence[int] | NDArray[np.intp] | NDArray[np.bool_]) -> MeasurementSet:
        """The rows ``rows`` (indices or a boolean mask), with their file lines (a slice, as
        every block of poses is: the tuple's own slice, not a loop over 200,000 lines)."""
        if isinstance(rows, slice):  # copies of the block, without an index of every row
            def take(a: NDArray[np.float64]) -> NDArray[np.float64]:
                return a[rows].copy()
            lines = self.lines[rows]
        else:
            index = np.arange(len(self))[rows]

            def take(a: NDArray[np.float64]) -> NDArray[np.float64]:
                return a[index]
            lines = () if not self.lines else tuple(self.lines[i] for i in index)
        return MeasurementSet(
            take(self.q_rad), take(self.observations), self.source, lines, kind=self.kind,
            columns=self.columns, payload_kg=None if self.payload_kg is None else take(self.payload_kg),
            sigma=None if self.sigma is None else take(self.sigma),
        )

    @property
    def n_joints(self) -> int:
        return self.q_rad.shape[1]


QUATERNION_TOLERANCE = 1e-3
"""A quaternion whose norm is this close to 1 is normalised (printed digits); further: refused."""


def _instruments() -> MutableMapping[str, type[MeasurementModel]]:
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


def _header_kind(names: list[str]) -> tuple[int, str] | None:
    """(number of joints, measurement kind) of a header, or None if it is not one we read (an
    optional last ``payload_kg`` column aside)."""
    if names and names[-1] == PAYLOAD_COLUMN:
        names = names[:-1]
    n = sum(1 for name in names if re.fullmatch(r"q[0-9]+", name))
    if n < 1:
        return None
    for kind, instrument in _instruments().items():
        optional = len(instrument.optional_columns)
        if optional and names[-optional:] == list(instrument.optional_columns):
            if names[:-optional] == instrument.columns(n, 1, 1):
                return n, kind
        for count, cameras in instrument.header_sizes(len(names) - n):
            if names == instrument.columns(n, count, cameras):
                return n, kind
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
    n, kind = found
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
    cells = instrument.parse(str(path), values[:, n:], lines, LENGTH_UNITS[length_unit])
    return MeasurementSet(q_rad, cells.observations, str(path), lines, kind=kind,
                          columns=tuple(names[n:n + cells.observations.shape[1]]), payload_kg=payload,
                          sigma=cells.sigma)


def _cells(path: Path, names: list[str], rows: list[tuple[int, str]], n: int = 0,
           groups: Sequence[Sequence[int]] = (), blank_rows: bool = False) -> np.ndarray:
    """The numbers of data ``rows`` ((file line, text) pairs) under the header ``names``:
    one clear error naming the line, row and column for a cell that is not a plain decimal.
    ``groups`` (column indices after the ``n`` joint columns) may be left empty together
    (an unseen target, a pose's orientation): NaN. ``blank_rows``: every group of a row may
    be empty (an image in which no target was found)."""
    width = len(names)
    every = _every_row_plain(rows, width)
    if every is not None:
        return every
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


_PLAIN_CHARACTERS = b"0123456789.+-eE, \t\n"


def _has_empty_cell(cells: bytes) -> bool:
    """Whether a cell of ``cells`` (separated by commas) is empty or only blanks (spaces,
    tabs). Of lines joined by commas, the same answer as a search of the lines joined by
    newlines for ``(?:^|,)[ \\t]*(?:,|$)`` (multiline) for every text (tested), by plain
    substring tests: 0.02 s on 100,000 rows against that search's 0.45 s. Without the blanks,
    a blank cell is two separators side by side, or one at either end (or no text at all)."""
    bare = cells.translate(None, b" \t") if b" " in cells or b"\t" in cells else cells
    return not bare or bare.startswith(b",") or bare.endswith(b",") or b",," in bare


def _every_row_plain(rows: list[tuple[int, str]], width: int) -> np.ndarray | None:
    """The numbers of ``rows`` when every one of them is a row of :func:`_plain_row` (the usual
    file), by one :func:`_plain_numbers` and no match per row; None otherwise.

    The same rows: a row of only these characters (digits, ``.+-eE``, commas, blanks) whose
    ``width`` cells numpy's reader (Python's ``PyOS_string_to_double``, blanks around allowed)
    reads is such a row, as that reader takes exactly the decimals of :data:`_NUMBER` among
    strings of these characters (no ``inf``, ``nan`` or ``1_0`` can be spelt with them).
    """
    lines = [line for _, line in rows]
    cells = ",".join(lines)  # a line's end is a cell's end too
    encoded = cells.encode("ascii") if cells.isascii() else None
    if encoded is None or encoded.translate(None, _PLAIN_CHARACTERS):
        return None
    if encoded.count(b",") != len(lines) * width - 1 or _has_empty_cell(encoded):
        return None  # a row of another width, an empty cell (an unseen target): row by row, read once
    try:
        return _plain_numbers(lines, width)
    except ValueError:  # an empty cell, a row of another width, 1e, 1.2.3: read row by row
        return None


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


@dataclass(frozen=True, eq=False)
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
    if orientations_xyzw is None:
        kind, observed = "point", positions_mm
    else:
        kind, observed = "pose", np.hstack([positions_mm, orientations_xyzw])
    instrument = _instruments()[kind]
    if sigma_mm is not None and not instrument.optional_columns:
        raise ParameterError("per-row sigma columns are a point file's, not a pose file's")
    return _csv_text(comment, q_rad, joint_types, expected_header(0, kind), observed, False,
                     [(list(instrument.optional_columns), sigma_mm), ([PAYLOAD_COLUMN], payload_kg)])


def format_set(data: MeasurementSet, comment: str = "", joint_types: Sequence[str] | None = None) -> str:
    """CSV text of ``data`` in the default units (rad, mm; a prismatic joint's column in mm):
    q1..qn and its columns, an unseen entry an empty cell, a whole-number reading (a plane id)
    without a decimal point; its sigma columns, then ``payload_kg``, when it has them."""
    instrument = data.instrument_class
    if data.sigma is not None and len(instrument.optional_columns) != len(data.columns):
        raise ParameterError(f"{data.source}: per-row sigma columns are a point file's, not a "
                             f"{data.kind} file's")
    return _csv_text(comment, data.q_rad, joint_types, list(data.columns), data.observations,
                     instrument.whole_readings,
                     [(list(data.sigma_columns), data.sigma), ([PAYLOAD_COLUMN], data.payload_kg)])


def _csv_text(comment: str, q_rad: NDArray[np.float64], joint_types: Sequence[str] | None, columns: list[str],
              observed: NDArray[np.float64], whole: bool,
              extra: list[tuple[list[str], NDArray[np.float64] | None]]) -> str:
    """The lines of a measurement file: the comment, the header, a row per pose (the joints in
    the file's units, the observations, then the ``extra`` columns given, as (names, values))."""
    n = q_rad.shape[1]
    given = [(names, np.reshape(values, (len(q_rad), -1))) for names, values in extra if values is not None]
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append(",".join([f"q{i + 1}" for i in range(n)] + columns
                          + [name for names, _ in given for name in names]))
    q_file = q_rad / joint_factors(joint_types or ("revolute",) * n)
    tail = np.hstack([values for _, values in given]) if given else np.empty((len(q_rad), 0))
    for q, observation, more in zip(q_file, observed, tail):
        cells = [repr(float(v)) for v in q]
        cells += ["" if np.isnan(v) else str(int(v)) if whole else repr(float(v)) for v in observation]
        cells += [repr(float(v)) for v in more]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def write_measurements(path: str | Path, data: MeasurementSet, comment: str = "",
                       joint_types: Sequence[str] | None = None) -> None:
    """Write ``data`` as a measurement file :func:`read_measurements` reads back (:func:`format_set`)."""
    Path(path).write_text(format_set(data, comment, joint_types))
