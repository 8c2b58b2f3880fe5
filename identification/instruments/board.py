"""A board of known geometry on the tool, a calibrated camera fixed in the cell (eye-to-hand): pixels.

Observations: as :mod:`.camera`'s, board point k's pixel (u_k, v_k), NaN where not seen; the
points are those of ``detect``'s target.json (``xyz_mm`` in the board's own frame), in the
order of the pixel columns.

Unknowns: the camera pose (the registration: camera <- base, refined by frame 0's errors) and
the board's pose on the flange, tool <- board = (exp3(r), t): 6 instrument parameters
``board.trans_x..z`` (t, mm) and ``board.rot_x..z`` (r, the rotation vector, rad). Point k sits
in the tool frame at o_k = exp3(r) p_k + t, and the camera's model takes it from there
(:class:`~.camera.CameraMeasurement`); d o_k / d t = I, d o_k / d r = -exp3(r) [p_k]x Jr(r)
(Pinocchio's ``Jexp3``), chained with the camera's d pixel / d o_k.

Start: the robot-world/hand-eye solution on the nominal arm
(:func:`identification.images.handeye.board_on_tool`, Shah's method): camera <- base and
tool <- board from each image's ``solvePnP`` of the board. From zero offsets the fit stalls
(15 px in the issue's test); from the hand-eye start it reaches the detector's noise.

Structural redundancy: a rigid motion of the tool frame moves the board as a change of its
pose does, so frame n's six errors are absorbed by the board pose (as reflector offsets absorb
them: :mod:`.reflectors`). Unlike targets of unknown offsets, the board's known size fixes the
scale: no length is kept at nominal. A board needs three points not on one line for its pose.

One camera: a second camera's pose is not estimated with a board (refused).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ta40_pin.errors import CalibrationError, ParameterError

from ..elimination import Elimination
from ..parameters import Parameter, ParameterLayout
from ..registration import Registration
from .base import Array, MeasurementModel, MeasurementOptions, SettingsError
from .camera import CameraIntrinsics, CameraMeasurement
from .reflectors import _skew

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["BoardMeasurement", "KnownBoard", "board_offsets"]

DESIGN_LIFT_MM = 60.0
"""The rank tests' board: its centre this far out along the flange's z, its plane the flange's."""


def board_offsets(points_mm: Array, pose: Array) -> tuple[Array, Array]:
    """The board's points in the tool frame (K, 3), o_k = exp3(r) p_k + t for ``pose`` = (t mm,
    r rad), and d o / d pose (3K, 6): the module docstring's Jacobian."""
    import pinocchio as pin

    rotation = pin.exp3(pose[3:6])
    offsets = points_mm @ rotation.T + pose[:3]
    d_rot = -rotation @ _skew(points_mm) @ pin.Jexp3(pose[3:6])  # (K, 3, 3)
    d_pose = np.concatenate([np.broadcast_to(np.eye(3), d_rot.shape), d_rot], axis=2)
    return offsets, d_pose.reshape(-1, 6)


class KnownBoard(CameraMeasurement):
    """A camera seeing a board of known points (target.json): what the board on the tool
    (:class:`BoardMeasurement`) and the camera on the tool (:mod:`.eye_in_hand`) share, their
    points, their files and their record."""

    where: ClassVar[str] = "on the tool"
    """Where the board is, for messages."""

    def __init__(self, intrinsics: CameraIntrinsics | None = None, points_mm: ArrayLike | None = None,
                 pixel_noise_px: float = 0.5, second: CameraIntrinsics | None = None):
        if points_mm is None:
            raise ParameterError("a board measurement needs the board's points (target.json: --target)")
        points = np.asarray(points_mm, float).reshape(-1, 3)
        if second is not None:
            raise ParameterError("a board is calibrated with one camera: give --camera once")
        spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False) if len(points) >= 3 else [0.0]
        if len(points) < 3 or spread[1] < 1e-6 * max(spread[0], 1.0):
            raise ParameterError(f"a board's pose {self.where} needs 3 points or more not on one line; the "
                                 f"target has {len(points)}{' on one line' if len(points) >= 3 else ''} "
                                 "(calibrate its points as camera targets without --target)")
        self.points_mm = points
        super().__init__(intrinsics, len(points), pixel_noise_px, self.design_offsets(points))

    @classmethod
    def for_design(cls, count: int) -> KnownBoard:
        """The rank tests' board (``parameters``): a 7x5 ChArUco board's 24 corners, 30 mm apart (a
        board's points are its own: ``count`` is not read)."""
        grid = np.stack(np.meshgrid(30.0 * np.arange(1, 7), 30.0 * np.arange(1, 5)), axis=-1).reshape(-1, 2)
        return cls(points_mm=np.column_stack([grid, np.zeros(len(grid))]))

    @staticmethod
    def design_pose(points_mm: Array) -> Array:
        """The rank tests' board pose: its plane the flange's, centred ``DESIGN_LIFT_MM`` out."""
        return np.r_[np.array([0.0, 0.0, DESIGN_LIFT_MM]) - points_mm.mean(axis=0), np.zeros(3)]

    @classmethod
    def design_offsets(cls, points_mm: Array) -> Array:
        return board_offsets(points_mm, cls.design_pose(points_mm))[0]

    @classmethod
    def for_data(cls, em: ErrorModel, data: MeasurementSet, **options: Any) -> KnownBoard:
        if data.readings is None or data.measurement_kind != "camera":
            raise CalibrationError(f"{data.source}: not a camera file (header q1..qn,u1,v1,...)")
        if options.get("intrinsics") is None:
            raise CalibrationError(f"{data.source}: a board measurement needs the camera's intrinsics "
                                   "(--camera camera_info.yaml)")
        model = cls(**options)
        if data.readings.shape[1] != 2 * model.count:
            raise CalibrationError(f"{data.source}: {data.readings.shape[1]} pixel columns are "
                                   f"{data.readings.shape[1] // 2} points, but the target has {model.count} "
                                   "(2 columns u_k, v_k each): the pixels and target.json of one detect")
        model.check_in_image(data)
        return model

    def reference_settings(self) -> dict[str, Any]:
        """What the record keeps to rebuild this model: the board's points (mm, board frame)."""
        return {"points_mm": self.points_mm.tolist()}

    def settings(self) -> tuple[dict[str, float], dict[str, Any]]:
        return {"pixel_noise_px": self.pixel_noise_px}, self.reference_settings()

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        raise ParameterError(f"{data.source}: a board {cls.where} needs its points: pass --target "
                             "target.json (ta40-calib detect writes it)")

    @classmethod
    def from_settings(cls, em: ErrorModel, data: MeasurementSet, noise: dict[str, float],
                      reference: dict[str, Any], cameras: tuple[Any, ...] = (),
                      source: str = "") -> MeasurementModel:
        """The calibration's board (its points from the record) seen by ``cameras`` (one)."""
        if len(cameras) != 1:
            raise ParameterError(f"{data.source}: a board calibration's pixels need its camera's intrinsics: "
                                 "pass --camera camera_info.yaml once")
        try:
            points = np.array(reference["points_mm"], float).reshape(-1, 3)
        except (KeyError, TypeError, ValueError) as err:
            raise SettingsError("must hold the board's points_mm (a board calibration keeps them there)",
                                fix="re-run ta40-calib calibrate with --target") from err
        settings = {key: value for key, value in reference.items() if key in cls.reference_options}
        return cls.for_data(em, data, **noise, intrinsics=cameras[0], points_mm=points, **settings)

    reference_options: ClassVar[tuple[str, ...]] = ()
    """Keys of :meth:`reference_settings` beyond the points that are constructor options."""


class BoardMeasurement(KnownBoard):
    kind: ClassVar[str] = "board"
    compared: ClassVar[str] = "board point pixels"

    @property
    def instrument_layout(self) -> ParameterLayout:
        return ParameterLayout(tuple(Parameter("board", kind, axis, unit)
                                     for kind, unit in (("trans", "mm"), ("rot", "rad")) for axis in "xyz"))

    def tool_targets(self, instrument: Array) -> tuple[Array, Array]:
        """The board's points in the tool frame (K, 3) at the board pose ``instrument``, and
        their Jacobian (3K, 6): what a camera's target offsets are."""
        return board_offsets(self.points_mm, np.asarray(instrument, float)[:6])

    def _initial(self, em: ErrorModel, data: MeasurementSet) -> tuple[Registration, Array]:
        """The hand-eye start (module docstring)."""
        return self._hand_eye(em, data, self.intrinsics)

    def _hand_eye(self, em: ErrorModel, data: MeasurementSet,
                  intrinsics: CameraIntrinsics) -> tuple[Registration, Array]:
        """camera <- base and the board pose (t mm, r rad) by hand-eye through ``intrinsics``."""
        import pinocchio as pin

        from ..images.handeye import board_on_tool

        start = board_on_tool(em, data.q_rad, self.observations(data), self.points_mm, intrinsics)
        board = start.board_in_tool
        return start.camera, np.r_[board.translation_mm, pin.log3(board.rotation)]

    def _linearize(self, em: ErrorModel, x: Array, offsets: Array, q_rad: Array, registration: Registration,
                   columns: ArrayLike | None = None,
                   payload_kg: Array | None = None) -> tuple[Array, Array, Array]:
        """The camera's pixels and arm Jacobian at the board's points; d pixels / d board pose
        (``offsets`` is the board pose here)."""
        points, d_points = self.tool_targets(offsets)
        pixels, arm, inst = super()._linearize(em, x, points.ravel(), q_rad, registration, columns,
                                               payload_kg)
        return pixels, arm, inst @ d_points

    def _design_instrument(self) -> Array:
        return self.design_pose(self.points_mm)

    def target_positions_mm(self, em: ErrorModel, x: Array, offsets: Array, registration: Registration,
                            q_rad: Array) -> Array:
        return super().target_positions_mm(em, x, self.tool_targets(offsets)[0].ravel(), registration, q_rad)

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        """Frame n's six errors (module docstring); the scale is measured by the board."""
        return self._targets.structural_eliminations(em, axis_tolerance_mm)
