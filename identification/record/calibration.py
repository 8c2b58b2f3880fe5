"""One calibration as one value: the record behind report.json, poses.csv and the URDFs.

    record = CalibrationRecord.from_calibration(robot, calibration)   # in memory, nothing written
    record.write("out")        # out/calibrated.urdf, nominal.urdf, report.json, poses.csv, ...
    CalibrationRecord.read("out") == record                           # True

The record is the JSON of report.json (:meth:`~CalibrationRecord.to_json`, every key in
docs/report-json.md), the per-pose table of poses.csv (:mod:`identification.pose_table`) and
the texts of the files beside them. It is built once (:mod:`.build`), written and read by
:mod:`.files`, parsed by :mod:`.schema`; this module is the value and its doors.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, TypeVar

from ta40_pin.errors import CalibrationError, URDFError
from ta40_pin.robot import Robot

from ..calibrated_model import MODEL_JSON
from ..determinability import Undetermined
from ..dh_export import DH_URDF
from ..integrity import file_hash
from ..pose_table import POSES_FILE, PoseTable, format_pose_table
from ..redundancy import Elimination
from ..workflow import Calibration, Outlier
from .build import record_fields
from .files import check_estimates, read_directory, write_directory
from .schema import (
    CALIBRATED_URDF,
    NOMINAL_URDF,
    POSES_DESCRIPTION,
    REPORT_JSON,
    SCHEMA,
    SCHEMA_VERSION,
    check_poses,
    eliminated_json,
    estimates_json,
    model_record_json,
    outlier_json,
    parse_report,
    rejection_json,
    report_hash,
)
from .values import (
    DataRecord,
    Estimate,
    InitialRecord,
    MeasurementRecord,
    ModelRecord,
    Observability,
    OutlierRejection,
    RegistrationRecord,
    ResidualStatistics,
    RobotRecord,
)

__all__ = ["CalibrationRecord", "as_record", "check_directory", "read_calibration", "write_calibration"]

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class CalibrationRecord:
    """A calibration as values: what report.json holds, the per-pose table and the URDF texts.

    Made by :meth:`from_calibration` or read by :meth:`read`; written by :meth:`write`.
    Two records are equal when every value is (``source`` aside).
    """

    robot: RobotRecord
    data: DataRecord
    measurement: MeasurementRecord
    n_poses: int
    """Poses in the final fit."""
    outliers: tuple[Outlier, ...]
    outlier_rejection: OutlierRejection
    undetermined: tuple[Undetermined, ...]
    warnings: tuple[str, ...]
    identifiable: tuple[str, ...]
    eliminated: tuple[Elimination, ...]
    estimates: tuple[Estimate, ...]
    registration: RegistrationRecord
    residuals: ResidualStatistics
    """The calibrated model, poses of the fit."""
    sigma: float
    """The fit's noise per coordinate, in ``sigma_unit``: sqrt(RSS / (3N - p)) for a point."""
    nominal_registered: ResidualStatistics
    """The nominal model, best-fit registered on every data row."""
    condition_number: float
    iterations: int
    converged: bool
    solver_message: str
    observability: Observability
    poses: PoseTable
    calibrated_urdf: str = field(repr=False)
    """Rooted at the instrument frame."""
    nominal_urdf: str = field(repr=False)
    """Rooted at the robot's base."""
    source: str = field(default="<calibration in memory>", compare=False)
    """Where it was read from: a report.json, or ``<calibration in memory>``."""
    model: ModelRecord = field(default_factory=ModelRecord)
    model_json: str = field(default="", repr=False, compare=False)
    """The text of model.json, the complete model (:mod:`identification.calibrated_model`); empty for a
    record read from a directory without one (schema version 2)."""
    instrument: tuple[Estimate, ...] = ()
    """The instrument's own parameters estimated with the arm (reflector offsets, mm in the
    tool frame), with their standard deviations; none for a point or a pose."""
    sigma_unit: str = "mm"
    """Unit of ``sigma``: "mm", or "px" for a camera."""
    initial: InitialRecord = field(default_factory=InitialRecord)
    """Where the fit started (version 5; older records: the nominal arm)."""
    dh_urdf: str = field(default="", repr=False, compare=False)
    """The TA-40's calibrated URDF in DH-offset form (``dh_export.DH_URDF``), computed with the
    record; empty for another arm, or a record read from text or a directory without one."""
    instrument_files: Mapping[str, str] = field(default_factory=dict, repr=False, compare=False)
    """Files of the instrument written beside calibrated.urdf, name -> text (a camera's fitted
    camera_info.yaml: :meth:`~identification.instruments.MeasurementModel.fitted_files`), computed
    with the record; empty for a record read back."""

    @property
    def sigma_mm(self) -> float | None:
        """The fit's noise in mm; None when it is not a length (a camera's, in px)."""
        return self.sigma if self.sigma_unit == "mm" else None

    @property
    def fixed(self) -> tuple[str, ...]:
        """Names of the parameters kept at nominal because the data cannot determine them."""
        return tuple(u.parameter for u in self.undetermined)

    @classmethod
    def from_calibration(cls, robot: Robot, calibration: Calibration) -> CalibrationRecord:
        """The record of a calibration of ``robot`` (nothing is written).

        A fit that did not converge has no record: it is refused, with its likely cause.
        """
        return cls(**record_fields(robot, calibration))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of report.json, as Python values (docs/report-json.md)."""
        files = {name: file_hash(text) for name, text in self.side_files().items()}
        content: dict[str, Any] = {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "files": files,
            "robot": {"urdf": self.robot.urdf, "tool_frame": self.robot.tool_frame,
                      "joints": list(self.robot.joints)},
            "data": {"file": self.data.file, "n_rows": self.data.n_rows},
            "measurement": {"kind": self.measurement.kind, "noise": dict(self.measurement.noise),
                            "reference": dict(self.measurement.reference)},
            "n_poses": self.n_poses,
            "outliers": [outlier_json(o) for o in self.outliers],
            "outlier_rejection": rejection_json(self.outlier_rejection),
            "fixed_parameters": list(self.fixed),
            "undetermined": [{"parameter": u.parameter, "cause": u.cause, "reason": u.reason}
                             for u in self.undetermined],
            "warnings": list(self.warnings),
            "identifiable_parameters": list(self.identifiable),
            "eliminated": eliminated_json(self.eliminated),
            "estimates": estimates_json(self.estimates),
            "instrument_estimates": estimates_json(self.instrument),
            "registration": {
                "rotation": [list(row) for row in self.registration.rotation],
                "translation_mm": list(self.registration.translation_mm),
            },
            "rms_residual_mm": self.residuals.rms_mm,
            "max_residual_mm": self.residuals.max_mm,
            "sigma": self.sigma,
            "sigma_unit": self.sigma_unit,
            "sigma_mm": self.sigma_mm,
            "nominal_registered_rms_mm": self.nominal_registered.rms_mm,
            "nominal_registered_max_mm": self.nominal_registered.max_mm,
            "condition_number": self.condition_number,
            "iterations": self.iterations,
            "converged": self.converged,
            "solver_message": self.solver_message,
            "initial_estimate": self.initial.to_dict(),
            "observability": {
                "singular_values": list(self.observability.singular_values),
                "indices": dict(self.observability.indices),
                "definitions": dict(self.observability.definitions),
            },
            "poses": {"file": POSES_FILE, "n_rows": len(self.poses), "columns": self.poses.columns,
                      "description": POSES_DESCRIPTION},
            "model": model_record_json(self.model),
        }
        files[REPORT_JSON] = report_hash(content)
        return content

    def side_files(self) -> dict[str, str]:
        """The texts of the files beside report.json whose hashes it records, by name, as
        :meth:`write` writes them."""
        files = {CALIBRATED_URDF: self.calibrated_urdf, NOMINAL_URDF: self.nominal_urdf,
                 POSES_FILE: self._poses_text}
        if self.model_json:
            files[MODEL_JSON] = self.model_json
        return files

    def answer(self, question: str, compute: Callable[[], T]) -> T:
        """``compute()``, computed once per record and ``question`` and kept with the record: a
        record is a value (frozen, no code changes it), so the same question has the same answer;
        the report asks several (the accuracy prediction, the complete model, the ISO 9283 poses)
        more than once, each costing tenths of a second. An error is not kept."""
        answers = self._answers
        if question not in answers:
            answers[question] = compute()
        return answers[question]  # type: ignore[no-any-return]

    @cached_property
    def _answers(self) -> dict[str, Any]:
        return {}

    @cached_property
    def _poses_text(self) -> str:
        """poses.csv's text, formatted once: report.json records its hash, then it is written
        (formatting 100,000 rows takes about a second)."""
        return format_pose_table(self.poses)

    def to_json(self) -> str:
        """The text of report.json (the per-pose table and the URDFs are its side files)."""
        return json.dumps(self.to_dict(), indent=1) + "\n"

    @classmethod
    def from_json(cls, text: str, *, poses: PoseTable, calibrated_urdf: str, nominal_urdf: str,
                  source: str | Path = "<json>", model_json: str = "",
                  dh_urdf: str = "") -> CalibrationRecord:
        """The record of a report.json text and its side files, every key checked
        (:class:`~identification.record.RecordFileError` names ``source`` and the key)."""
        content = parse_report(text, source)
        check_poses(content, poses, source)
        return cls(**content.fields, poses=poses, calibrated_urdf=calibrated_urdf,
                   nominal_urdf=nominal_urdf, source=str(source), model_json=model_json, dh_urdf=dh_urdf)

    @classmethod
    def read(cls, directory: str | Path, accept_modified: bool = False) -> CalibrationRecord:
        """The calibration in ``directory`` (written by ``calibrate``), every file checked: the
        hashes report.json records, and its numbers (:mod:`identification.integrity`;
        ``accept_modified``: a file that differs is a warning, not an error)."""
        found = read_directory(directory, accept_modified)
        record = cls(**found.content.fields, poses=found.poses, calibrated_urdf=found.calibrated_urdf,
                     nominal_urdf=found.nominal_urdf, source=str(found.report), model_json=found.model_json,
                     dh_urdf=found.dh_urdf)
        check_estimates(record.estimates, record.instrument, record.nominal_robot(), found.report)
        return record

    def write(self, directory: str | Path, force: bool = False,
              staged: Callable[[Path], object] | None = None) -> Path:
        """Write calibrated.urdf, nominal.urdf, report.json and poses.csv into ``directory``,
        atomically (all of them or none); return it. For the TA-40 also
        ta40_calibrated_dh.urdf, the same arm in DH-offset form (:mod:`identification.dh_export`), and
        the instrument's files (a fitted camera_info.yaml).

        ``force`` replaces a previous output of ta40-calib only, never a directory that
        holds the data file or the URDF (:func:`identification.outputs.check_output_dir`).
        ``staged``: called with the complete files' staging directory before it becomes
        ``directory`` (``calibrate --history`` appends there); an error in it writes nothing.
        """
        texts = {REPORT_JSON: self.to_json(), **({DH_URDF: self.dh_urdf} if self.dh_urdf else {}),
                 **self.instrument_files}
        log.info("writing %s (%d poses)", directory, len(self.poses))
        return write_directory(directory, self.side_files(), texts, force, (self.data.file, self.robot.urdf),
                               staged)

    def calibrated_robot(self) -> Robot:
        """The calibrated arm (rooted at the instrument frame), from its URDF text."""
        return _robot(self.calibrated_urdf, self.robot.tool_frame, self._side_file(CALIBRATED_URDF))

    def nominal_robot(self) -> Robot:
        """The nominal arm (rooted at the robot's base), from its URDF text."""
        return _robot(self.nominal_urdf, self.robot.tool_frame, self._side_file(NOMINAL_URDF))

    def _side_file(self, name: str) -> str:
        """Where a file of the record is (read from a directory) or what it is (in memory)."""
        path = Path(self.source)
        return str(path.with_name(name)) if path.name == REPORT_JSON else f"{name} of {self.source}"


def _robot(text: str, tool_frame: str, source: str) -> Robot:
    """A Robot from URDF text, named after the file it stands for."""
    try:
        robot = Robot.from_urdf(text, tool_frame)
    except URDFError as err:
        raise URDFError(source, err.reason) from err
    except CalibrationError as err:  # the tool frame is not in it
        raise URDFError(source, str(err)) from err
    return Robot(robot.model, robot.tool_frame, source, robot.urdf)


def as_record(calibration: CalibrationRecord | Calibration | str | Path) -> CalibrationRecord:
    """A record from a record, a :class:`Calibration` (of the robot its error model holds)
    or a calibration directory."""
    if isinstance(calibration, CalibrationRecord):
        return calibration
    if isinstance(calibration, Calibration):
        return CalibrationRecord.from_calibration(calibration.result.error_model.robot, calibration)
    return CalibrationRecord.read(calibration)


def read_calibration(directory: str | Path, accept_modified: bool = False) -> CalibrationRecord:
    """The calibration in ``directory``: :meth:`CalibrationRecord.read`."""
    return CalibrationRecord.read(directory, accept_modified)


def check_directory(directory: str | Path, accept_modified: bool = False) -> None:
    """Check a calibration directory as :meth:`CalibrationRecord.read` does (report.json, the
    hashes of its files, model.json for a model beyond geometric), for a command that reads
    its files itself (``predict``, ``validate``)."""
    CalibrationRecord.read(directory, accept_modified)


def write_calibration(out: str | Path, robot: Robot, calibration: Calibration, force: bool = False) -> Path:
    """Write the calibration of ``robot`` into ``out``: calibrated.urdf, nominal.urdf,
    report.json and poses.csv, all or none (``CalibrationRecord.from_calibration(robot,
    calibration).write(out, force)``)."""
    return CalibrationRecord.from_calibration(robot, calibration).write(out, force)
