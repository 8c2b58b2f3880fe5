"""A calibration's record, computed once from the :class:`~identification.workflow.Calibration`.

Every number that the report, the 3D scene and ``validate`` show is computed by the fit or
here, and carried as a value of the record; readers only read. The texts of the files
beside report.json are made here too: calibrated.urdf, model.json and, for the TA-40,
ta40_calibrated_dh.urdf (:mod:`identification.dh_export`), so that writing a record is
writing its texts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.robot import Robot

from ..data import DataFileError
from ..determinability import plausible_error_bounds
from ..dh_export import dh_offset_urdf, export_dh, ta40_table_of
from ..estimation import CalibrationResult, Registration, register_points
from ..model import model_json
from ..models.nongeometric import NonGeometricModel, terms_to_json
from ..observability import INDEX_NAMES, observability_indices
from ..pose_table import PoseTable
from ..threads import single_blas_thread
from ..urdf_export import calibrated_urdf
from ..workflow import Calibration
from ..workspace import JointRange
from .values import (
    CandidateRecord,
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

if TYPE_CHECKING:
    from ..measurements import MeasurementModel

__all__ = ["OUTLIER_RULE", "record_fields"]

OUTLIER_RULE = (
    "candidate: standardised distance to the robust fit > threshold_mm = max(factor x sigma_hat_mm, "
    "Q3 + 2.5 IQR), sigma_hat_mm = median standardised distance / 1.5382; left out only if the "
    "remaining poses determine every parameter and the leave-one-out prediction error does not grow"
)


def record_fields(robot: Robot, calibration: Calibration) -> dict[str, Any]:
    """The fields of the record of a calibration of ``robot`` (``CalibrationRecord(**fields)``).

    A fit that did not converge has no record: it is refused, with its likely cause.
    """
    result = calibration.result
    if not result.converged:
        raise DataFileError(
            calibration.data.source, f"the solver did not converge ({result.message}); last RMS "
            f"residual {result.rms_residual_mm:.4g} mm; {_likely_cause(calibration)}. Nothing was written"
        )
    return _from_calibration(robot, calibration)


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
    planes (their parameters are small changes of them), a board's points; nothing for the others."""
    from ..measurements import BoardMeasurement, PlanesMeasurement

    if isinstance(model, BoardMeasurement):
        return model.reference_settings()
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
    from ..measurements import CameraMeasurement, PlanesMeasurement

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
def _from_calibration(robot: Robot, calibration: Calibration) -> dict[str, Any]:
    """The record's fields: every value computed from the calibration, the texts of its files too."""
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
    registration = RegistrationRecord(tuple(map(tuple, result.registration.rotation.tolist())),
                                      tuple(result.registration.translation_mm.tolist()))
    urdf = calibrated_urdf(calibration.geometric_result)
    return dict(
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
        registration=registration,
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
        calibrated_urdf=urdf,
        nominal_urdf=robot.urdf or "",
        dh_urdf=_dh_offset_urdf(robot, urdf, registration.transform()),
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


def _dh_offset_urdf(nominal: Robot, calibrated_text: str, registration: Registration) -> str:
    """The calibrated arm in the TA-40's DH-offset form (``dh_export.DH_URDF``), or "" for another
    arm. The calibrated arm is calibrated.urdf's, as Pinocchio reads it: the DH-offset URDF is
    that file's arm to the last digit written, whatever the rounding of its origins."""
    table = ta40_table_of(nominal)
    if table is None:
        return ""
    calibrated = Robot.from_urdf(calibrated_text, nominal.tool_frame)
    return dh_offset_urdf(export_dh(calibrated, nominal, registration), table)
