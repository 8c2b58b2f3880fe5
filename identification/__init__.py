"""identification: generalized error model, identification Jacobian, redundancy, estimation.

Built on :mod:`ta40_pin` (the robot model); never the other way round. Names are loaded on
first use (PEP 562), so the command line starts without importing what it does not run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ta40_pin._lazy import lazy_exports

_EXPORTS = {
    "DataFileError": "data",
    "MeasurementSet": "data",
    "read_measurements": "data",
    "write_measurements": "data",
    "ErrorModel": "kinematic_errors",
    "parameter_names": "kinematic_errors",
    "CalibrationResult": "estimation",
    "Registration": "estimation",
    "calibrate": "estimation",
    "register_points": "estimation",
    "Elimination": "redundancy",
    "IdentifiableSet": "redundancy",
    "analytical_elimination": "redundancy",
    "numerical_elimination": "redundancy",
    "stacked_jacobian": "redundancy",
    "SimulatedExperiment": "simulation",
    "simulate": "simulation",
    "calibrated_yourdfpy": "urdf_export",
    "calibrated_urdf": "urdf_export",
    "write_report": "report",
    "Calibration": "workflow",
    "CalibrationOptions": "workflow",
    "Outlier": "workflow",
    "UnobservableError": "workflow",
    "check_measurements": "checks",
    "check_input": "checks",
    "ImplausibleEstimateError": "checks",
    "calibrate_measurements": "workflow",
    "load_robot": "workflow",
    "CalibrationRecord": "record",
    "RecordFileError": "record",
    "read_calibration": "record",
    "write_calibration": "record",
    "PoseTable": "pose_table",
    "read_pose_table": "pose_table",
    "Validation": "validation",
    "validate": "validation",
    "plan_poses": "planning",
    "predict_accuracy": "accuracy",
    "RehearsalSetup": "rehearsal",
    "rehearse": "rehearsal",
    "PinocchioPredictor": "compensation",
    "compensate": "compensation",
    "pose_characteristics": "iso9283",
    "export_dh": "dh_export",
}
__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)


if TYPE_CHECKING:  # for type checkers and editors: the same names, imported eagerly
    from .accuracy import predict_accuracy
    from .checks import ImplausibleEstimateError, check_input, check_measurements
    from .compensation import PinocchioPredictor, compensate
    from .data import DataFileError, MeasurementSet, read_measurements, write_measurements
    from .dh_export import export_dh
    from .estimation import CalibrationResult, Registration, calibrate, register_points
    from .iso9283 import pose_characteristics
    from .kinematic_errors import ErrorModel, parameter_names
    from .planning import plan_poses
    from .pose_table import PoseTable, read_pose_table
    from .record import CalibrationRecord, RecordFileError, read_calibration, write_calibration
    from .redundancy import (
        Elimination,
        IdentifiableSet,
        analytical_elimination,
        numerical_elimination,
        stacked_jacobian,
    )
    from .rehearsal import RehearsalSetup, rehearse
    from .report import write_report
    from .simulation import SimulatedExperiment, simulate
    from .urdf_export import calibrated_urdf, calibrated_yourdfpy
    from .validation import Validation, validate
    from .workflow import (
        Calibration,
        CalibrationOptions,
        Outlier,
        UnobservableError,
        calibrate_measurements,
        load_robot,
    )
