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

A camera on the tool looking at a board fixed in the cell (eye-in-hand,
:mod:`identification.instruments.eye_in_hand`) has the views

    camera <- board = (camera <- tool) (tool <- base) (base <- board),

the hand-eye problem AX = XB, solved by ``cv2.calibrateHandEye`` (:func:`camera_on_tool`): its
"gripper" is the tool and its "target" the board, so its inputs are base <- tool and camera <-
board and its answer tool <- camera; the board's pose in the base is then the mean over the views.
Tsai's method by default; Park's and Daniilidis' are computed as well, and each one's
reprojection RMS on the arm it was found on is returned for the record.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from ..estimation import Registration
from ..instruments.eye_in_hand import HAND_EYE_METHODS
from ..spelling import drop_option, pass_option

if TYPE_CHECKING:
    from ..instruments.camera import CameraIntrinsics
    from ..kinematic_errors import ErrorModel

__all__ = ["BoardOnTool", "CameraOnTool", "board_on_tool", "board_views", "camera_on_tool",
           "rotation_spread_deg"]

Array = NDArray[np.float64]

MIN_CORNERS = 6
"""Corners an image needs for its board pose to enter the hand-eye solution."""

MIN_VIEWS = 3
"""Views the robot-world/hand-eye solution needs (two rotations about different axes, and more)."""

MAX_START_PX = 20.0
"""The largest median image reprojection RMS (px) of a hand-eye start on the nominal arm: a right
set-up starts within 1.5 px RMS (a simulated TA-40, 0.65 px with the board on the tool, 1.4 px with
the camera on it); the other set-up's start misses by 38 to 300 px in the median image, and the
fit went on to 'frame5.trans_y at -956 mm' or a 232 px residual, blaming the length unit or the
robot."""

MIN_SPREAD_DEG = 1.0
"""The least spread of the tool's rotation axes (:func:`rotation_spread_deg`) the hand-eye starts
accept: AX = XB is fixed only by two relative rotations about non-parallel axes (Tsai & Lenz 1989)."""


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


def rotation_spread_deg(rotations: Array) -> float:
    """How far the relative rotations between the tool's (N, 3, 3) ``rotations`` (base <- tool)
    turn about more than one axis, deg: each pair's relative rotation R_i^T R_j as a rotation vector
    in the tool frame (unit axis times angle), stacked; the second singular value of the stack over
    the square root of the number of pairs, the RMS angle about axes across the main one. 0 when
    every view turns about one axis only (only joint 6, say): hand-eye cannot fix the transform."""
    from scipy.spatial.transform import Rotation

    rotations = np.asarray(rotations, float)
    first, second = np.triu_indices(len(rotations), k=1)
    if len(first) < 2:
        return 0.0
    relative = np.einsum("nji,njk->nik", rotations[first], rotations[second])
    vectors = Rotation.from_matrix(relative).as_rotvec()
    singular = np.linalg.svd(vectors, compute_uv=False)
    return float(np.degrees(singular[1] / np.sqrt(len(vectors))))


def _check_rotations(tools: Array, views: dict[int, Registration]) -> None:
    """Refuse views whose tool turns about one axis only (:data:`MIN_SPREAD_DEG`)."""
    spread = rotation_spread_deg(tools[list(views), :3, :3])
    if spread < MIN_SPREAD_DEG:
        raise CalibrationError(f"the {len(views)} views rotate about one axis only (spread {spread:.1f} "
                               f"deg, hand-eye needs {MIN_SPREAD_DEG:g} deg or more); add views that turn "
                               "the tool about another axis")


def board_views(pixels: Array, points_mm: Array, intrinsics: CameraIntrinsics) -> dict[int, Registration]:
    """Camera <- board of each image (row of ``pixels``, (N, 2K), NaN where not seen) whose board
    pose is fixed by at least :data:`MIN_CORNERS` corners, by ``cv2.solvePnP`` on the board's
    points (K, 3) mm: {row: pose}."""
    import cv2

    points = np.asarray(points_mm, float).reshape(-1, 3)
    pixels = np.asarray(pixels, float).reshape(len(pixels), -1, 2)
    out = {}
    for i, seen_px in enumerate(pixels):
        seen = np.isfinite(seen_px).all(axis=1)
        if seen.sum() < MIN_CORNERS:
            continue
        ok, rvec, tvec = cv2.solvePnP(points[seen].reshape(-1, 1, 3), seen_px[seen].reshape(-1, 1, 2),
                                      intrinsics.matrix, intrinsics.distortion, flags=cv2.SOLVEPNP_ITERATIVE)
        if ok:
            out[i] = Registration(np.asarray(cv2.Rodrigues(rvec)[0], np.float64),
                                  np.asarray(tvec, np.float64).ravel())
    return out


def board_on_tool(em: ErrorModel, q_rad: Array, pixels: Array, points_mm: Array, intrinsics: CameraIntrinsics,
                  x: Array | None = None) -> BoardOnTool:
    """The camera and the board on the tool (module docstring) from ``pixels`` (N, 2K; NaN where
    not seen) at ``q_rad`` (N, n) of the arm ``em`` with errors ``x`` (default nominal)."""
    import cv2

    tools = em.placements(np.zeros(em.n_parameters) if x is None else x, np.atleast_2d(q_rad))
    views = board_views(pixels, points_mm, intrinsics)
    if len(views) < MIN_VIEWS:
        raise CalibrationError(f"the board's pose is fixed in {len(views)} image(s) (at least "
                               f"{MIN_CORNERS} corners each): the camera and the board on the tool need "
                               f"{MIN_VIEWS} or more")
    _check_rotations(tools, views)
    board_camera = [_inverse(view.rotation, view.translation_mm) for view in views.values()]
    tool_base = [_inverse(tools[i][:3, :3], tools[i][:3, 3]) for i in views]
    r_cb, t_cb, r_bt, t_bt = cv2.calibrateRobotWorldHandEye(
        [r for r, _ in board_camera], [t.reshape(3, 1) for _, t in board_camera],
        [r for r, _ in tool_base], [t.reshape(3, 1) for _, t in tool_base],
        method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH)
    camera = Registration(np.asarray(r_cb, np.float64), np.asarray(t_cb, np.float64).ravel())
    rotation_tb, translation_tb = _inverse(np.asarray(r_bt, np.float64), np.asarray(t_bt, np.float64).ravel())
    start = BoardOnTool(camera, Registration(rotation_tb, translation_tb), len(board_camera), "Shah")
    in_base = np.einsum("nij,kj->nki", tools[:, :3, :3], start.offsets_mm(points_mm)) + tools[:, None, :3, 3]
    _check_set_up(in_base, camera, pixels, intrinsics, "a board on the tool seen by a camera fixed in the "
                  "cell", f"is the camera on the tool? {pass_option('camera_on_tool')}")
    return start


@dataclass(frozen=True)
class CameraOnTool:
    """The start of a camera on the tool looking at a board fixed in the cell (eye-in-hand)."""

    camera_in_tool: Registration
    """camera <- tool, the hand-eye transform X."""
    board: Registration
    """board <- base (the eye-in-hand instrument's registration)."""
    views: int
    """The images used."""
    method: str
    """The ``cv2.calibrateHandEye`` method used (one of :data:`HAND_EYE_METHODS`)."""
    rms_px: dict[str, float]
    """Each method's reprojection RMS per pixel coordinate on the arm it was found on, px."""


def camera_on_tool(em: ErrorModel, q_rad: Array, pixels: Array, points_mm: Array,
                   intrinsics: CameraIntrinsics, method: str = "tsai",
                   x: Array | None = None) -> CameraOnTool:
    """The camera on the tool and the board in the cell from ``pixels`` (N, 2K; NaN where not seen)
    of the board's ``points_mm`` (K, 3) at ``q_rad`` (N, n) of the arm ``em`` with errors ``x``
    (default nominal): each image's ``solvePnP`` (camera <- board), then ``cv2.calibrateHandEye``
    (AX = XB: its "gripper" the tool, its "target" the board; inputs base <- tool and camera <-
    board, answer tool <- camera) by every method of :data:`HAND_EYE_METHODS`, ``method``'s kept;
    the board's pose in the base is the mean over the images of (base <- tool)(tool <- camera)
    (camera <- board) (the rotations' mean projected on SO(3))."""
    import cv2

    tools = em.placements(np.zeros(em.n_parameters) if x is None else x, np.atleast_2d(q_rad))
    views = board_views(pixels, points_mm, intrinsics)
    if len(views) < MIN_VIEWS:
        raise CalibrationError(f"the board's pose is fixed in {len(views)} image(s) (at least {MIN_CORNERS} "
                               f"corners each): a camera on the tool and the board need {MIN_VIEWS} or more")
    _check_rotations(tools, views)
    found = {}
    for name in HAND_EYE_METHODS:
        r_tc, t_tc = cv2.calibrateHandEye(
            [tools[i][:3, :3] for i in views], [tools[i][:3, 3].reshape(3, 1) for i in views],
            [v.rotation for v in views.values()], [v.translation_mm.reshape(3, 1) for v in views.values()],
            method=getattr(cv2, f"CALIB_HAND_EYE_{name.upper()}"))
        camera = Registration(*_inverse(np.asarray(r_tc, np.float64), np.asarray(t_tc, np.float64).ravel()))
        board = _board_in_base(tools, views, camera)
        found[name] = (camera, board, _reprojection_rms(tools, camera, board, pixels, points_mm, intrinsics))
    camera, board, _ = found[method]
    in_base = (np.asarray(points_mm, float).reshape(-1, 3) - board.translation_mm) @ board.rotation
    in_tool = np.einsum("nji,nkj->nki", tools[:, :3, :3], in_base[None] - tools[:, None, :3, 3])
    _check_set_up(in_tool, camera, pixels, intrinsics, f"a camera on the tool looking at a board fixed in "
                  f"the cell (hand-eye method {method})",
                  f"is the board on the tool? {drop_option('camera_on_tool')}")
    return CameraOnTool(camera, board, len(views), method, {name: f[2] for name, f in found.items()})


def _check_set_up(points_mm: Array, camera: Registration, pixels: Array, intrinsics: CameraIntrinsics,
                  set_up: str, other: str) -> None:
    """Refuse a start whose median image misses its pixels by more than :data:`MAX_START_PX` RMS:
    the images are of the other set-up. ``points_mm`` (N, K, 3): the board in ``camera``'s frame."""
    from ..instruments.camera import project

    predicted = project(camera.apply(points_mm.reshape(-1, 3)), intrinsics)[0].reshape(len(points_mm), -1)
    error = (predicted - np.asarray(pixels, float).reshape(len(points_mm), -1)) ** 2
    seen = np.isfinite(error).any(axis=1)
    median_px = float(np.median(np.sqrt(np.nanmean(error[seen], axis=1)))) if seen.any() else 0.0
    if median_px > MAX_START_PX:
        raise CalibrationError(f"these images do not fit {set_up}: its start on the nominal arm misses "
                               f"the board's pixels by {median_px:.0f} px RMS in the median image (a right "
                               f"set-up by a few); {other}")


def _board_in_base(tools: Array, views: dict[int, Registration], camera: Registration) -> Registration:
    """board <- base: the mean of base <- board = (base <- tool)(tool <- camera)(camera <- board)."""
    rotation_tc, translation_tc = _inverse(camera.rotation, camera.translation_mm)
    rotations, translations = [], []
    for i, view in views.items():
        rotation_bt, origin = tools[i][:3, :3] @ rotation_tc, tools[i][:3, :3] @ translation_tc
        origin = origin + tools[i][:3, 3]
        rotations.append(rotation_bt @ view.rotation)
        translations.append(rotation_bt @ view.translation_mm + origin)
    u, _, vt = np.linalg.svd(np.sum(rotations, axis=0))
    mean = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return Registration(*_inverse(mean, np.mean(translations, axis=0)))


def _reprojection_rms(tools: Array, camera: Registration, board: Registration, pixels: Array,
                      points_mm: Array, intrinsics: CameraIntrinsics) -> float:
    """RMS per coordinate (px) of the seen ``pixels`` (N, 2K) against the board's points projected
    through (camera <- tool)(tool <- base)(base <- board) at the arm's ``tools`` (N, 4, 4)."""
    from ..instruments.camera import project

    in_base = (np.asarray(points_mm, float).reshape(-1, 3) - board.translation_mm) @ board.rotation
    in_tool = np.einsum("nji,nkj->nki", tools[:, :3, :3], in_base[None] - tools[:, None, :3, 3])
    predicted = project(camera.apply(in_tool.reshape(-1, 3)), intrinsics)[0].reshape(len(tools), -1)
    error = predicted - np.asarray(pixels, float).reshape(len(tools), -1)
    return float(np.sqrt(np.nanmean(error ** 2)))
