"""One calibration as one value: the record behind report.json, poses.csv and the two URDFs.

    record = CalibrationRecord.from_calibration(robot, calibration)   # in memory, nothing written
    record.write("out")        # out/calibrated.urdf, nominal.urdf, report.json, poses.csv
    CalibrationRecord.read("out") == record                           # True

A :class:`~identification.workflow.Calibration` becomes a :class:`CalibrationRecord` once,
here: every number that the report, the 3D scene and ``validate`` show is computed by the
fit or by :meth:`CalibrationRecord.from_calibration`, and carried as a value; readers only
read. The record is three things: the JSON of ``report.json`` (:meth:`~CalibrationRecord.to_json`),
the per-pose table of ``poses.csv`` (:mod:`identification.pose_table`), and the calibrated and
nominal URDF texts. Lengths are in mm and angles in rad wherever a name does not say
otherwise; the per-pose table's columns are the measurement's (for ``"point"``: x, y, z, mm).

``report.json``, schema ``"ta40-calib/calibration"``, ``"schema_version": 6``::

    schema, schema_version     what the file is; this version reads versions 2 to 6 (READ_VERSIONS)
    files                      {name: "sha256:<hex>"}: the hash of each file calibrate wrote beside it
                               (calibrated.urdf, nominal.urdf, poses.csv, model.json) and of
                               report.json itself ("report.json": its JSON without this entry,
                               keys sorted, compact); version 6 (:mod:`identification.integrity`)
    robot                      {urdf, tool_frame, joints}: the nominal URDF's source, the
                               measured frame, the chain's joints in the CSV's order
    data                       {file, n_rows}: the measurement file and its data rows
    measurement                {kind, noise, reference}: "point" (a position per pose), "pose",
                               "reflectors", "camera" or "planes", the stated noise (a pose's
                               position_noise_mm, rotation_noise_rad; a tracker model's
                               tracker_radial_mm, tracker_angular_urad; a camera's
                               pixel_noise_px), and what the model was built on beyond its noise:
                               for planes the reference planes their parameters are relative to
                               ({plane_ids, normals, distances_mm}, robot root frame); {} for
                               the others (version 5; {} when read from an older version)
    n_poses                    poses in the final fit (data rows less the outliers)
    outliers                   [{row, line, distance_mm}] left out of the fit
    outlier_rejection          {enabled, sigma_hat_mm, threshold_mm, factor, rule, decision,
                               candidates_kept}
    fixed_parameters           names of the undetermined parameters, kept at nominal
    undetermined               [{parameter, cause, reason}]
    warnings                   [text]
    identifiable_parameters    [name]
    eliminated                 [{parameter, rule, absorbed_by: [{parameter, coefficient}]}]
    estimates                  {name: {value, std, unit}}
    instrument_estimates       {name: {value, std, unit}}: the instrument's own parameters
                               (reflector{j}.offset_{x,y,z}, mm in the tool frame); {} for
                               a point or a pose (version 3; absent in version 2)
    registration               {rotation (3x3), translation_mm}: instrument <- robot base
    rms_residual_mm, max_residual_mm                       the fit, poses kept
    sigma, sigma_unit          the fit's noise per coordinate in its unit: "mm" for positions
                               (a point, reflectors; a pose: its position noise, the noise
                               scale x the stated position noise; planes: the distance to a
                               plane), "px" for a camera (version 5)
    sigma_mm                   sigma when it is in mm, else null (a camera); versions 2 to 4
                               hold only sigma_mm, which is px for a camera: read as sigma_unit
                               "px" there
    nominal_registered_rms_mm, nominal_registered_max_mm   nominal model registered, all rows

Every ``*_mm`` distance is a position's (a pose's orientation rows, in rad, are not in
them), except the robust fit's: ``distance_mm`` of the outliers and kept candidates,
``sigma_hat_mm`` and ``threshold_mm`` are in the measurement's distance unit
(:attr:`MeasurementRecord.distance_unit`): mm for a point, multiples of the stated noise
("sigma") for a pose, whose residual rows mix mm and rad.
    condition_number, iterations, converged, solver_message
    initial_estimate           where the fit started: {kind: "nominal"} (the nominal arm
                               registered on the data), or {kind: "axes", circles (file),
                               joints (q columns with a circle), without_circle (q columns),
                               circle_rms_mm, data_rms_mm, nominal_rms_mm} (circle point
                               analysis: RMS to its circles, the start's and the registered
                               nominal arm's RMS to the data; version 5)
    observability              {singular_values, indices, definitions}
    poses                      {file, n_rows, columns, description}: the side file poses.csv
    model                      {name, requested, terms, selection}: the error model fitted
                               (geometric, compliance, harmonic1, harmonic, full), the one asked
                               for (or auto), its joint terms (as model.json has them), and for
                               auto the cross-validation: {folds, seed, rule, reason, unit,
                               candidates: [{name, n_parameters, cv_rms, cv_se, fold_rms,
                               skipped}]} (CV values in ``unit``: mm, or px for a camera; null
                               for a skipped candidate); version 4 and later (version 4: keys
                               cv_rms_mm, cv_se_mm, fold_rms_mm, no unit: mm)

Version 2 has no ``model``: it reads as a geometric calibration. Version 1 (no ``schema``
key, ``measurement`` a string) is not read: re-run ``calibrate``.

:meth:`CalibrationRecord.read` is the one reader of a calibration directory, and it checks
everything: JSON that is truncated or unreadable, ``{}``, ``[]`` or ``null``, a missing key,
a value of the wrong type, another schema, a version it does not read, or a per-pose table
that is not the one report.json describes are each a :class:`RecordFileError` that names
the file and the key; a missing file a :class:`CalibrationDirectoryError` saying what to
give. It also checks that the directory is one calibration (:mod:`identification.integrity`):
each file beside report.json has the hash ``files`` records, report.json's own content
included, a non-geometric model has its model.json, and the numbers read back are usable
(a rotation, a positive semi-definite covariance, plausible parameters).
:func:`read_robot_record` runs the same checks on report.json alone, for ``validate``,
which needs no per-pose file.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, URDFError
from ta40_pin.robot import Robot

from .data import MAX_POSITION_MM, DataFileError
from .determinability import Undetermined, plausible_error_bounds
from .estimation import CalibrationResult, Registration, register_points
from .integrity import REPORT_INTACT, check_parameter, check_rotation, file_hash, verify_files
from .metrics import rms
from .model import MODEL_JSON, model_json
from .models.nongeometric import NonGeometricModel, terms_to_json
from .observability import INDEX_NAMES, observability_indices
from .outputs import atomic_output_dir
from .pose_table import POSES_FILE, PoseTable, format_pose_table, read_pose_table
from .redundancy import Elimination
from .threads import single_blas_thread
from .urdf_export import calibrated_urdf
from .workflow import Calibration, Outlier
from .workspace import JointRange

if TYPE_CHECKING:
    from collections.abc import Mapping

    from .measurements import MeasurementModel

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "READ_VERSIONS",
    "REPORT_JSON",
    "CALIBRATED_URDF",
    "NOMINAL_URDF",
    "CalibrationRecord",
    "CandidateRecord",
    "DataRecord",
    "ModelRecord",
    "Estimate",
    "MeasurementRecord",
    "Observability",
    "OutlierRejection",
    "CalibrationDirectoryError",
    "RecordFileError",
    "RegistrationRecord",
    "ResidualStatistics",
    "RobotRecord",
    "as_record",
    "read_calibration",
    "read_measurement_record",
    "read_robot_record",
    "write_calibration",
]

log = logging.getLogger(__name__)

SCHEMA = "ta40-calib/calibration"
SCHEMA_VERSION = 6
"""Version 2: the first with a schema; ``measurement`` became {kind, noise}. Version 3 adds
``instrument_estimates`` (reflector offsets); version 2 files are read with none. Version 4
adds the error ``model`` and its cross-validated choice; versions 2 and 3 read as geometric.
Version 5 adds ``sigma`` with ``sigma_unit`` (``sigma_mm`` null for a camera, whose noise is
in px), ``measurement.reference`` (the planes' reference placements), and the model
selection's ``unit`` with ``cv_rms``, ``cv_se``, ``fold_rms`` (version 4's ``cv_rms_mm``...:
auto cross-validated point and pose data only, in mm), and ``initial_estimate`` (older
records started from the nominal arm). Version 6 adds ``files``, the hashes of the directory's
files (:mod:`identification.integrity`); an older record is read without them, with a warning."""
READ_VERSIONS = (2, 3, 4, 5, 6)
SIGMA_UNITS = ("mm", "px")
REPORT_JSON = "report.json"
CALIBRATED_URDF = "calibrated.urdf"
NOMINAL_URDF = "nominal.urdf"
SIDE_FILES = (CALIBRATED_URDF, NOMINAL_URDF, POSES_FILE, MODEL_JSON)
"""The files beside report.json whose hashes it records (version 6)."""

OUTLIER_RULE = (
    "candidate: standardised distance to the robust fit > threshold_mm = max(factor x sigma_hat_mm, "
    "Q3 + 2.5 IQR), sigma_hat_mm = median standardised distance / 1.5382; left out only if the "
    "remaining poses determine every parameter and the leave-one-out prediction error does not grow"
)
POSES_DESCRIPTION = (
    "one line per data row: its row (1-based) and file line, the joints (rad), the measured, "
    "calibrated and registered nominal positions (mm, instrument frame) and 1 for an outlier left "
    "out of the fit; residual = measured - calibrated"
)
_REWRITE = "re-run ta40-calib calibrate to write a complete report.json"


class RecordFileError(CalibrationError):
    """A report.json that cannot be read as a calibration record: the file, the key (or
    line) to blame, what is wrong, and what to do."""

    def __init__(self, path: str | Path, reason: str, key: str | None = None, fix: str = _REWRITE,
                 line: int | None = None):
        self.path, self.reason, self.key, self.line = Path(path), reason, key, line
        where = f"{path}, line {line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{'' if key is None else f'key {key!r} '}{reason}; {fix}")


class CalibrationDirectoryError(CalibrationError):
    """A calibration directory that is not one, or lacks a file: which, and what to give."""

    def __init__(self, path: str | Path, reason: str, fix: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path} {reason}: {fix}")


# --------------------------------------------------------------------------- the record


@dataclass(frozen=True)
class RobotRecord:
    urdf: str
    """Where the nominal URDF came from (a path, or ``<urdf text>``)."""
    tool_frame: str
    """The measured frame."""
    joints: tuple[str, ...]
    """The chain's joints, root first: the CSV's joint columns."""


@dataclass(frozen=True)
class DataRecord:
    file: str
    """The measurement file (or ``<memory>``, ``<simulated calibration>``)."""
    n_rows: int
    """Its data rows, outliers included."""


@dataclass(frozen=True)
class MeasurementRecord:
    kind: str
    """What a pose's observation is (:mod:`identification.measurements`): ``"point"``, ``"pose"``."""
    noise: Mapping[str, float] = field(default_factory=dict)
    """The measurement model's stated noise, by name with its unit (a pose's
    ``position_noise_mm``, ``rotation_noise_rad``; none for a point)."""
    reference: Mapping[str, Any] = field(default_factory=dict)
    """What the model was built on beyond its noise (planes: ``plane_ids``, ``normals``,
    ``distances_mm`` of the reference planes their parameters are relative to); empty else."""

    @property
    def distance_unit(self) -> str:
        """Unit of the outlier distances, ``sigma_hat_mm`` and ``threshold_mm``: "mm" for a
        point (unit weights), "sigma" (multiples of the stated noise) for a whitened one."""
        from .measurements import MEASUREMENT_MODELS

        model = MEASUREMENT_MODELS.get(self.kind)  # stated noise: whitened (a tracker's, a pose's, px)
        return "sigma" if self.noise else (model.distance_unit if model else "mm")

    @property
    def position_only(self) -> bool:
        """Whether every residual row is a position (mm): a point, not a pose."""
        from .measurements import MEASUREMENT_MODELS

        model = MEASUREMENT_MODELS.get(self.kind)
        return model is not None and len(model.position_rows) == model.rows


@dataclass(frozen=True)
class OutlierRejection:
    enabled: bool
    sigma_hat_mm: float | None
    """Robust noise estimate behind the threshold (None: rejection off)."""
    threshold_mm: float | None
    factor: float | None
    """threshold_mm / sigma_hat_mm."""
    rule: str
    decision: str
    """Why the candidates were left out, or kept."""
    candidates_kept: tuple[Outlier, ...]
    """Rows beyond the threshold that were kept."""


@dataclass(frozen=True)
class Estimate:
    name: str
    value: float
    std: float
    unit: str
    """"mm" (translations) or "rad" (rotations)."""


@dataclass(frozen=True)
class RegistrationRecord:
    """Instrument frame <- robot base: p_instrument = rotation @ p_base + translation_mm."""

    rotation: tuple[tuple[float, ...], ...]
    """3 rows of 3."""
    translation_mm: tuple[float, ...]

    def transform(self) -> Registration:
        """As the estimator's :class:`~identification.estimation.Registration` (mm)."""
        return Registration(np.array(self.rotation, float), np.array(self.translation_mm, float))

    def homogeneous_m(self) -> NDArray[np.float64]:
        """The placement of the robot's base in the instrument frame, 4x4, m."""
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = self.rotation, np.asarray(self.translation_mm) * 1e-3
        return matrix


@dataclass(frozen=True)
class ResidualStatistics:
    """Distance from a model to the measured point, over poses (mm)."""

    rms_mm: float
    max_mm: float

    @classmethod
    def of(cls, predicted_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]) -> ResidualStatistics:
        dist = np.linalg.norm(predicted_mm - measured_mm, axis=1)
        return cls(rms(dist), float(dist.max()))


@dataclass(frozen=True)
class Observability:
    singular_values: tuple[float, ...]
    """Of the column-scaled identification Jacobian of the fit, largest first (dimensionless)."""
    indices: Mapping[str, float]
    """O1..O5 (:mod:`identification.observability`)."""
    definitions: Mapping[str, str]


@dataclass(frozen=True)
class CandidateRecord:
    """One model's cross-validation (:class:`identification.models.selection.Candidate`)."""

    name: str
    n_parameters: int
    cv_rms: float | None
    """None when skipped."""
    cv_se: float | None
    fold_rms: tuple[float, ...] = ()
    skipped: str = ""


@dataclass(frozen=True)
class InitialRecord:
    """Where the fit started (:attr:`identification.workflow.Calibration.initial`)."""

    kind: str = "nominal"
    """"nominal" (the nominal arm registered on the data) or "axes" (circle point analysis)."""
    circles: str = ""
    """The circle file (for "axes")."""
    joints: tuple[str, ...] = ()
    """q columns whose axis came from a circle."""
    without_circle: tuple[str, ...] = ()
    circle_rms_mm: float | None = None
    """RMS distance of the estimate to its circle points."""
    data_rms_mm: float | None = None
    """RMS distance of the start to the calibration's measured points..."""
    nominal_rms_mm: float | None = None
    """...and of the registered nominal arm (the start it replaced)."""

    def to_dict(self) -> dict[str, Any]:
        if self.kind == "nominal":
            return {"kind": "nominal"}
        return {"kind": self.kind, "circles": self.circles, "joints": list(self.joints),
                "without_circle": list(self.without_circle), "circle_rms_mm": self.circle_rms_mm,
                "data_rms_mm": self.data_rms_mm, "nominal_rms_mm": self.nominal_rms_mm}


@dataclass(frozen=True)
class ModelRecord:
    """The error model fitted, and how it was chosen."""

    name: str = "geometric"
    requested: str = "geometric"
    terms: tuple[Mapping[str, Any], ...] = ()
    """The joint terms, as model.json holds them (:func:`identification.models.terms_to_json`)."""
    candidates: tuple[CandidateRecord, ...] = ()
    """Every candidate of ``auto``, smallest first; empty when the model was given."""
    folds: int | None = None
    seed: int | None = None
    reason: str = ""
    unit: str = "mm"
    """Of the candidates' CV values: mm, or px for a camera."""

    @property
    def rule(self) -> str:
        return SELECTION_RULE if self.candidates else ""


SELECTION_RULE = (
    "k-fold cross-validation on the calibration rows (seeded folds): the smallest model whose CV RMS "
    "no larger model beats by more than that larger model's standard error (std of its fold RMS / "
    "sqrt(k)); never one worse than geometric on CV"
)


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
    """The text of model.json, the complete model (:mod:`identification.model`); empty for a
    record read from a directory without one (schema version 2)."""
    instrument: tuple[Estimate, ...] = ()
    """The instrument's own parameters estimated with the arm (reflector offsets, mm in the
    tool frame), with their standard deviations; none for a point or a pose."""
    sigma_unit: str = "mm"
    """Unit of ``sigma``: "mm", or "px" for a camera."""
    initial: InitialRecord = field(default_factory=InitialRecord)
    """Where the fit started (version 5; older records: the nominal arm)."""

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
        result = calibration.result
        if not result.converged:
            raise DataFileError(
                calibration.data.source, f"the solver did not converge ({result.message}); last RMS "
                f"residual {result.rms_residual_mm:.4g} mm; {_likely_cause(calibration)}. Nothing was written"
            )
        return _from_calibration(robot, calibration)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of report.json, as Python values (module docstring)."""
        rejection = self.outlier_rejection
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
            "outliers": [_outlier_json(o) for o in self.outliers],
            "outlier_rejection": {
                "enabled": rejection.enabled,
                "sigma_hat_mm": rejection.sigma_hat_mm,
                "threshold_mm": rejection.threshold_mm,
                "factor": rejection.factor,
                "rule": rejection.rule,
                "decision": rejection.decision,
                "candidates_kept": [_outlier_json(o) for o in rejection.candidates_kept],
            },
            "fixed_parameters": list(self.fixed),
            "undetermined": [{"parameter": u.parameter, "cause": u.cause, "reason": u.reason}
                             for u in self.undetermined],
            "warnings": list(self.warnings),
            "identifiable_parameters": list(self.identifiable),
            "eliminated": [
                {"parameter": e.parameter, "rule": e.rule,
                 "absorbed_by": [{"parameter": n, "coefficient": c} for n, c in e.absorbed_by]}
                for e in self.eliminated
            ],
            "estimates": {e.name: {"value": e.value, "std": e.std, "unit": e.unit} for e in self.estimates},
            "instrument_estimates": {e.name: {"value": e.value, "std": e.std, "unit": e.unit}
                                     for e in self.instrument},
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
            "model": {
                "name": self.model.name,
                "requested": self.model.requested,
                "terms": [dict(t) for t in self.model.terms],
                "selection": None if not self.model.candidates else {
                    "folds": self.model.folds, "seed": self.model.seed, "rule": self.model.rule,
                    "reason": self.model.reason, "unit": self.model.unit,
                    "candidates": [{"name": c.name, "n_parameters": c.n_parameters, "cv_rms": c.cv_rms,
                                    "cv_se": c.cv_se, "fold_rms": list(c.fold_rms),
                                    "skipped": c.skipped} for c in self.model.candidates],
                },
            },
        }
        files[REPORT_JSON] = _report_hash(content)
        return content

    def side_files(self) -> dict[str, str]:
        """The texts of the files beside report.json, by name, as :meth:`write` writes them."""
        files = {CALIBRATED_URDF: self.calibrated_urdf, NOMINAL_URDF: self.nominal_urdf,
                 POSES_FILE: format_pose_table(self.poses)}
        if self.model_json:
            files[MODEL_JSON] = self.model_json
        return files

    def to_json(self) -> str:
        """The text of report.json (the per-pose table and the URDFs are its side files)."""
        return json.dumps(self.to_dict(), indent=1) + "\n"

    @classmethod
    def from_json(cls, text: str, *, poses: PoseTable, calibrated_urdf: str, nominal_urdf: str,
                  source: str | Path = "<json>", model_json: str = "") -> CalibrationRecord:
        """The record of a report.json text and its side files, every key checked
        (:class:`RecordFileError` names ``source`` and the key)."""
        content = _parse(text, source)
        _check_poses(content, poses, source)
        return cls(**content.fields, poses=poses, calibrated_urdf=calibrated_urdf,
                   nominal_urdf=nominal_urdf, source=str(source), model_json=model_json)

    @classmethod
    def read(cls, directory: str | Path, accept_modified: bool = False) -> CalibrationRecord:
        """The calibration in ``directory`` (written by ``calibrate``), every file checked: the
        hashes report.json records, and its numbers (:mod:`identification.integrity`;
        ``accept_modified``: a file that differs is a warning, not an error)."""
        directory = Path(directory)
        path = _report_path(directory)
        content = _parse(_read_text(path), path)
        verify_files(directory, content.files, content.fields["model"].name, accept_modified)
        urdfs = [_read_text(directory / name) for name in (CALIBRATED_URDF, NOMINAL_URDF)]
        poses = read_pose_table(directory / content.poses_file, len(content.robot.joints),
                                content.fields["data"].n_rows)
        _check_poses(content, poses, path)
        model_path = directory / MODEL_JSON
        model_text = _read_text(model_path) if model_path.exists() else ""
        record = cls(**content.fields, poses=poses, calibrated_urdf=urdfs[0], nominal_urdf=urdfs[1],
                     source=str(path), model_json=model_text)
        _check_estimates(record, path)
        return record

    def write(self, directory: str | Path, force: bool = False) -> Path:
        """Write calibrated.urdf, nominal.urdf, report.json and poses.csv into ``directory``,
        atomically (all of them or none); return it. For the TA-40 also
        ta40_calibrated_dh.urdf, the same arm in DH-offset form (:mod:`identification.dh_export`).

        ``force`` replaces a previous output of ta40-calib only, never a directory that
        holds the data file or the URDF (:func:`identification.outputs.check_output_dir`).
        """
        text = self.to_json()
        log.info("writing %s (%d poses)", directory, len(self.poses))
        with atomic_output_dir(directory, force, inputs=(self.data.file, self.robot.urdf)) as tmp:
            for name, side in self.side_files().items():  # the bytes report.json hashes
                (tmp / name).write_bytes(side.encode("utf-8"))
            (tmp / REPORT_JSON).write_text(text, encoding="utf-8")
            dh_urdf = _dh_offset_urdf(self)
            if dh_urdf is not None:  # the TA-40: its calibrated URDF in DH-offset form too
                from .dh_export import DH_URDF

                (tmp / DH_URDF).write_text(dh_urdf, encoding="utf-8")
        return Path(directory)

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


def _dh_offset_urdf(record: CalibrationRecord) -> str | None:
    """The calibrated URDF in the TA-40's DH-offset form, or None for another arm."""
    from .dh_export import dh_offset_urdf, export_calibration, ta40_table_of

    table = ta40_table_of(record.nominal_robot())
    return None if table is None else dh_offset_urdf(export_calibration(record), table)


def _robot(text: str, tool_frame: str, source: str) -> Robot:
    """A Robot from URDF text, named after the file it stands for."""
    try:
        robot = Robot.from_urdf(text, tool_frame)
    except URDFError as err:
        raise URDFError(source, err.reason) from err
    except CalibrationError as err:  # the tool frame is not in it
        raise URDFError(source, str(err)) from err
    return Robot(robot.model, robot.tool_frame, source, robot.urdf)


def _outlier_json(o: Outlier) -> dict[str, Any]:
    return {"row": o.row, "line": o.line, "distance_mm": o.distance_mm}


def _noise_settings(model: MeasurementModel) -> dict[str, float]:
    """A measurement model's stated noise, by attribute name with its unit (``position_noise_mm``,
    ``rotation_noise_rad`` of a pose; ``tracker_radial_mm``, ``tracker_angular_urad`` of a
    tracker's noise model); none for unit weights, whose noise is estimated."""
    out = {name: float(value) for name, value in vars(model).items()
           if "noise" in name and isinstance(value, (int, float))}
    tracker = getattr(model, "noise", None)
    if tracker is not None:
        out.update(tracker_radial_mm=float(tracker.radial_mm),
                   tracker_angular_urad=float(tracker.angular_urad))
    return out


def _reference_settings(model: MeasurementModel) -> dict[str, Any]:
    """What ``model`` was built on beyond its noise, as JSON values: the reference planes of
    planes (their parameters are small changes of them); nothing for the others."""
    from .measurements import PlanesMeasurement

    if not isinstance(model, PlanesMeasurement):
        return {}
    return {"plane_ids": list(model.plane_ids), "normals": model.normals.tolist(),
            "distances_mm": np.asarray(model.distances_mm, float).tolist()}


def _fit_residuals(result: CalibrationResult, measured: NDArray[np.float64],
                   calibrated: NDArray[np.float64],
                   outlier: NDArray[np.bool_]) -> ResidualStatistics:
    """The fit's residual statistics in mm: its own for a position measurement; for a camera
    (pixels), those of the rays' points at the calibrated depth, poses of the fit."""
    if result.measurement.reading_size != 2:
        return ResidualStatistics(result.rms_residual_mm, result.max_residual_mm)
    return ResidualStatistics.of(calibrated[~outlier], measured[~outlier])


def _pose_positions(calibration: Calibration) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(measured, calibrated, nominal registered) positions per data row, (N, 3) mm.

    For a point or a pose, the tool point; for several reflectors, the first reflector seen
    in that row (for a camera the first target camera 1 sees, else camera 2, its pixel as the
    point on its ray at the calibrated depth, in camera 1's frame), and the nominal model is
    the arm at zero errors with the offsets and registration the fit started from; for plane
    touches (robot root frame), the calibrated tool point, its foot on its estimated plane as
    "measured", and the nominal arm's point.
    """
    result, data = calibration.result, calibration.data
    em, model = result.error_model, result.measurement
    if data.readings is None:
        nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
        registered = register_points(nominal, data.positions_mm).apply(nominal)
        return data.positions_mm, result.predict_mm(data.q_rad), registered
    registration = model.register(em, data)
    start = model.initial_instrument(em, data, registration)
    from .measurements import CameraMeasurement, PlanesMeasurement

    if isinstance(model, CameraMeasurement):  # targets in the optical frame; a pixel as its ray's point
        targets = model.target_positions_mm(em, result.x, result.instrument, result.registration, data.q_rad)
        zero = np.zeros(em.n_parameters)
        start_targets = model.target_positions_mm(em, zero, start, registration, data.q_rad)
        measured, first = model.ray_points_mm(data, targets, result.instrument)
        rows = np.arange(len(data))
        return measured, targets[rows, first], start_targets[rows, first]
    if isinstance(model, PlanesMeasurement):  # the tool point, and its foot on its estimated plane
        calibrated = result.predict_mm(data.q_rad)
        normals = model.planes(result.instrument)[0][model.plane_index(data)]
        residual = model.observations(data) - result.predict_observations(data)  # every row, outliers too
        touched = calibrated + residual[:, :1] * normals
        nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
        return touched, calibrated, nominal
    nominal = model.linearize(em, np.zeros(em.n_parameters), start, registration, data).predicted
    calibrated = result.predict_observations(data)
    seen = model.mask(data).reshape(len(data), -1, 3).all(axis=2)
    first = np.argmax(seen, axis=1)
    rows = np.arange(len(data))

    def pick(values: np.ndarray) -> np.ndarray:
        return values.reshape(len(data), -1, 3)[rows, first]

    return pick(model.observations(data)), pick(calibrated), pick(nominal)


@single_blas_thread
def _from_calibration(robot: Robot, calibration: Calibration) -> CalibrationRecord:
    result, data = calibration.result, calibration.data
    em = result.error_model
    measured, calibrated, nominal_registered = _pose_positions(calibration)
    outlier = np.zeros(len(data), bool)
    outlier[[o.row - 1 for o in calibration.outliers]] = True
    poses = PoseTable(
        row=np.arange(1, len(data) + 1),
        line=np.asarray(data.lines or range(1, len(data) + 1)),
        q_rad=data.q_rad, measured_mm=measured,
        calibrated_mm=np.round(calibrated, 9),
        nominal_registered_mm=np.round(nominal_registered, 9), outlier=outlier,
    )
    sigma_hat, threshold = calibration.sigma_hat_mm, calibration.threshold_mm
    return CalibrationRecord(
        robot=RobotRecord(robot.source, robot.tool_frame, tuple(em.joint_names)),
        data=DataRecord(data.source, len(data)),
        measurement=MeasurementRecord(result.measurement.kind, _noise_settings(result.measurement),
                                      _reference_settings(result.measurement)),
        n_poses=result.n_poses,
        outliers=calibration.outliers,
        outlier_rejection=OutlierRejection(
            enabled=threshold is not None, sigma_hat_mm=sigma_hat, threshold_mm=threshold,
            factor=threshold / sigma_hat if threshold and sigma_hat else None,
            rule=OUTLIER_RULE, decision=calibration.outlier_decision,
            candidates_kept=calibration.kept_candidates,
        ),
        undetermined=calibration.undetermined,
        warnings=calibration.warnings,
        identifiable=tuple(result.identifiable.names),
        eliminated=tuple(result.identifiable.eliminated),
        estimates=tuple(Estimate(name, value, std, em.layout[name].unit)
                        for name, (value, std) in result.estimates.items()),
        registration=RegistrationRecord(tuple(map(tuple, result.registration.rotation.tolist())),
                                        tuple(result.registration.translation_mm.tolist())),
        residuals=_fit_residuals(result, measured, calibrated, outlier),
        sigma=result.sigma_mm,
        sigma_unit=result.measurement.sigma_unit,
        initial=_initial_record(calibration),
        nominal_registered=ResidualStatistics.of(nominal_registered, measured),
        condition_number=result.condition_number,
        iterations=result.iterations,
        converged=result.converged,
        solver_message=result.message,
        observability=Observability(tuple(result.singular_values.tolist()),
                                    observability_indices(result.singular_values, result.n_poses),
                                    dict(INDEX_NAMES)),
        poses=poses,
        calibrated_urdf=calibrated_urdf(calibration.geometric_result),
        nominal_urdf=robot.urdf or "",
        model=_model_record(calibration),
        model_json=model_json(result, _model_name(calibration), JointRange.of(data.q_rad[~outlier]),
                              calibration.residual_gp),
        instrument=tuple(Estimate(p.name, value, std, p.unit) for p, (value, std)
                         in zip(result.measurement.instrument_layout, result.instrument_estimates.values())),
    )


def _model_name(calibration: Calibration) -> str:
    if calibration.selection is not None:
        return calibration.selection.chosen
    return calibration.requested_model


def _model_record(calibration: Calibration) -> ModelRecord:
    em = calibration.result.error_model
    terms = tuple(terms_to_json(em.resolved_terms)) if isinstance(em, NonGeometricModel) else ()
    selection = calibration.selection
    if selection is None:
        return ModelRecord(_model_name(calibration), calibration.requested_model, terms)

    def finite(v: float) -> float | None:
        return None if not np.isfinite(v) else float(v)

    candidates = tuple(CandidateRecord(c.name, c.n_parameters, finite(c.cv_rms), finite(c.cv_se),
                                       c.fold_rms, c.skipped) for c in selection.candidates)
    return ModelRecord(selection.chosen, calibration.requested_model, terms, candidates, selection.folds,
                       selection.seed, selection.reason, selection.unit)


def _initial_record(calibration: Calibration) -> InitialRecord:
    estimate = calibration.initial
    if estimate is None:
        return InitialRecord()
    return InitialRecord("axes", estimate.source, tuple(f"q{c.joint + 1}" for c in estimate.circles),
                         tuple(f"q{j + 1}" for j in estimate.without_circle), estimate.circle_rms_mm,
                         estimate.data_rms_mm, estimate.nominal_rms_mm)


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


def _check_estimates(record: CalibrationRecord, path: Path) -> None:
    """Every estimate of report.json is finite, and the arm's plausible
    (:func:`identification.integrity.check_parameter`); the instrument's (a camera's placement,
    a reflector's offset) are not errors of the arm, and only finite."""
    from .error_model import ErrorModel

    bounds = plausible_error_bounds(ErrorModel(record.nominal_robot()))
    for e in record.estimates:
        check_parameter(e.name, e.value, e.unit, bounds, path, f"estimates.{e.name}.value")
    for e in record.instrument:
        key = f"instrument_estimates.{e.name}.value"
        check_parameter(e.name, e.value, e.unit, (np.inf, np.inf), path, key)


def check_directory(directory: str | Path, accept_modified: bool = False) -> None:
    """Check a calibration directory as :meth:`CalibrationRecord.read` does (report.json, the
    hashes of its files, model.json for a model beyond geometric), for a command that reads
    its files itself (``predict``, ``validate``)."""
    CalibrationRecord.read(directory, accept_modified)


def read_robot_record(directory: str | Path) -> RobotRecord:
    """The robot of the calibration in ``directory``: its report.json read and checked
    whole, as :meth:`CalibrationRecord.read` checks it, but not the per-pose file or the
    URDFs (``validate`` needs the tool frame only)."""
    path = _report_path(Path(directory))
    return _parse(_read_text(path), path).robot


def read_measurement_record(directory: str | Path) -> MeasurementRecord:
    """The measurement of the calibration in ``directory``: its report.json read and checked
    whole, as :func:`read_robot_record` reads it (``validate`` picks what to compare by it)."""
    path = _report_path(Path(directory))
    return _parse(_read_text(path), path).fields["measurement"]


def _likely_cause(calibration: Calibration) -> str:
    """The most likely reason a fit did not converge, for the message."""
    result = calibration.result
    bound_mm = plausible_error_bounds(result.error_model)[0]
    if result.rms_residual_mm > bound_mm:
        return (f"the residuals are larger than any real arm's error ({bound_mm:.3g} mm, 5% of the "
                f"reach): the data may belong to another robot (pass its URDF with --urdf) or be in "
                "other units")
    if result.condition_number > 1e6:
        return (f"the poses determine some parameters very poorly (condition number "
                f"{result.condition_number:.3g}): measure more varied poses")
    return "the problem is very ill-conditioned; please report it with the data"


def write_calibration(out: str | Path, robot: Robot, calibration: Calibration, force: bool = False) -> Path:
    """Write the calibration of ``robot`` into ``out``: calibrated.urdf, nominal.urdf,
    report.json and poses.csv, all or none (``CalibrationRecord.from_calibration(robot,
    calibration).write(out, force)``)."""
    return CalibrationRecord.from_calibration(robot, calibration).write(out, force)


# --------------------------------------------------------------------------- reading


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


class _Fields:
    """Typed access to a parsed report.json; every failure names the file and the key."""

    def __init__(self, path: str | Path, root: Any):
        self.path, self.root = path, root

    def fail(self, key: str, reason: str) -> RecordFileError:
        return RecordFileError(self.path, reason, key)

    def get(self, key: str, node: Any = None, prefix: str = "") -> Any:
        node = self.root if node is None else node
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise self.fail(prefix + key, "is missing")
            node = node[part]
        return node

    def number(self, key: str, node: Any = None, prefix: str = "", bound: float = np.inf) -> float:
        """A number; beyond +-``bound`` (a stated range) refused."""
        value = self.get(key, node, prefix)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(prefix + key, f"must be a number, not {value!r}")
        if abs(value) > bound:
            raise self.fail(prefix + key, f"is {value:.4g}, beyond +-{bound:.6g}: no calibration has it")
        return float(value)

    def optional_number(self, key: str, node: Any = None, prefix: str = "") -> float | None:
        """A number, or None where report.json holds null (say, outlier rejection off)."""
        return None if self.get(key, node, prefix) is None else self.number(key, node, prefix)

    def integer(self, key: str, node: Any = None, prefix: str = "") -> int:
        value = self.get(key, node, prefix)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(prefix + key, f"must be an integer, not {value!r}")
        return value

    def text(self, key: str, node: Any = None, prefix: str = "") -> str:
        value = self.get(key, node, prefix)
        if not isinstance(value, str):
            raise self.fail(prefix + key, f"must be a string, not {value!r}")
        return value

    def flag(self, key: str, node: Any = None, prefix: str = "") -> bool:
        value = self.get(key, node, prefix)
        if not isinstance(value, bool):
            raise self.fail(prefix + key, f"must be true or false, not {value!r}")
        return value

    def items(self, key: str, node: Any = None, prefix: str = "") -> list:
        value = self.get(key, node, prefix)
        if not isinstance(value, list):
            raise self.fail(prefix + key, "must be a list")
        return value

    def mapping(self, key: str, what: str) -> dict:
        value = self.get(key)
        if not isinstance(value, dict):
            raise self.fail(key, f"must be an object: {what}")
        return value

    def texts(self, key: str) -> tuple[str, ...]:
        values = self.items(key)
        if not all(isinstance(v, str) for v in values):
            raise self.fail(key, "must be a list of strings")
        return tuple(values)

    def array(self, key: str, shape: tuple[int | None, ...], bound: float = np.inf) -> NDArray[np.float64]:
        try:
            values: NDArray[np.float64] = np.asarray(self.get(key), dtype=float)
        except (TypeError, ValueError) as err:
            raise self.fail(key, "must be an array of numbers") from err
        if values.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, values.shape)):
            want = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
            raise self.fail(key, f"must have shape {want}, got {values.shape}")
        if not np.isfinite(values).all():
            raise self.fail(key, "holds a NaN or infinite value")
        if (np.abs(values) > bound).any():
            raise self.fail(key, f"holds {values[np.abs(values) > bound][0]:.4g}, beyond +-{bound:.6g}: no "
                            "calibration has it")
        return values

    def outliers(self, key: str, node: Any = None, prefix: str = "") -> tuple[Outlier, ...]:
        found = []
        for i, o in enumerate(self.items(key, node, prefix)):
            at = f"{prefix}{key}[{i}]."
            found.append(Outlier(self.integer("row", o, at), self.integer("line", o, at),
                                 self.number("distance_mm", o, at)))
        return tuple(found)


@dataclass(frozen=True)
class _Content:
    """report.json parsed: the record's fields but the side files, and where they are."""

    fields: dict[str, Any]
    poses_file: str
    poses_rows: int
    poses_columns: tuple[str, ...]
    path: str | Path
    files: dict[str, str] | None = None
    """The hashes of the files beside report.json, and for report.json :data:`REPORT_INTACT`
    or not (version 6; None before)."""

    @property
    def robot(self) -> RobotRecord:
        return self.fields["robot"]


def _parse(text: str, path: str | Path) -> _Content:
    """report.json's text as the record's values, every key checked (module docstring)."""
    try:
        root = json.loads(text)
    except json.JSONDecodeError as err:
        raise RecordFileError(path, f"not valid JSON ({err.msg})", line=err.lineno) from err
    if not isinstance(root, dict):
        raise RecordFileError(path, "must hold a JSON object, the calibration record")
    f = _Fields(path, root)
    if "schema" not in root:
        raise f.fail("schema", "is missing: not a calibration record, or one written before schema "
                     f"version {SCHEMA_VERSION}")
    if f.text("schema") != SCHEMA:
        raise f.fail("schema", f"is {root['schema']!r}, not {SCHEMA!r}: not a calibration record")
    version = f.integer("schema_version")
    if version not in READ_VERSIONS:
        raise RecordFileError(path, f"is {version}, and this ta40-calib reads schema version "
                              f"{', '.join(map(str, READ_VERSIONS))} only", "schema_version",
                              fix="read it with the ta40-calib that wrote it, or re-run ta40-calib calibrate")

    robot = RobotRecord(f.text("robot.urdf"), f.text("robot.tool_frame"), f.texts("robot.joints"))
    data = DataRecord(f.text("data.file"), f.integer("data.n_rows"))
    noise = f.mapping("measurement.noise", "name -> number")
    reference = f.mapping("measurement.reference", "name -> value") if version >= 5 else {}
    measurement = MeasurementRecord(f.text("measurement.kind"),
                                    {name: f.number(name, noise, "measurement.noise.") for name in noise},
                                    reference)

    rejection = f.get("outlier_rejection")
    at = "outlier_rejection."
    outlier_rejection = OutlierRejection(
        enabled=f.flag("enabled", rejection, at),
        sigma_hat_mm=f.optional_number("sigma_hat_mm", rejection, at),
        threshold_mm=f.optional_number("threshold_mm", rejection, at),
        factor=f.optional_number("factor", rejection, at),
        rule=f.text("rule", rejection, at),
        decision=f.text("decision", rejection, at),
        candidates_kept=f.outliers("candidates_kept", rejection, at),
    )
    undetermined = tuple(
        Undetermined(f.text("parameter", u, f"undetermined[{i}]."), f.text("cause", u, f"undetermined[{i}]."),
                     f.text("reason", u, f"undetermined[{i}]."))
        for i, u in enumerate(f.items("undetermined"))
    )
    if f.texts("fixed_parameters") != tuple(u.parameter for u in undetermined):
        raise f.fail("fixed_parameters", "must name the parameters of 'undetermined', in its order")

    eliminated = []
    for i, entry in enumerate(f.items("eliminated")):
        at = f"eliminated[{i}]."
        terms = tuple(
            (f.text("parameter", term, f"{at}absorbed_by[{j}]."),
             f.number("coefficient", term, f"{at}absorbed_by[{j}]."))
            for j, term in enumerate(f.items("absorbed_by", entry, at))
        )
        eliminated.append(Elimination(f.text("parameter", entry, at), f.text("rule", entry, at), terms))

    estimates_node = f.mapping("estimates", "name -> {value, std, unit}")
    estimates = tuple(
        Estimate(name, f.number("value", e, f"estimates.{name}.", MAX_POSITION_MM),
                 f.number("std", e, f"estimates.{name}."),
                 f.text("unit", e, f"estimates.{name}."))
        for name, e in estimates_node.items()
    )
    instrument: tuple[Estimate, ...] = ()
    if version >= 3:
        node = f.mapping("instrument_estimates", "name -> {value, std, unit}")
        at = "instrument_estimates"
        instrument = tuple(
            Estimate(name, f.number("value", e, f"{at}.{name}.", MAX_POSITION_MM),
                     f.number("std", e, f"{at}.{name}."),
                     f.text("unit", e, f"{at}.{name}."))
            for name, e in node.items()
        )
    indices = f.mapping("observability.indices", "name -> number")
    definitions = f.mapping("observability.definitions", "name -> text")

    poses_file = f.text("poses.file")
    if Path(poses_file).name != poses_file:
        raise f.fail("poses.file", f"must name a file beside report.json, not {poses_file!r}")
    rotation = f.array("registration.rotation", (3, 3), 1.0 + 1e-6)
    check_rotation(rotation, path, "registration.rotation")
    fields = dict(
        robot=robot,
        data=data,
        measurement=measurement,
        n_poses=f.integer("n_poses"),
        outliers=f.outliers("outliers"),
        outlier_rejection=outlier_rejection,
        undetermined=undetermined,
        warnings=f.texts("warnings"),
        identifiable=f.texts("identifiable_parameters"),
        eliminated=tuple(eliminated),
        estimates=estimates,
        instrument=instrument,
        registration=RegistrationRecord(tuple(map(tuple, rotation.tolist())),
                                        tuple(f.array("registration.translation_mm", (3,),
                                                      MAX_POSITION_MM).tolist())),
        residuals=ResidualStatistics(f.number("rms_residual_mm"), f.number("max_residual_mm")),
        **_sigma(f, version, measurement.kind),
        nominal_registered=ResidualStatistics(f.number("nominal_registered_rms_mm"),
                                              f.number("nominal_registered_max_mm")),
        condition_number=f.number("condition_number"),
        iterations=f.integer("iterations"),
        converged=f.flag("converged"),
        solver_message=f.text("solver_message"),
        observability=Observability(
            tuple(f.array("observability.singular_values", (None,)).tolist()),
            {name: f.number(name, indices, "observability.indices.") for name in indices},
            {name: f.text(name, definitions, "observability.definitions.") for name in definitions},
        ),
    )
    fields["model"] = _parse_model(f, version) if version >= 4 else ModelRecord()
    fields["initial"] = _parse_initial(f) if version >= 5 else InitialRecord()
    files = _parse_files(f, root) if version >= 6 else None
    return _Content(fields, poses_file, f.integer("poses.n_rows"), f.texts("poses.columns"), path, files)


def _report_hash(root: Mapping[str, Any]) -> str:
    """The hash of report.json's content but its own entry in ``files``: its JSON, keys sorted, compact."""
    files = {k: v for k, v in root["files"].items() if k != REPORT_JSON}
    return file_hash(json.dumps({**root, "files": files}, sort_keys=True, separators=(",", ":")))


def _parse_files(f: _Fields, root: dict[str, Any]) -> dict[str, str]:
    """report.json's ``files``: name -> hash of each file beside it, and for report.json
    itself whether its content still has the hash it was written with."""
    files = f.mapping("files", "name -> sha256:<hex>")
    if not all(isinstance(v, str) for v in files.values()) or not set(files) <= {*SIDE_FILES, REPORT_JSON}:
        raise f.fail("files", f"must map some of {', '.join((*SIDE_FILES, REPORT_JSON))} to their hashes")
    if REPORT_JSON in files:
        intact = files[REPORT_JSON] == _report_hash(root)
        files = {**files, REPORT_JSON: REPORT_INTACT if intact else "edited"}
    return files


def _parse_initial(f: _Fields) -> InitialRecord:
    """report.json's ``initial_estimate``, every key checked."""
    kind = f.text("initial_estimate.kind")
    if kind == "nominal":
        return InitialRecord()
    if kind != "axes":
        raise f.fail("initial_estimate.kind", f"must be nominal or axes, not {kind!r}")
    return InitialRecord(kind, f.text("initial_estimate.circles"), f.texts("initial_estimate.joints"),
                         f.texts("initial_estimate.without_circle"),
                         f.number("initial_estimate.circle_rms_mm"), f.number("initial_estimate.data_rms_mm"),
                         f.number("initial_estimate.nominal_rms_mm"))


def _sigma(f: _Fields, version: int, kind: str) -> dict[str, Any]:
    """The record's ``sigma`` and ``sigma_unit``: version 5's keys, checked against its
    ``sigma_mm``; before it only ``sigma_mm``, which held px for a camera."""
    if version < 5:
        return {"sigma": f.number("sigma_mm", bound=MAX_POSITION_MM),
                "sigma_unit": "px" if kind == "camera" else "mm"}
    sigma, unit = f.number("sigma", bound=MAX_POSITION_MM), f.text("sigma_unit")
    if unit not in SIGMA_UNITS:
        raise f.fail("sigma_unit", f"is {unit!r}, not one of {', '.join(SIGMA_UNITS)}")
    sigma_mm = f.optional_number("sigma_mm")
    if sigma_mm != (sigma if unit == "mm" else None):
        raise f.fail("sigma_mm", f"must be sigma when sigma_unit is mm and null otherwise, not {sigma_mm!r}")
    return {"sigma": sigma, "sigma_unit": unit}


def _parse_model(f: _Fields, version: int) -> ModelRecord:
    """report.json's ``model``, every key checked (version 4: the CV keys in mm)."""
    terms = f.items("model.terms")
    if not all(isinstance(t, dict) for t in terms):
        raise f.fail("model.terms", "must be a list of objects")
    selection = f.get("model.selection")
    name, requested = f.text("model.name"), f.text("model.requested")
    if selection is None:
        return ModelRecord(name, requested, tuple(terms))
    at = "model.selection."
    suffix = "_mm" if version < 5 else ""
    unit = "mm" if version < 5 else f.text("unit", selection, at)
    if unit not in SIGMA_UNITS:
        raise f.fail(at + "unit", f"must be one of {', '.join(SIGMA_UNITS)}, not {unit!r}")
    candidates = []
    for i, c in enumerate(f.items("candidates", selection, at)):
        where = f"{at}candidates[{i}]."
        folds = f.items("fold_rms" + suffix, c, where)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in folds):
            raise f.fail(where + "fold_rms" + suffix, "must be a list of numbers")
        candidates.append(CandidateRecord(
            f.text("name", c, where), f.integer("n_parameters", c, where),
            f.optional_number("cv_rms" + suffix, c, where), f.optional_number("cv_se" + suffix, c, where),
            tuple(float(v) for v in folds), f.text("skipped", c, where)))
    if name not in {c.name for c in candidates}:
        raise f.fail("model.name", f"is {name!r}, not one of the candidates of model.selection")
    return ModelRecord(name, requested, tuple(terms), tuple(candidates), f.integer("folds", selection, at),
                       f.integer("seed", selection, at), f.text("reason", selection, at), unit)


def _check_poses(content: _Content, poses: PoseTable, path: str | Path) -> None:
    """The per-pose table is the one report.json describes."""
    name, n_rows = content.poses_file, content.fields["data"].n_rows
    flagged = {int(i) + 1 for i in np.flatnonzero(poses.outlier)}
    problems = [
        ("data.n_rows", n_rows == len(poses), f"is {n_rows}, but {name} holds {len(poses)} rows"),
        ("poses.n_rows", content.poses_rows == len(poses),
         f"is {content.poses_rows}, but {name} holds {len(poses)} rows"),
        ("robot.joints", poses.n_joints == len(content.robot.joints),
         f"names {len(content.robot.joints)} joints, but {name} has {poses.n_joints}"),
        ("poses.columns", list(content.poses_columns) == poses.columns,
         f"must be the header of {name}, {','.join(poses.columns)}"),
        ("outliers", flagged == {o.row for o in content.fields["outliers"]},
         f"does not list the rows {name} flags as outliers"),
    ]
    for key, ok, reason in problems:
        if not ok:
            raise RecordFileError(path, reason, key)
