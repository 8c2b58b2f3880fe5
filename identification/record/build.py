"""A calibration's record, computed once from the :class:`~identification.workflow.Calibration`.

Every number that the report, the 3D scene and ``validate`` show is computed by the fit or
here, and carried as a value of the record; readers only read. The texts of the files
beside report.json are made here too: calibrated.urdf, model.json and, for the TA-40,
ta40_calibrated_dh.urdf (:mod:`identification.dh_export`), so that writing a record is
writing its texts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.robot import Robot

from ..calibrated_model import model_json, terms_json
from ..data import DataFileError
from ..determinability import plausible_error_bounds
from ..dh_export import dh_offset_urdf, export_dh, ta40_table_of
from ..estimation import CalibrationResult, Registration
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
            f"residual {result.rms_residual_mm:.4g} {result.measurement.sigma_unit}; "
            f"{_likely_cause(calibration)}. Nothing was written"
        )
    return _from_calibration(robot, calibration)


def _likely_cause(calibration: Calibration) -> str:
    """The most likely reason a fit did not converge, for the message."""
    result = calibration.result
    bound_mm = plausible_error_bounds(result.error_model)[0]
    if result.measurement.sigma_unit == "mm" and result.rms_residual_mm > bound_mm:  # not pixels
        return (f"the residuals are larger than any real arm's error ({bound_mm:.3g} mm, 5% of the "
                f"reach): the data may belong to another robot (pass its URDF with --urdf) or be in "
                "other units")
    if result.condition_number > 1e6:
        return (f"the poses determine some parameters very poorly (condition number "
                f"{result.condition_number:.3g}): measure more varied poses")
    return "the problem is very ill-conditioned; please report it with the data"



def _fit_residuals(result: CalibrationResult, measured: NDArray[np.float64],
                   calibrated: NDArray[np.float64],
                   outlier: NDArray[np.bool_]) -> ResidualStatistics:
    """The fit's residual statistics in mm: its own for a position measurement; for a camera
    (pixels), those of the rays' points at the calibrated depth, poses of the fit."""
    if result.measurement.reading_size != 2:
        return ResidualStatistics(result.rms_residual_mm, result.max_residual_mm)
    return ResidualStatistics.of(calibrated[~outlier], measured[~outlier])


@single_blas_thread
def _from_calibration(robot: Robot, calibration: Calibration) -> dict[str, Any]:
    """The record's fields: every value computed from the calibration, the texts of its files too."""
    result, data = calibration.result, calibration.data
    em = result.error_model
    measured, calibrated, nominal_registered = result.measurement.record_positions(result, data,
                                                                                  calibration.nominal_mm)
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
        measurement=MeasurementRecord(result.measurement.kind, *result.measurement.fitted_settings(result)),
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
        instrument_files=result.measurement.fitted_files(result),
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
    terms = tuple(terms_json(em))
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
