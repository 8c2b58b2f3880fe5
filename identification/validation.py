"""Held-out validation: position errors of the nominal and the calibrated arm on poses the
fit has not seen.

    check = validate("out", read_measurements("valid.csv", 6))        # a calibration directory
    check = validate(record, heldout)                                  # or one in memory
    check = validate("out/calibrated.urdf", heldout, nominal=robot)   # or a URDF file

*Before* is the nominal model, best-fit registered on the held-out data themselves (the
best an uncalibrated arm can do); *after* is the complete calibrated model as written, with
no fitting: model.json (:class:`identification.model.CalibratedModel`, joint terms and the
data's ``payload_kg`` included) where the calibration has one, else the calibrated URDF;
*after_urdf* is the calibrated URDF alone (the geometric approximation).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, URDFError
from ta40_pin.robot import Robot

from .data import DataFileError, MeasurementSet
from .determinability import plausible_error_bounds
from .error_model import ErrorModel
from .estimation import register_points
from .model import MODEL_JSON, CalibratedModel
from .record import (
    NOMINAL_URDF,
    REPORT_JSON,
    CalibrationRecord,
    ResidualStatistics,
    as_record,
    read_robot_record,
)
from .threads import single_blas_thread
from .workflow import Calibration, load_robot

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
) -> Validation:
    """Position errors on held-out data before and after calibration.

    ``calibrated`` is a calibration (a :class:`CalibrationRecord`, a :class:`Calibration`
    or a directory written by ``calibrate``), or a calibrated URDF file. The nominal robot
    is ``nominal`` if given, else the calibration's own (``nominal.urdf`` beside a URDF
    file, :func:`nominal_beside`).

    Refuses files that do not belong together: a calibrated URDF whose chain is not the
    nominal robot's, held-out data the nominal model cannot be this robot for (more than
    twice a real arm's largest error after best-fit registration), and a calibration that
    is more than ten times worse than the registered nominal model (another arm or another
    instrument set-up).

    It compares tool points: held-out readings of another instrument (several reflectors)
    are refused; check those with :meth:`CalibrationResult.predict_observations`.
    """
    if data.readings is not None:
        raise CalibrationError(f"{data.source}: validate compares the tool point of held-out poses "
                               f"(header q1..qn,x,y,z), and this file holds {data.measurement_kind} readings")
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
    after = after_urdf if complete is None else complete.positions_mm(data.q_rad, data.payload_kg)
    nominal_mm = em_before.positions_mm(np.zeros(em_before.n_parameters), data.q_rad)
    registered = register_points(nominal_mm, data.positions_mm).apply(nominal_mm)
    check = Validation(
        n_poses=len(data),
        before=position_errors(registered, data.positions_mm),
        after=position_errors(after, data.positions_mm),
        after_urdf=position_errors(after_urdf, data.positions_mm),
        model="geometric" if complete is None else complete.name,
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
