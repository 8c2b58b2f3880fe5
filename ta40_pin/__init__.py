"""ta40_pin: the robot model. DH table, URDF, Pinocchio kinematics, Appendix A.

Names are loaded on first use (PEP 562), so ``import ta40_pin`` and the command line's
start-up do not pay for Pinocchio until something needs it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import lazy_exports

_EXPORTS = {
    "TA40_DH": "dh",
    "DHJoint": "dh",
    "DHTable": "dh",
    "dh_transforms": "dh",
    "CalibrationError": "errors",
    "InputShapeError": "errors",
    "NonFiniteError": "errors",
    "ParameterError": "errors",
    "UnknownFrameError": "errors",
    "URDFError": "errors",
    "ERROR_NAMES": "generalized_errors",
    "error_transform": "generalized_errors",
    "frame_placements": "kinematics",
    "tool_jacobians": "kinematics",
    "tool_positions_m": "kinematics",
    "Robot": "robot",
    "load_ta40": "robot",
    "ta40_from_dh": "robot",
    "TA40_URDF_PATH": "urdf_gen",
    "dh_to_urdf": "urdf_gen",
}
__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)


if TYPE_CHECKING:  # for type checkers and editors: the same names, imported eagerly
    from .dh import TA40_DH, DHJoint, DHTable, dh_transforms  # noqa: F401
    from .errors import (  # noqa: F401
        CalibrationError,
        InputShapeError,
        NonFiniteError,
        ParameterError,
        UnknownFrameError,
        URDFError,
    )
    from .generalized_errors import ERROR_NAMES, error_transform  # noqa: F401
    from .kinematics import frame_placements, tool_jacobians, tool_positions_m  # noqa: F401
    from .robot import Robot, load_ta40, ta40_from_dh  # noqa: F401
    from .urdf_gen import TA40_URDF_PATH, dh_to_urdf  # noqa: F401
