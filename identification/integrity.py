"""A calibration directory is one thing: its files' hashes, and the numbers read back checked.

``calibrate`` records in report.json the SHA-256 of each file it writes beside it
(``files``: calibrated.urdf, nominal.urdf, model.json, poses.csv; report.json schema
version 6). :meth:`identification.record.CalibrationRecord.read` and
:func:`identification.record.check_directory`, the one door every command that reads a
calibration directory goes through, compare them (:func:`verify_files`): a file edited,
replaced by another calibration's or another robot's, or deleted is a
:class:`CalibrationMismatchError` naming it, unless the user accepts modified files
(``--accept-modified``), in which case each mismatch is a warning. A record older than
version 6 has no hashes: it is read as before, with one warning that its files cannot be
checked. A calibration whose model is not geometric without its model.json is refused the
same way: its joint terms would silently be left out.

Numbers read back from report.json and model.json are checked whatever the user accepts,
since no command can compute with them (:func:`check_rotation`, :func:`check_covariance`,
:func:`check_parameter`): a registration that is not a rotation, a covariance that is not
symmetric positive semi-definite, a parameter that is not finite or beyond ten times any
real arm's error. Each failure is one line naming the file and the key.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping

__all__ = ["ACCEPT_MODIFIED", "CalibrationMismatchError", "RecordValueError", "check_covariance",
           "check_parameter", "check_parameters", "check_rotation", "file_hash", "json_matrix",
           "verify_files"]

log = logging.getLogger(__name__)

ACCEPT_MODIFIED = "--accept-modified"
"""The option, on every command that reads a calibration directory, that uses modified files."""
ROTATION_TOLERANCE = 1e-6
"""Largest |R^T R - I| and |det R - 1| of a registration rotation."""
PLAUSIBLE_FACTOR = 10.0
"""A parameter read back may be this many times any real arm's error (determinability)."""
REPORT_INTACT = "intact"
"""What report.json's parser gives for its own entry in ``files`` when its content has the hash."""
OTHER_UNIT_BOUND = 1e6
"""|value| of a parameter in another unit than mm or rad (a compliance's rad/Nm...)."""


class CalibrationMismatchError(CalibrationError):
    """A file of a calibration directory that is not the one calibrate wrote beside report.json."""

    def __init__(self, path: str | Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path} {reason}: re-run calibrate, or pass {ACCEPT_MODIFIED} to use it anyway")


class RecordValueError(CalibrationError):
    """A number read back from a calibration file that no command can use: the file and the key."""

    def __init__(self, path: str | Path, key: str, reason: str):
        self.path, self.key, self.reason = Path(path), key, reason
        super().__init__(f"{path}: key {key!r} {reason}; re-run ta40-calib calibrate to write it")


def file_hash(data: bytes | str) -> str:
    """``sha256:<hex>`` of a file's bytes (a text: its UTF-8 bytes, as calibrate writes it)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return "sha256:" + hashlib.sha256(raw).hexdigest()


def verify_files(directory: Path, recorded: Mapping[str, str] | None, model_name: str,
                 accept_modified: bool = False) -> None:
    """Each file ``recorded`` names (name -> :func:`file_hash`) is in ``directory`` with that hash;
    ``recorded`` None: a record written before hashes (one warning). model.json must be there
    for a model that is not geometric. A mismatch raises, or with ``accept_modified`` warns."""
    problems = [] if recorded is None else [_mismatch(directory / name, expected)
                                            for name, expected in recorded.items()]
    if model_name != "geometric" and not (directory / "model.json").exists() \
            and (recorded is None or "model.json" not in recorded):
        problems.append(CalibrationMismatchError(
            directory / "model.json", f"is missing, and the calibration's model is {model_name}, not "
            "geometric: without it its joint terms would be left out"))
    found = [problem for problem in problems if problem is not None]
    if found and not accept_modified:
        raise found[0]
    if recorded is None:
        log.warning("%s was written before calibrations recorded their files' hashes: the files beside it "
                    "are not checked (re-run calibrate to record them)", directory / "report.json")
    for problem in found:
        log.warning("%s (used anyway: %s)", problem.path, problem.reason)


def _mismatch(path: Path, expected: str) -> CalibrationMismatchError | None:
    """Why ``path`` is not the file of hash ``expected``, or None (report.json: its parser
    compared its content, and gives :data:`REPORT_INTACT` or not)."""
    if path.name == "report.json":
        return None if expected == REPORT_INTACT else CalibrationMismatchError(
            path, "was edited after calibrate wrote it (its content's hash differs from the one it records)")
    try:
        actual = file_hash(path.read_bytes())
    except FileNotFoundError:
        return CalibrationMismatchError(path, "is missing, and report.json records it")
    except OSError as err:
        return CalibrationMismatchError(path, f"cannot be read ({err.__class__.__name__})")
    if actual == expected:
        return None
    return CalibrationMismatchError(path, "does not match the calibration it belongs to (its hash in "
                                    "report.json differs)")


def json_matrix(rows: Any, shape: tuple[int, int]) -> NDArray[np.float64]:
    """A matrix as model.json writes it: a list of rows, exactly ``shape`` (null: inf, a variance
    not determined); ValueError or TypeError for another shape (not reshaped into this one)."""
    matrix = np.array([[np.inf if c is None else c for c in row] for row in rows], float)
    if matrix.shape != shape and not matrix.size == 0 == shape[0] * shape[1]:
        raise ValueError(f"shape {matrix.shape}, not {shape}")
    return matrix.reshape(shape)


def check_rotation(rotation: NDArray[np.float64], path: str | Path, key: str) -> None:
    """``rotation`` is a rotation: finite, orthonormal and det +1 to :data:`ROTATION_TOLERANCE`."""
    if not np.all(np.isfinite(rotation)):
        raise RecordValueError(path, key, "holds a value that is not finite")
    off = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    det = float(np.linalg.det(rotation))
    if off > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise RecordValueError(path, key, f"is not a rotation (|R^T R - I| = {off:.3g}, det = {det:.6g})")


def check_covariance(covariance: NDArray[np.float64], path: str | Path, key: str) -> None:
    """``covariance`` is symmetric positive semi-definite within round-off, over the parameters
    whose variance is finite (an undetermined one is stored as null, read as inf)."""
    if np.isnan(covariance).any():
        raise RecordValueError(path, key, "holds NaN")
    finite = np.flatnonzero(np.isfinite(covariance).all(axis=1))
    block = covariance[np.ix_(finite, finite)]
    if block.size == 0:
        return
    scale = max(float(np.abs(block).max()), np.finfo(float).tiny)
    if np.abs(block - block.T).max() > 1e-8 * scale:
        raise RecordValueError(path, key, "is not symmetric")
    smallest = float(np.linalg.eigvalsh((block + block.T) / 2).min())
    if smallest < -1e-8 * scale:
        raise RecordValueError(path, key, f"is not positive semi-definite (an eigenvalue {smallest:.3g})")


def check_parameter(name: str, value: float, unit: str, bounds: tuple[float, float],
                    path: str | Path, key: str) -> None:
    """A parameter read back is finite and within :data:`PLAUSIBLE_FACTOR` x ``bounds``
    (translation_mm, rotation_rad: :func:`identification.determinability.plausible_error_bounds`)."""
    limits = {"mm": PLAUSIBLE_FACTOR * bounds[0], "rad": PLAUSIBLE_FACTOR * bounds[1]}
    limit = limits.get(unit, OTHER_UNIT_BOUND)
    if not np.isfinite(value) or abs(value) > limit:
        raise RecordValueError(path, key, f"gives {name} = {value:.6g} {unit}, beyond any plausible error "
                               f"(|value| <= {limit:.4g} {unit}): the file was edited or damaged")


def check_parameters(names: tuple[str, ...] | list[str], values: NDArray[np.float64],
                     units: tuple[str, ...] | list[str], bounds: tuple[float, float], path: str | Path,
                     key_of: Callable[[str], str]) -> None:
    """:func:`check_parameter` of each ``names[i]``; ``key_of(name)`` the key that holds it."""
    for name, value, unit in zip(names, values.tolist(), units):
        check_parameter(name, value, unit, bounds, path, key_of(name))
