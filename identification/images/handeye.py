"""Where a board on the tool and a camera in the cell are: the start a camera calibration needs.

Each image whose board pose is fixed by its corners (at least :data:`MIN_CORNERS`) gives
camera <- board by ``cv2.solvePnP`` on the board's points (target.json) and the image's pixels.
With the arm's flange poses base <- tool at the images' joints, the views satisfy

    camera <- board = (camera <- base) (base <- tool) (tool <- board),

a robot-world/hand-eye problem AX = ZB (Shah 2013; Li, Wang & Wu 2010), solved by
``cv2.calibrateRobotWorldHandEye``: its "world" is the camera, its "camera" the board and its
"gripper" the tool, so its inputs are board <- camera and tool <- base, and its answers camera <-
base and board <- tool. The camera instrument's target offsets are then the board's points in
the tool frame (tool <- board applied to them), from which its fit reaches the detector's
noise; started from zero offsets (every corner at the flange) it does not
(tests/test_images.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from ..estimation import Registration

if TYPE_CHECKING:
    from ..instruments.camera import CameraIntrinsics
    from ..kinematic_errors import ErrorModel

__all__ = ["BoardOnTool", "board_on_tool"]

Array = NDArray[np.float64]

MIN_CORNERS = 6
"""Corners an image needs for its board pose to enter the hand-eye solution."""

MIN_VIEWS = 3
"""Views the robot-world/hand-eye solution needs (two rotations about different axes, and more)."""


@dataclass(frozen=True)
class BoardOnTool:
    camera: Registration
    """camera <- base (the camera instrument's registration)."""
    board_in_tool: Registration
    """tool <- board."""
    views: int
    """The images used."""
    method: str

    def offsets_mm(self, points_mm: Array) -> Array:
        """(K, 3) the board's points in the tool frame: the camera instrument's target offsets."""
        return np.asarray(self.board_in_tool.apply(np.asarray(points_mm, float)))


def _inverse(rotation: Array, translation: Array) -> tuple[Array, Array]:
    return rotation.T, -rotation.T @ translation


def board_on_tool(em: ErrorModel, q_rad: Array, pixels: Array, points_mm: Array, intrinsics: CameraIntrinsics,
                  x: Array | None = None) -> BoardOnTool:
    """The camera and the board on the tool (module docstring) from ``pixels`` (N, 2K; NaN where
    not seen) at ``q_rad`` (N, n) of the arm ``em`` with errors ``x`` (default nominal)."""
    import cv2

    points = np.asarray(points_mm, float).reshape(-1, 3)
    pixels = np.asarray(pixels, float).reshape(len(q_rad), -1, 2)
    tools = em.placements(np.zeros(em.n_parameters) if x is None else x, np.atleast_2d(q_rad))
    board_camera, tool_base = [], []
    for seen_px, tool in zip(pixels, tools):
        seen = np.isfinite(seen_px).all(axis=1)
        if seen.sum() < MIN_CORNERS:
            continue
        ok, rvec, tvec = cv2.solvePnP(points[seen].reshape(-1, 1, 3), seen_px[seen].reshape(-1, 1, 2),
                                      intrinsics.matrix, intrinsics.distortion, flags=cv2.SOLVEPNP_ITERATIVE)
        if ok:
            rotation = np.asarray(cv2.Rodrigues(rvec)[0], np.float64)
            board_camera.append(_inverse(rotation, np.asarray(tvec, np.float64).ravel()))
            tool_base.append(_inverse(tool[:3, :3], tool[:3, 3]))
    if len(board_camera) < MIN_VIEWS:
        raise CalibrationError(f"the board's pose is fixed in {len(board_camera)} image(s) (at least "
                               f"{MIN_CORNERS} corners each): the camera and the board on the tool need "
                               f"{MIN_VIEWS} or more")
    r_cb, t_cb, r_bt, t_bt = cv2.calibrateRobotWorldHandEye(
        [r for r, _ in board_camera], [t.reshape(3, 1) for _, t in board_camera],
        [r for r, _ in tool_base], [t.reshape(3, 1) for _, t in tool_base],
        method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH)
    camera = Registration(np.asarray(r_cb, np.float64), np.asarray(t_cb, np.float64).ravel())
    rotation_tb, translation_tb = _inverse(np.asarray(r_bt, np.float64), np.asarray(t_bt, np.float64).ravel())
    return BoardOnTool(camera, Registration(rotation_tb, translation_tb), len(board_camera), "Shah")
