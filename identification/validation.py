"""Held-out validation: errors of the nominal and the calibrated arm on poses the fit has
not seen, for every instrument, in the measurement's own units.

    check = validate("out", read_measurements("valid.csv", 6))        # a calibration directory
    check = validate(record, heldout)                                  # or one in memory
    check = validate("out/calibrated.urdf", heldout, nominal=robot)   # or a URDF file
    check = validate("out", pixels, cameras=[read_camera_info("cam.yaml")])  # a camera's

*Before* is the nominal model with the instrument best fitted to the held-out data
themselves (the best an uncalibrated arm can do); *after* is, with no fitting, what was
given: for a calibration (a directory, a record) its complete model, model.json
(:class:`identification.calibrated_model.CalibratedModel`, joint terms and the data's ``payload_kg``
included) where it has one, else the calibrated URDF; for a calibrated URDF file that file
alone. *after_urdf* is the calibrated URDF alone (the geometric approximation, tool points
only), and *after_complete* the complete model of model.json when there is one;
``evaluated`` says which of them *after* is. A calibration directory is checked whole first
(:mod:`identification.integrity`: its files' hashes), so a calibrated.urdf edited beside
its model.json is refused, or with ``accept_modified`` evaluated as it is.

What is compared, per held-out file (it must be of the calibration's kind):

* tool points ``x,y,z`` (a point or a pose calibration): each pose's distance, mm; before:
  the nominal model registered by Kabsch on the held-out points;
* poses ``x,y,z,qx,qy,qz,qw`` (a pose calibration): each pose's position distance, mm, and
  orientation error, the angle of log3(R_measured^T R_predicted), deg;
* several reflectors ``x1,y1,z1,...``: each seen reflector's distance, mm, with the
  calibration's offsets;
* a camera's pixels ``u1,v1,...``: each seen target's pixel distance, px, with the
  calibrated camera pose(s) and target offsets (the intrinsics: ``cameras``, as calibrate
  took them);
* plane touches ``plane``: each touch's distance from its calibrated plane, mm.

For the instruments, *before* fits the instrument's parameters (its frame, frame 0's
errors; reflector or target offsets, camera 2's pose, plane placements) to the held-out
data with the arm nominal, started as calibrate starts; *after* uses the record's
registration and ``instrument_estimates``. Unseen entries (empty cells) are skipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import URDFError
from ta40_pin.robot import Robot

from .calibrated_model import MODEL_JSON, CalibratedModel
from .data import DataFileError, MeasurementSet
from .determinability import plausible_error_bounds
from .estimation import register_points
from .kinematic_errors import ErrorModel
from .record import (
    NOMINAL_URDF,
    REPORT_JSON,
    CalibrationRecord,
    RecordFileError,
    ResidualStatistics,
    as_record,
    read_robot_record,
)
from .threads import single_blas_thread
from .workflow import Calibration, load_robot

if TYPE_CHECKING:
    from .instruments import CameraIntrinsics, MeasurementModel

__all__ = ["Validation", "nominal_beside", "position_errors", "validate"]

@dataclass(frozen=True)
class Validation:
    n_poses: int
    before: dict[str, float]
    """Nominal model, best-fit registered on these data: rms_mm, max_mm."""
    after: dict[str, float]
    """The complete calibrated model as written, no fitting: rms_mm, max_mm."""
    after_urdf: dict[str, float] | None = None
    """The calibrated URDF alone (geometric errors only), no fitting."""
    model: str = "geometric"
    """The model behind ``after`` (model.json's; ``geometric`` for a URDF alone)."""
    evaluated: str = "model.json"
    """What ``after`` is: ``model.json`` (the complete model) or ``urdf`` (a calibrated URDF alone)."""
    after_complete: dict[str, float] | None = None
    """The complete model of model.json (None: there is none), tool points only."""
    measurement: str = "point"
    """What was compared: ``point`` (tool positions), ``pose``, ``reflectors``, ``camera``, ``planes``."""
    unit: str = "mm"
    """Unit of ``before`` and ``after`` (their keys ``rms_<unit>``, ``max_<unit>``): mm, or px
    for a camera; a pose's orientation errors are in deg (``rms_deg``, ``max_deg``)."""
    n_readings: int | None = None
    """Readings compared (seen reflectors, target pixels, touches, poses); None: one per pose."""


def position_errors(predicted_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]) -> dict[str, float]:
    """RMS and max of the per-pose distance, mm."""
    stats = ResidualStatistics.of(predicted_mm, measured_mm)
    return {"rms_mm": stats.rms_mm, "max_mm": stats.max_mm}


def nominal_beside(calibrated_urdf: str | Path, tool_frame: str | None = None) -> Robot:
    """The nominal robot of a calibrated URDF: ``nominal.urdf`` beside it, with the tool frame
    of ``report.json`` beside it (checked whole, :func:`identification.record.read_robot_record`)
    unless ``tool_frame`` is given."""
    directory = Path(calibrated_urdf).parent
    beside = directory / NOMINAL_URDF
    if not beside.exists():
        raise URDFError(str(beside), "not found: pass the nominal robot with --urdf (and --tool-frame)")
    if tool_frame is None and (directory / REPORT_JSON).exists():
        tool_frame = read_robot_record(directory).tool_frame
    return load_robot(beside, tool_frame)


@single_blas_thread
def validate(
    calibrated: CalibrationRecord | Calibration | str | Path,
    data: MeasurementSet,
    nominal: Robot | None = None,
    cameras: Sequence[CameraIntrinsics] = (),
    accept_modified: bool = False,
) -> Validation:
    """Errors on held-out data before and after calibration, in the measurement's units.

    ``calibrated`` is a calibration (a :class:`CalibrationRecord`, a :class:`Calibration`
    or a directory written by ``calibrate``), or a calibrated URDF file. The nominal robot
    is ``nominal`` if given, else the calibration's own (``nominal.urdf`` beside a URDF
    file, :func:`nominal_beside`).

    Refuses files that do not belong together: a calibrated URDF whose chain is not the
    nominal robot's, held-out data the nominal model cannot be this robot for (more than
    twice a real arm's largest error after best-fit registration), and a calibration that
    is more than ten times worse than the registered nominal model (another arm or another
    instrument set-up).

    Held-out readings of an instrument (a pose's orientation, several reflectors, a
    camera's pixels, plane touches) are compared as that instrument measures them (module
    docstring); ``cameras``: the intrinsics of a camera calibration, one per camera. Data
    of another kind than the calibration's are refused, naming the file. A calibration
    directory (or the one a URDF file is in) is read whole, its files' hashes checked
    (``accept_modified``: :meth:`identification.record.CalibrationRecord.read`).

    Args:
        calibrated: A calibration, a calibration directory, or a calibrated URDF file.
        data: Held-out measurements, of the calibration's kind.
        nominal: The nominal robot; None: the calibration's own.
        cameras: A camera calibration's intrinsics, one per camera.
        accept_modified: Read a calibration directory whose files' hashes do not match.

    Returns:
        The errors before (registered nominal) and after calibration, in the measurement's units.
    """
    if isinstance(calibrated, (str, Path)) and not Path(calibrated).is_dir():
        beside = Path(calibrated).parent
        record = CalibrationRecord.read(beside, accept_modified) if (beside / REPORT_JSON).exists() else None
        compared = _compared("point" if record is None else record.measurement.kind, data, str(calibrated))
        if record is not None and compared != "point":
            return _validate_instrument(record, data, nominal, cameras)
    else:
        record = (CalibrationRecord.read(calibrated, accept_modified) if isinstance(calibrated, (str, Path))
                  else as_record(calibrated))
        if _compared(record.measurement.kind, data, record.source) != "point":
            return _validate_instrument(record, data, nominal, cameras)
        return _validate_points(record, data, nominal)
    return _validate_points(calibrated, data, nominal)


def _compared(kind: str, data: MeasurementSet, calibration: str) -> str:
    """What to compare held-out ``data`` on for a calibration of ``kind``: ``point`` (tool
    positions; a point or a pose calibration, a point or pose file), or the instrument's own
    readings; data of another kind are refused."""
    from .instruments import MEASUREMENT_MODELS

    given = data.measurement_kind
    recorded, held_out = MEASUREMENT_MODELS.get(kind), MEASUREMENT_MODELS.get(given)
    if recorded is not None and held_out is not None and recorded.tool_points and held_out.tool_points:
        return given if kind == given and given != "point" else "point"
    # a board's pixels are a camera's: data of the kind whose instrument the recorded one extends
    extends = recorded is not None and held_out is not None and issubclass(recorded, held_out)
    if given != kind and not extends:
        raise DataFileError(
            data.source, f"holds {given} readings (header {_header(given)}), but the calibration "
            f"{calibration} was made from {kind} readings: validate it with held-out data of its kind "
            f"(header {_header(kind)})")
    return kind


def _header(kind: str) -> str:
    """The header of held-out data of ``kind``, for messages (the kind itself if none is registered)."""
    from .instruments import MEASUREMENT_MODELS

    instrument = MEASUREMENT_MODELS.get(kind)
    return instrument.header if instrument is not None and instrument.header else kind


def _validate_points(calibrated: CalibrationRecord | Calibration | str | Path, data: MeasurementSet,
                     nominal: Robot | None) -> Validation:
    """Tool points (the module docstring's first case)."""
    complete: CalibratedModel | None = None
    if isinstance(calibrated, (str, Path)) and not Path(calibrated).is_dir():
        nominal = nominal_beside(calibrated) if nominal is None else nominal
        calibrated_robot = Robot.from_urdf(calibrated, nominal.tool_frame)
        beside = Path(calibrated).with_name(MODEL_JSON)
        if beside.exists():
            complete = CalibratedModel.from_text(beside.read_text(encoding="utf-8"), nominal, beside)
    else:
        record = as_record(calibrated)
        nominal = record.nominal_robot() if nominal is None else nominal
        calibrated_robot = record.calibrated_robot()
        if record.model_json:
            complete = CalibratedModel.from_text(record.model_json, nominal, record._side_file(MODEL_JSON))
    name = calibrated_robot.source
    em_after, em_before = ErrorModel(calibrated_robot), ErrorModel(nominal)
    if em_after.joint_names != em_before.joint_names:
        raise URDFError(
            name, f"its chain to {nominal.tool_frame!r} has the joints "
            f"{', '.join(em_after.joint_names)}, but the nominal robot {nominal.source} has "
            f"{', '.join(em_before.joint_names)}: the files do not belong together"
        )
    if em_after.n_joints != data.n_joints:
        raise DataFileError(
            data.source, f"{data.n_joints} joint columns, but {name} has "
            f"{em_after.n_joints} joints in its chain"
        )
    after_urdf = em_after.positions_mm(np.zeros(em_after.n_parameters), data.q_rad)
    after_complete = None if complete is None else position_errors(
        complete.positions_mm(data.q_rad, data.payload_kg), data.positions_mm)
    urdf_given = isinstance(calibrated, (str, Path)) and not Path(calibrated).is_dir()
    nominal_mm = em_before.positions_mm(np.zeros(em_before.n_parameters), data.q_rad)
    registered = register_points(nominal_mm, data.positions_mm).apply(nominal_mm)
    urdf_errors = position_errors(after_urdf, data.positions_mm)
    evaluated = "urdf" if urdf_given or after_complete is None else "model.json"
    check = Validation(
        n_poses=len(data),
        before=position_errors(registered, data.positions_mm),
        after=after_complete if evaluated == "model.json" and after_complete is not None else urdf_errors,
        after_urdf=urdf_errors,
        model="geometric" if complete is None or evaluated == "urdf" else complete.name,
        evaluated=evaluated,
        after_complete=after_complete,
    )
    bound = plausible_error_bounds(em_before)[0]
    if check.before["rms_mm"] > 2.0 * bound:
        raise DataFileError(
            data.source, f"the nominal model of {nominal.source} misses these held-out points by "
            f"{check.before['rms_mm']:.4g} mm RMS after best-fit registration, more than twice any "
            f"real arm's error ({bound:.4g} mm): they may belong to another robot (--urdf) or be in "
            "other units (--length-unit)"
        )
    if check.after["rms_mm"] > 10.0 * check.before["rms_mm"] and check.after["rms_mm"] > 1.0:
        raise DataFileError(
            data.source, f"after calibration the RMS error is {check.after['rms_mm']:.4g} mm, "
            f"against {check.before['rms_mm']:.4g} mm for the registered nominal model: the files "
            f"probably do not belong together (the calibration {name}, the nominal robot and "
            "these held-out data must come from one arm and one instrument set-up)"
        )
    return check


def _validate_instrument(record: CalibrationRecord, data: MeasurementSet, nominal: Robot | None,
                         cameras: Sequence[CameraIntrinsics]) -> Validation:
    """An instrument's own readings (a pose, reflectors, a camera, planes): module docstring."""
    from .estimation import fit_data
    from .redundancy import analytical_elimination

    nominal = record.nominal_robot() if nominal is None else nominal
    em = ErrorModel(nominal)
    if em.n_joints != data.n_joints:
        raise DataFileError(data.source, f"{data.n_joints} joint columns, but {nominal.source} has "
                            f"{em.n_joints} joints in its chain")
    kind = record.measurement.kind
    model = _recorded_model(record, em, data, cameras)  # sized to the held-out data
    recorded = tuple(e.name for e in record.instrument)
    names = tuple(model.instrument_layout.names)
    if names != recorded:
        raise DataFileError(
            data.source, f"its readings need the instrument parameters {_listed(names)}, but the calibration "
            f"{record.source} estimated {_listed(recorded)}: held-out data must come from the "
            "calibration's instrument set-up (the same reflectors, targets, cameras or planes)")

    if record.model_json:
        complete = CalibratedModel.from_text(record.model_json, nominal, record._side_file(MODEL_JSON))
        em_after, x_after, name = complete.error_model, complete.x, complete.name
    else:  # schema version 2: the geometric estimates of report.json
        em_after, x_after, name = em, _estimates(record, em), "geometric"
    instrument = np.array([e.value for e in record.instrument])
    after = model.linearize(em_after, x_after, instrument, record.registration.transform(), data)
    unit = model.sigma_unit  # mm, or px for a camera: the unit of a reading
    after_errors, n_readings = model.reading_errors(after.residual, model.mask(data), unit)

    start = model.held_out_start(em, data)  # planes: fitted to the nominal arm's touches, as calibrate does
    kept = analytical_elimination(em, start)  # the nominal arm: only the instrument frame (frame 0) moves
    frame0 = kept.without([n for n in kept.names if not n.startswith("frame0.")], "validate: the nominal arm")
    fitted, _ = fit_data(em, data, start, frame0)
    before_errors, _ = start.reading_errors(fitted.residuals, start.mask(data), unit)
    check = Validation(n_poses=len(data), before=before_errors, after=after_errors, model=name,
                       measurement=kind, unit=unit, n_readings=n_readings)
    rms_after, rms_before = after_errors[f"rms_{unit}"], before_errors[f"rms_{unit}"]
    if rms_after > 10.0 * rms_before and rms_after > 1.0:
        raise DataFileError(
            data.source, f"after calibration the RMS error is {rms_after:.4g} {unit}, against "
            f"{rms_before:.4g} {unit} for the nominal model with the instrument fitted to these data: the "
            f"files probably do not belong together (the calibration {record.source} and these held-out "
            "data must come from one arm and one instrument set-up)")
    return check


def _recorded_model(record: CalibrationRecord, em: ErrorModel, data: MeasurementSet,
                    cameras: Sequence[CameraIntrinsics]) -> MeasurementModel:
    """The calibration's instrument (``MeasurementModel.from_settings`` of the record's noise and
    reference), sized to held-out ``data`` (of its kind: :func:`_compared`)."""
    from .instruments import SettingsError, instrument_class

    instrument = instrument_class(record.measurement.kind)
    try:
        return instrument.from_settings(em, data, dict(record.measurement.noise),
                                        dict(record.measurement.reference), tuple(cameras), record.source)
    except SettingsError as err:
        raise RecordFileError(record.source, str(err), "measurement.reference",
                              fix=err.fix) from err.__cause__


def _estimates(record: CalibrationRecord, em: ErrorModel) -> NDArray[np.float64]:
    """report.json's estimates as a parameter vector of ``em`` (the others 0)."""
    x = np.zeros(em.n_parameters)
    names = list(em.names)
    for estimate in record.estimates:
        x[names.index(estimate.name)] = estimate.value
    return x


def _listed(names: Sequence[str]) -> str:
    more = ", ..." if len(names) > 4 else ""
    return f"{len(names)} ({', '.join(names[:4])}{more})" if names else "none"
