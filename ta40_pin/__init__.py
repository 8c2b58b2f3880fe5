"""ta40_pin: the robot model. DH table, URDF, Pinocchio kinematics, Appendix A."""

from .dh import TA40_DH, DHJoint, DHTable, dh_transforms
from .errors import (
    CalibrationError,
    InputShapeError,
    NonFiniteError,
    ParameterError,
    UnknownFrameError,
    URDFError,
)
from .generalized_errors import ERROR_NAMES, error_transform
from .kinematics import frame_placements, tool_jacobians, tool_positions_m
from .robot import Robot, load_ta40, ta40_from_dh
from .urdf_gen import TA40_URDF_PATH, dh_to_urdf

__all__ = [
    "TA40_DH",
    "DHJoint",
    "DHTable",
    "dh_transforms",
    "CalibrationError",
    "InputShapeError",
    "NonFiniteError",
    "ParameterError",
    "UnknownFrameError",
    "URDFError",
    "ERROR_NAMES",
    "error_transform",
    "frame_placements",
    "tool_jacobians",
    "tool_positions_m",
    "Robot",
    "load_ta40",
    "ta40_from_dh",
    "TA40_URDF_PATH",
    "dh_to_urdf",
]
