"""identification: generalized error model, identification Jacobian, redundancy, estimation.

Built on :mod:`ta40_pin` (the robot model); never the other way round.
"""

from .data import DataFileError, MeasurementSet, read_measurements, write_measurements
from .error_model import ErrorModel, parameter_names
from .estimation import CalibrationResult, Registration, calibrate, register_points
from .redundancy import (
    Elimination,
    IdentifiableSet,
    analytical_elimination,
    numerical_elimination,
    stacked_jacobian,
)
from .simulation import SimulatedExperiment, simulate
from .urdf_export import calibrated_urdf
from .workflow import (
    Calibration,
    Outlier,
    UnobservableError,
    Validation,
    calibrate_measurements,
    calibration_report,
    check_measurements,
    load_robot,
    validate,
    write_calibration,
)

__all__ = [
    "DataFileError",
    "MeasurementSet",
    "read_measurements",
    "write_measurements",
    "ErrorModel",
    "parameter_names",
    "CalibrationResult",
    "Registration",
    "calibrate",
    "register_points",
    "Elimination",
    "IdentifiableSet",
    "analytical_elimination",
    "numerical_elimination",
    "stacked_jacobian",
    "SimulatedExperiment",
    "simulate",
    "calibrated_urdf",
    "Calibration",
    "Outlier",
    "UnobservableError",
    "Validation",
    "check_measurements",
    "calibrate_measurements",
    "calibration_report",
    "load_robot",
    "validate",
    "write_calibration",
]
