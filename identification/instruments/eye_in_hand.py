"""A calibrated camera on the tool looking at a board of known geometry fixed in the cell
(eye-in-hand): pixels.

Observations: as :mod:`.board`'s, board point k's pixel (u_k, v_k), NaN where not seen; the
points are those of ``detect``'s target.json (``xyz_mm`` in the board's own frame), in the
order of the pixel columns.

Unknowns: the board's pose in the cell (the registration: board <- base, refined by frame 0's
errors, as a tracker's frame) and the camera's pose on the flange, the hand-eye transform
camera <- tool = (exp3(r), t): 6 instrument parameters ``camera.trans_x..z`` (t, mm) and
``camera.rot_x..z`` (r, the rotation vector, rad).

Prediction: with the tool at (R, o) in the base and the registration (R_b, t_b), point k is at
p = R_b^T (p_k - t_b) in the base, at d = R^T (p - o) in the tool frame and at
p_c = exp3(r) d + t in the camera's optical frame, projected by :func:`~.camera.project`.
Jacobians: d d / d x = R^T ([p - o]x J_w - J_v) (J_v, J_w the LOCAL_WORLD_ALIGNED rows of the
error model), d p_c / d t = I, d p_c / d r = -exp3(r) [d]x Jr(r) (Pinocchio's ``Jexp3``), each
chained with OpenCV's d pixel / d p_c.

Start (:func:`identification.images.handeye.camera_on_tool`): each image's ``solvePnP`` of the
board, then ``cv2.calibrateHandEye`` on the nominal arm, Tsai's method by default (Park's and
Daniilidis' are tried too; ``hand_eye_method`` chooses), and the board's pose the mean over the
images. The record keeps the method used and each method's reprojection RMS (``start``).

Structural redundancy: a rigid motion of the tool frame moves the camera as a change of the
hand-eye transform does, so frame n's six errors are absorbed by it (eliminated); frame 0's
errors and the board's pose in the cell are one transform, carried by the registration and
frame 0 as for every instrument fixed in the cell. The board's known size fixes the scale.

What ``predict`` gives: the tool point, in the board's frame (the instrument frame), as for a
tracker. The tool frame's own errors are in the hand-eye transform, so it is the tool point of
the nominal tool transform on the calibrated arm (like a board on the tool, it is no
tool-point target for ``compensate``); the camera's optical centre on the flange is
-exp3(r)^T t (the record's ``camera.*``). ``validate`` compares held-out board pixels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ta40_pin.errors import ParameterError

from ..elimination import Elimination
from ..parameters import Parameter, ParameterLayout
from ..registration import Registration
from .base import Array, Fit, RecordPositions
from .board import KnownBoard
from .camera import CameraIntrinsics, project
from .reflectors import _skew

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["EyeInHandMeasurement", "HAND_EYE_METHODS"]

HAND_EYE_METHODS = ("tsai", "park", "daniilidis")
"""``cv2.calibrateHandEye``'s methods a camera on the tool is started with (Tsai & Lenz 1989,
Park & Martin 1994, Daniilidis 1999), the first by default."""

DESIGN_CAMERA_MM = 50.0
"""The rank tests' camera: this far out along the flange's z, looking along it."""


def _all_round(points_camera_mm: Array, intrinsics: CameraIntrinsics) -> tuple[Array, Array]:
    """The rank tests' camera, which sees in every direction: f times the x and y of the unit
    vector to each point (N, 3), and its Jacobian (N, 2, 3) (f (I - u u^T) / |p|, two rows). At
    random poses a real camera on the tool would miss the board, or see it at no depth."""
    distance = np.linalg.norm(points_camera_mm, axis=1)
    unit = points_camera_mm / distance[:, None]
    focal = float(intrinsics.matrix[0, 0])
    d_unit = (np.eye(3) - unit[:, :, None] * unit[:, None, :]) / distance[:, None, None]
    return focal * unit[:, :2], focal * d_unit[:, :2]


class EyeInHandMeasurement(KnownBoard):
    kind: ClassVar[str] = "eye_in_hand"
    compared: ClassVar[str] = "board point pixels (camera on the tool)"
    where: ClassVar[str] = "in the cell"
    reference_options: ClassVar[tuple[str, ...]] = ("hand_eye_method",)

    def __init__(self, intrinsics: CameraIntrinsics | None = None, points_mm: ArrayLike | None = None,
                 pixel_noise_px: float = 0.5, second: CameraIntrinsics | None = None,
                 hand_eye_method: str = "tsai"):
        if hand_eye_method not in HAND_EYE_METHODS:
            raise ParameterError(f"unknown hand-eye method {hand_eye_method!r}; known: "
                                 f"{', '.join(HAND_EYE_METHODS)}")
        super().__init__(intrinsics, points_mm, pixel_noise_px, second)
        self.hand_eye_method = hand_eye_method
        self.start: dict[str, Any] = {}
        """The last hand-eye start found (:meth:`reference_settings`): method, images, each method's RMS."""

    @property
    def instrument_layout(self) -> ParameterLayout:
        return ParameterLayout(tuple(Parameter("camera", kind, axis, unit)
                                     for kind, unit in (("trans", "mm"), ("rot", "rad")) for axis in "xyz"))

    def _initial(self, em: ErrorModel, data: MeasurementSet) -> tuple[Registration, Array]:
        """The hand-eye start (module docstring)."""
        import pinocchio as pin

        from ..images.handeye import camera_on_tool

        start = camera_on_tool(em, data.q_rad, self.observations(data), self.points_mm, self.intrinsics,
                               self.hand_eye_method)
        self.start = {"method": start.method, "views": start.views,
                      "rms_px": {name: rms for name, rms in start.rms_px.items()}}
        camera = start.camera_in_tool
        return start.board, np.r_[camera.translation_mm, pin.log3(camera.rotation)]

    def _in_tool(self, em: ErrorModel, x: Array, q_rad: Array, registration: Registration,
                 columns: ArrayLike | None, payload_kg: Array | None) -> tuple[Array, Array]:
        """The board's points in the tool frame (N, K, 3) and d / d x (N, K, 3, p)."""
        origin, jac = em.evaluate(x, q_rad, rows=6, payload_kg=payload_kg)
        if columns is not None:
            jac = jac[:, :, np.asarray(columns, dtype=int)]
        rotation = em.placements(x, q_rad, payload_kg=payload_kg)[:, :3, :3]
        in_base = (self.points_mm - registration.translation_mm) @ registration.rotation
        lever = in_base[None] - origin[:, None]  # p - o, (N, K, 3)
        in_tool = np.einsum("nji,nkj->nki", rotation, lever)
        moved = np.einsum("nkij,njp->nkip", _skew(lever.reshape(-1, 3)).reshape(*lever.shape, 3), jac[:, 3:])
        d_tool = np.einsum("nji,nkjp->nkip", rotation, moved - jac[:, None, :3])
        return in_tool, d_tool

    def _linearize(self, em: ErrorModel, x: Array, offsets: Array, q_rad: Array, registration: Registration,
                   columns: ArrayLike | None = None, payload_kg: Array | None = None,
                   design: bool = False) -> tuple[Array, Array, Array]:
        """Pixels (N, 2K), d pixels / d x (N, 2K, p) and d pixels / d hand-eye (N, 2K, 6)
        (``offsets`` is the hand-eye transform here): the module docstring's Jacobians; with
        ``design``, of the rank tests' camera (:func:`_all_round`)."""
        import pinocchio as pin

        in_tool, d_tool = self._in_tool(em, x, q_rad, registration, columns, payload_kg)
        n, k = in_tool.shape[:2]
        rotation = pin.exp3(offsets[3:6])
        in_camera = in_tool @ rotation.T + offsets[:3]
        pixels, d_pixel = (_all_round if design else project)(in_camera.reshape(-1, 3), self.intrinsics)
        d_pixel = d_pixel.reshape(n, k, 2, 3)
        arm = np.einsum("nkij,jl,nklp->nkip", d_pixel, rotation, d_tool)
        d_rot = -rotation @ _skew(in_tool.reshape(-1, 3)) @ pin.Jexp3(offsets[3:6])
        d_pose = np.concatenate([np.broadcast_to(np.eye(3), d_rot.shape), d_rot], axis=2).reshape(n, k, 3, 6)
        inst = np.einsum("nkij,nkjl->nkil", d_pixel, d_pose)
        return pixels.reshape(n, 2 * k), arm.reshape(n, 2 * k, -1), inst.reshape(n, 2 * k, 6)

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        return self._linearize(em, np.zeros(em.n_parameters), self._design_instrument(), q_rad,
                               self._design_registration(em), columns, design=True)[1]

    def design_instrument_jacobian(self, em: ErrorModel, q_rad: Array) -> Array:
        return self._linearize(em, np.zeros(em.n_parameters), self._design_instrument(), q_rad,
                               self._design_registration(em), [], design=True)[2]

    def _design_registration(self, em: ErrorModel) -> Registration:
        """The rank tests' board: flat, its centre 60 % of the reach out along the base's x."""
        centre = np.array([0.6 * em.reach_mm, 0.0, 0.0])
        return Registration(np.eye(3), self.points_mm.mean(axis=0) - centre)

    def _design_instrument(self) -> Array:
        """The rank tests' camera: ``DESIGN_CAMERA_MM`` out along the flange's z, looking along it."""
        return np.array([0.0, 0.0, -DESIGN_CAMERA_MM, 0.0, 0.0, 0.0])

    def target_positions_mm(self, em: ErrorModel, x: Array, offsets: Array, registration: Registration,
                            q_rad: Array) -> Array:
        """(N, K, 3) the board's points in the camera's optical frame, mm."""
        import pinocchio as pin

        in_tool = self._in_tool(em, x, q_rad, registration, [], None)[0]
        return np.asarray(in_tool @ pin.exp3(offsets[3:6]).T + offsets[:3])

    def camera_centres_mm(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                          q_rad: Array) -> Array:
        """(N, 3) the camera's optical centre in the board's frame, mm, at ``q_rad``."""
        import pinocchio as pin

        in_tool = -pin.exp3(instrument[3:6]).T @ instrument[:3]
        tools = em.placements(x, q_rad)
        return registration.apply(tools[:, :3, :3] @ in_tool + tools[:, :3, 3])

    def record_positions(self, result: Fit, data: MeasurementSet,
                         nominal_mm: Array | None = None) -> RecordPositions:
        """The camera's optical centre in the board's frame: measured, by each image's ``solvePnP``
        (the calibrated one where an image fixes no board pose); calibrated; and the nominal arm
        with the hand-eye start."""
        from ..images.handeye import board_views

        em = result.error_model
        registration, start = self._initial(em, data)
        calibrated = self.camera_centres_mm(em, result.x, result.instrument, result.registration, data.q_rad)
        measured = calibrated.copy()
        for i, view in board_views(self.observations(data), self.points_mm, self.intrinsics).items():
            measured[i] = -view.rotation.T @ view.translation_mm  # board <- camera's translation
        nominal = self.camera_centres_mm(em, np.zeros(em.n_parameters), start, registration, data.q_rad)
        return RecordPositions(measured, calibrated, nominal)

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        """Frame n's six errors (module docstring); the scale is measured by the board."""
        from ta40_pin.generalized_errors import ERROR_NAMES

        rule = ("camera on the tool: a rigid motion of the tool frame moves the camera as a change of "
                "the hand-eye transform does, so the hand-eye transform absorbs it")
        return [Elimination(f"frame{em.n_joints}.{err}", rule) for err in ERROR_NAMES]

    def reference_settings(self) -> dict[str, Any]:
        """The board's points, the hand-eye method, and the start's summary (``start``)."""
        return {**super().reference_settings(), "hand_eye_method": self.hand_eye_method, "start": self.start}
