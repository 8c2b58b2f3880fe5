"""Forward kinematics and frame Jacobians from Pinocchio, one or many configurations.

Every function takes ``q_rad`` of shape (nq,) or (N, nq) and returns one result or a
stacked array with a leading N axis. Positions are in metres (Pinocchio's unit).
Jacobians are expressed in ``LOCAL_WORLD_ALIGNED``: the frame's origin, the world's
axes, so the top three rows are d(position)/dq.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from .errors import InputShapeError, NonFiniteError, ParameterError
from .robot import Robot

__all__ = [
    "check_configurations",
    "frame_placements",
    "tool_positions_m",
    "tool_jacobians",
]


def check_configurations(q_rad: ArrayLike, nq: int, name: str = "q_rad") -> tuple[NDArray[np.float64], bool]:
    """(N, nq) float array from ``q_rad`` and whether one configuration was given."""
    q = np.asarray(q_rad, dtype=float)
    single = q.ndim == 1
    q2 = q[None, :] if single else q
    if q2.ndim != 2 or q2.shape[1] != nq:
        raise InputShapeError(name, f"({nq},) or (N, {nq})", q.shape)
    bad = np.argwhere(~np.isfinite(q2))
    if bad.size:
        raise NonFiniteError(name, tuple(bad[0]) if not single else (int(bad[0][1]),))
    return q2, single


def frame_placements(robot: Robot, q_rad: ArrayLike, frame: str | None = None) -> NDArray[np.float64]:
    """Homogeneous placement(s) of ``frame`` (default: the tool) in the root, in m.

    Shape (4, 4) for one configuration, (N, 4, 4) for N.
    """
    fid = robot.frame_id(robot.tool_frame if frame is None else frame)
    q, single = check_configurations(q_rad, robot.nq)
    model, data = robot.model, robot.model.createData()
    out = np.empty((len(q), 4, 4))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        out[k] = pin.updateFramePlacement(model, data, fid).homogeneous
    return out[0] if single else out


def tool_positions_m(robot: Robot, q_rad: ArrayLike) -> NDArray[np.float64]:
    """Tool point position(s) in the root frame, m: shape (3,) or (N, 3)."""
    placements = frame_placements(robot, q_rad)
    return placements[..., :3, 3]


def tool_jacobians(robot: Robot, q_rad: ArrayLike, rows: int = 6) -> NDArray[np.float64]:
    """Tool frame Jacobian(s) in LOCAL_WORLD_ALIGNED: (rows, nq) or (N, rows, nq).

    ``rows=3`` gives the position Jacobian (m/rad), ``rows=6`` adds the angular rows.
    """
    if rows not in (3, 6):
        raise ParameterError(f"rows must be 3 or 6, got {rows}")
    fid = robot.tool_frame_id
    q, single = check_configurations(q_rad, robot.nq)
    model, data = robot.model, robot.model.createData()
    out = np.empty((len(q), rows, robot.nq))
    for k, qk in enumerate(q):
        jac = pin.computeFrameJacobian(model, data, qk, fid, pin.LOCAL_WORLD_ALIGNED)
        out[k] = jac[:rows]
    return out[0] if single else out
