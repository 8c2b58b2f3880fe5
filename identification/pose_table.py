"""The per-pose results of a calibration: ``poses.csv``, beside ``report.json``.

One header line, then one line per data row of the measurement file, in its order::

    row,line,q1_rad,...,qn_rad,measured_x_mm,measured_y_mm,measured_z_mm,
    calibrated_x_mm,calibrated_y_mm,calibrated_z_mm,nominal_x_mm,nominal_y_mm,nominal_z_mm,outlier

``row`` is the data row (1-based, data rows only) and ``line`` its line in the measurement
file; the joint angles (rad) and measured position (mm, instrument frame) are those read;
``calibrated_*`` is the calibrated model's prediction and ``nominal_*`` the nominal
model's, best-fit registered on all rows (mm, instrument frame, rounded to 1e-9 mm);
``outlier`` is 1 for a row left out of the fit, else 0. The residual of a row is
measured - calibrated.

Why CSV and not NPZ: the measurements come as CSV and the per-pose results open in the
same tools (a spreadsheet, pandas, ``numpy.loadtxt``) without numpy's format; it is
deterministic text (an NPZ is a zip whose entries carry the time they were written).
NPZ would be about half the size and read faster; at 200,000 poses the CSV is about
50 MB and reads in about a second. Every number is written as the shortest text that
reads back to the same float (Python's ``repr``; :mod:`identification.number_rows`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from .number_rows import csv_table

__all__ = ["POSES_FILE", "PoseTable", "PoseTableError", "pose_columns", "read_pose_table",
           "write_pose_table"]

POSES_FILE = "poses.csv"

log = logging.getLogger(__name__)


class PoseTableError(CalibrationError):
    """A poses.csv that cannot be used, with where and why."""

    def __init__(self, path: Path, message: str):
        self.path = path
        super().__init__(f"{path}: {message}; re-run ta40-calib calibrate to write it again")


def pose_columns(n_joints: int) -> list[str]:
    """The header of poses.csv for a chain of ``n_joints`` joints."""
    return (["row", "line"] + [f"q{i + 1}_rad" for i in range(n_joints)]
            + [f"{what}_{axis}_mm" for what in ("measured", "calibrated", "nominal") for axis in "xyz"]
            + ["outlier"])


@dataclass(frozen=True, eq=False)
class PoseTable:
    """Per data row: where it came from, the joints, measured and modelled positions (mm)."""

    row: NDArray[np.intp]
    """(N,) data row, 1-based."""
    line: NDArray[np.intp]
    """(N,) line of the measurement file."""
    q_rad: NDArray[np.float64]
    """(N, n) the chain's joints, in chain order."""
    measured_mm: NDArray[np.float64]
    """(N, 3) instrument frame, as every position here."""
    calibrated_mm: NDArray[np.float64]
    nominal_registered_mm: NDArray[np.float64]
    outlier: NDArray[np.bool_]
    """(N,) left out of the fit."""

    def __len__(self) -> int:
        return len(self.row)

    def __eq__(self, other: object) -> bool:
        """Equal tables hold the same rows with equal numbers (a table read back equals the one written)."""
        if not isinstance(other, PoseTable):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]  # arrays: equal by value, so not hashable

    @property
    def n_joints(self) -> int:
        return self.q_rad.shape[1]

    @property
    def nominal_distance_mm(self) -> NDArray[np.float64]:
        """(N,) from the registered nominal model to the measured point, per data row."""
        return np.linalg.norm(self.nominal_registered_mm - self.measured_mm, axis=1)

    @property
    def calibrated_distance_mm(self) -> NDArray[np.float64]:
        """(N,) from the calibrated model to the measured point, per data row."""
        return np.linalg.norm(self.calibrated_mm - self.measured_mm, axis=1)

    @property
    def columns(self) -> list[str]:
        """The header of its poses.csv."""
        return pose_columns(self.n_joints)


def format_pose_table(table: PoseTable) -> str:
    """The text of poses.csv (module docstring)."""
    numbers = np.column_stack([table.q_rad, table.measured_mm, table.calibrated_mm,
                               table.nominal_registered_mm])
    return csv_table(pose_columns(table.n_joints), table.row, table.line, numbers, table.outlier)


def write_pose_table(path: str | Path, table: PoseTable) -> None:
    Path(path).write_text(format_pose_table(table), encoding="utf-8")


def _check_positions(values: NDArray[np.float64], columns: list[str], path: Path) -> None:
    """Every position (a ``_mm`` column) within :data:`identification.data.MAX_POSITION_MM`, as
    the data's reader has it: one beyond (a hand edit) would overflow the distances to inf."""
    from .data import MAX_POSITION_MM

    mm = [i for i, c in enumerate(columns) if c.endswith("_mm")]
    beyond = np.argwhere(np.abs(values[:, mm]) > MAX_POSITION_MM)
    if beyond.size:
        row, column = beyond[0][0], mm[beyond[0][1]]
        raise PoseTableError(path, f"line {row + 2}, column {columns[column]}: {values[row, column]:.6g} mm, "
                                   f"beyond any position (|value| <= {MAX_POSITION_MM:.0e} mm)")


def read_pose_table(path: str | Path, n_joints: int, n_rows: int | None = None) -> PoseTable:
    """Read a poses.csv for a chain of ``n_joints`` joints (and ``n_rows`` rows, if given).

    Args:
        path: The poses.csv file.
        n_joints: Joints of the chain.
        n_rows: Rows the table must have; None: any.

    Returns:
        Per data row: its origin, joints, measured and modelled positions (mm).
    """
    path = Path(path)
    log.info("reading %s", path)
    expected = pose_columns(n_joints)
    try:
        with path.open(encoding="utf-8") as f:
            header = f.readline().strip().split(",")
            if header != expected:
                missing = [c for c in expected if c not in header]
                raise PoseTableError(path, f"line 1: the header must be {','.join(expected)}"
                                     + (f" (no column {missing[0]!r})" if missing else ""))
            values = np.loadtxt(f, delimiter=",", ndmin=2, dtype=float)
    except FileNotFoundError as err:
        raise PoseTableError(path, "not found (report.json names it)") from err
    except (OSError, UnicodeDecodeError) as err:
        raise PoseTableError(path, f"cannot be read ({err.__class__.__name__})") from err
    except ValueError as err:  # numpy names the row (counting from the first data line) and column
        raise PoseTableError(path, f"not a table of {len(expected)} numbers per line ({err})") from err
    if values.size == 0:
        raise PoseTableError(path, "holds no poses")
    if values.shape[1] != len(expected):
        raise PoseTableError(path, f"has {values.shape[1]} columns, expected {len(expected)}")
    if n_rows is not None and len(values) != n_rows:
        raise PoseTableError(path, f"has {len(values)} rows, but report.json counts {n_rows} data rows")
    if not np.isfinite(values).all():
        bad = np.argwhere(~np.isfinite(values))[0]
        raise PoseTableError(path, f"line {bad[0] + 2}, column {expected[bad[1]]}: not a finite number")
    _check_positions(values, expected, path)
    flags = values[:, -1]
    if not np.isin(flags, (0.0, 1.0)).all():
        bad = int(np.flatnonzero(~np.isin(flags, (0.0, 1.0)))[0])
        raise PoseTableError(path, f"line {bad + 2}, column outlier: must be 0 or 1")
    n = n_joints

    def block(first: int, last: int) -> NDArray[np.float64]:
        return np.ascontiguousarray(values[:, first:last])

    return PoseTable(
        row=values[:, 0].astype(int), line=values[:, 1].astype(int), q_rad=block(2, 2 + n),
        measured_mm=block(2 + n, 5 + n), calibrated_mm=block(5 + n, 8 + n),
        nominal_registered_mm=block(8 + n, 11 + n), outlier=flags.astype(bool),
    )
