"""A calibration directory: report.json and the files beside it, written all or none, read
back and checked.

:func:`read_directory` is the one reader, and it checks everything: report.json
(:func:`~identification.record.schema.parse_report`), the hash of each file beside it that
report.json records, report.json's own content included, model.json for a model beyond
geometric (:mod:`identification.integrity`), and the per-pose table against report.json. A
missing file is a :class:`CalibrationDirectoryError` saying what to give.
:func:`read_robot_record` and :func:`read_measurement_record` read report.json alone, for
``validate``, which needs no per-pose file.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ta40_pin.errors import CalibrationError
from ta40_pin.robot import Robot

from ..calibrated_model import MODEL_JSON
from ..determinability import plausible_error_bounds
from ..dh_export import DH_URDF
from ..integrity import check_parameter, verify_files
from ..kinematic_errors import ErrorModel
from ..outputs import atomic_output_dir
from ..pose_table import PoseTable, read_pose_table
from .schema import (
    CALIBRATED_URDF,
    NOMINAL_URDF,
    REPORT_JSON,
    RecordFileError,
    ReportContent,
    check_poses,
    parse_report,
)
from .values import Estimate, MeasurementRecord, RobotRecord

__all__ = [
    "CalibrationDirectoryError",
    "CalibrationFiles",
    "check_estimates",
    "read_directory",
    "read_measurement_record",
    "read_robot_record",
    "write_directory",
]


class CalibrationDirectoryError(CalibrationError):
    """A calibration directory that is not one, or lacks a file: which, and what to give."""

    def __init__(self, path: str | Path, reason: str, fix: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path} {reason}: {fix}")


@dataclass(frozen=True)
class CalibrationFiles:
    """A calibration directory read, each file checked against report.json."""

    report: Path
    """Its report.json."""
    content: ReportContent
    poses: PoseTable
    calibrated_urdf: str
    nominal_urdf: str
    model_json: str
    """Empty when there is none (schema version 2)."""
    dh_urdf: str
    """ta40_calibrated_dh.urdf; empty when there is none (another arm than the TA-40)."""


def write_directory(directory: str | Path, hashed: Mapping[str, str], texts: Mapping[str, str], force: bool,
                    inputs: Iterable[str], staged: Callable[[Path], object] | None = None) -> Path:
    """Write the files of a calibration into ``directory``, atomically (all of them or none);
    return it. ``hashed``: name -> text of the files report.json records the hashes of, written
    as exactly those bytes; ``texts``: the others (report.json itself, the DH-offset URDF).

    ``force`` replaces a previous output of ta40-calib only, never a directory that holds one of
    ``inputs`` (:func:`identification.outputs.check_output_dir`). ``staged``, if given, is
    called with the staging directory once every file is in it, before it becomes
    ``directory``: an error there leaves nothing written.
    """
    with atomic_output_dir(directory, force, inputs=tuple(inputs)) as tmp:
        for name, side in hashed.items():  # the bytes report.json hashes
            (tmp / name).write_bytes(side.encode("utf-8"))
        for name, text in texts.items():
            (tmp / name).write_text(text, encoding="utf-8")
        if staged is not None:
            staged(tmp)
    return Path(directory)


def read_directory(directory: str | Path, accept_modified: bool = False) -> CalibrationFiles:
    """The files of the calibration in ``directory``, every one checked: the hashes report.json
    records (``accept_modified``: a file that differs is a warning, not an error), model.json
    for a model beyond geometric, and the per-pose table against report.json."""
    directory = Path(directory)
    path = _report_path(directory)
    content = parse_report(_read_text(path), path)
    verify_files(directory, content.files, content.fields["model"].name, accept_modified)
    urdfs = [_read_text(directory / name) for name in (CALIBRATED_URDF, NOMINAL_URDF)]
    poses = read_pose_table(directory / content.poses_file, len(content.robot.joints),
                            content.fields["data"].n_rows)
    check_poses(content, poses, path)
    model_path, dh_path = directory / MODEL_JSON, directory / DH_URDF
    return CalibrationFiles(path, content, poses, urdfs[0], urdfs[1],
                            _read_text(model_path) if model_path.exists() else "",
                            _read_text(dh_path) if dh_path.exists() else "")


def check_estimates(estimates: Iterable[Estimate], instrument: Iterable[Estimate], nominal: Robot,
                    path: Path) -> None:
    """Every estimate of report.json is finite, and the arm's plausible
    (:func:`identification.integrity.check_parameter`); the instrument's (a camera's placement,
    a reflector's offset) are not errors of the arm, and only finite."""
    bounds = plausible_error_bounds(ErrorModel(nominal))
    for e in estimates:
        check_parameter(e.name, e.value, e.unit, bounds, path, f"estimates.{e.name}.value")
    for e in instrument:
        key = f"instrument_estimates.{e.name}.value"
        check_parameter(e.name, e.value, e.unit, (np.inf, np.inf), path, key)


def read_robot_record(directory: str | Path) -> RobotRecord:
    """The robot of the calibration in ``directory``: its report.json read and checked
    whole, as :func:`read_directory` checks it, but not the per-pose file or the
    URDFs (``validate`` needs the tool frame only)."""
    return _read_report(directory).robot


def read_measurement_record(directory: str | Path) -> MeasurementRecord:
    """The measurement of the calibration in ``directory``: its report.json read and checked
    whole, as :func:`read_robot_record` reads it (``validate`` picks what to compare by it)."""
    return _read_report(directory).fields["measurement"]


def _read_report(directory: str | Path) -> ReportContent:
    path = _report_path(Path(directory))
    return parse_report(_read_text(path), path)


def _report_path(directory: Path) -> Path:
    """``directory/report.json``, or a :class:`CalibrationDirectoryError` saying what to give."""
    if not directory.is_dir():
        raise CalibrationDirectoryError(directory, "is not a directory",
                                        "give one written by `ta40-calib calibrate`")
    path = directory / REPORT_JSON
    if not path.exists() and (directory / "calibration" / REPORT_JSON).exists():
        raise CalibrationDirectoryError(path, "not found", f"{directory / 'calibration'} has one "
                                        "(`ta40-calib demo` writes its calibration there)")
    return path


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        fix = (f"make it with ta40-calib calibrate DATA.csv --out {path.parent}" if path.name == REPORT_JSON
               else "give a directory written by `ta40-calib calibrate`")
        raise CalibrationDirectoryError(path, "not found", fix) from err
    except (OSError, UnicodeDecodeError) as err:
        raise RecordFileError(path, f"cannot be read ({err.__class__.__name__}: {err})") from err
