"""The 6 generalized errors of one frame (Meggiolaro & Dubowsky 2000) as a rigid transform.

A frame's error is the vector e = (t_x, t_y, t_z, r_x, r_y, r_z): translations in mm along
the frame's own axes and small rotations in rad about them. It acts as the exact
rigid transform

    E(e) = SE3(R = exp3(r), p = t)          (translate by t, then rotate by r)

appended on the right of the nominal frame placement, so the real chain is
T = E_0 A_1 E_1 A_2 ... A_n E_n. To first order a point p of a later link moves by
R t + (R r) x (p - o), with R, o the nominal frame's orientation and origin.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from .errors import InputShapeError, NonFiniteError

__all__ = ["ERROR_NAMES", "error_transform", "check_errors"]

ERROR_NAMES = ("trans_x", "trans_y", "trans_z", "rot_x", "rot_y", "rot_z")
"""Order of the 6 errors of one frame; translations in mm, rotations in rad."""


def error_transform(e_mm_rad: ArrayLike) -> pin.SE3:
    """E(e) for one frame, in metres (Pinocchio's unit)."""
    e = np.asarray(e_mm_rad, float)
    if e.shape != (6,):
        raise InputShapeError("generalized error", "(6,)", e.shape)
    return pin.SE3(pin.exp3(e[3:]), e[:3] * 1e-3)


def check_errors(errors: ArrayLike | None, n_frames: int, name: str = "errors") -> NDArray[np.float64]:
    """Validate an (n_frames, 6) array of generalized errors; zeros when None."""
    if errors is None:
        return np.zeros((n_frames, 6))
    arr = np.asarray(errors, float)
    if arr.shape != (n_frames, 6):
        raise InputShapeError(name, f"({n_frames}, 6)", arr.shape)
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        raise NonFiniteError(name, tuple(bad[0]))
    return arr
