"""A calibrated camera fixed in the cell, observing targets on the tool: pixels.

Observations: target j's pixel (u_j, v_j), 2 rows per target per pose, NaN where not seen.
The projection is OpenCV's pinhole model with its distortion (``cv2.projectPoints``: K, and
D in the plumb_bob order k1, k2, p1, p2[, k3]), read from an OpenCV or ROS
``camera_info`` YAML file (:func:`read_camera_info`). The instrument frame is the
camera's optical frame (OpenCV: x right, y down, z forward), so the calibrated model
predicts target positions in it.

Unknowns: the camera pose (registered by ``cv2.solvePnP`` on the nominal model, refined by
frame 0's generalized errors, as a point's instrument frame) and each target's offset in
the tool frame (frame n's errors move into them, as for several reflectors).

Jacobian: the target in the camera frame is p_c = R_i (p + R o_j) + t_i; d uv / d p_c is
OpenCV's Jacobian with respect to the translation vector when the points are given in the
camera frame (rvec = tvec = 0), then chained with the reflectors' d p / d x and d p / d o.

What a camera cannot see: a ray has no length. Scaling the arm, the target offsets and the
camera's distance together changes no pixel, so one length is kept at nominal (the rule of
:mod:`.planes`): the calibrated arm is the true one up to that scale. The accuracy along
the viewing direction (depth) follows from the lateral accuracy times the distance over the
arm's extent in the image: the weak axis.

Noise: ``pixel_noise_px`` per coordinate; rows are whitened by it.

A second camera (``second=`` its intrinsics): its readings follow the first camera's
(2k more columns, the same targets), and its pose relative to the first camera's optical
frame (which stays the instrument frame) is 6 more instrument parameters: p_2 = R_21 p_c + t_21,
``camera2.trans_x..z`` (t_21, mm) and ``camera2.rot_x..z`` (rotation vector of R_21, rad), first
found by ``cv2.solvePnP`` on its own pixels. d p_2 / d rot = -R_21 [p_c]x Jr(rot) (Pinocchio's
``Jexp3``). Seeing the targets from two directions turns the weak depth axis of one camera
into the lateral axis of the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import CalibrationError, ParameterError

from ..elimination import Elimination
from ..parameters import Parameter, ParameterLayout
from ..registration import Registration
from .base import (
    Array,
    Fit,
    Linearization,
    MeasurementModel,
    MeasurementOptions,
    RecordPositions,
    masked_linearization,
)
from .reflectors import DESIGN_OFFSETS_MM, ReflectorsMeasurement, _skew

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["CameraIntrinsics", "CameraMeasurement", "camera_info_text", "in_view", "read_camera_info",
           "project"]

MIN_DEPTH_MM = 100.0
"""A target nearer the camera than this (or behind it) is not seen."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """K (3, 3) in px, distortion D (plumb_bob: k1, k2, p1, p2[, k3]), image size in px."""

    matrix: Array
    distortion: Array
    width: int
    height: int

    @classmethod
    def ideal(cls, focal_px: float = 1200.0, width: int = 1280, height: int = 960) -> CameraIntrinsics:
        k = np.array([[focal_px, 0.0, width / 2], [0.0, focal_px, height / 2], [0.0, 0.0, 1.0]])
        return cls(k, np.zeros(5), width, height)


def read_camera_info(path: str | Path) -> CameraIntrinsics:
    """A ROS ``camera_info`` YAML (``K`` or ``camera_matrix.data``, ``D`` or
    ``distortion_coefficients.data``, ``distortion_model: plumb_bob``, ``width``/``image_width``,
    ``height``/``image_height``); a missing or malformed key is named with the file."""
    import yaml  # here: the command line starts without it

    path = Path(path)
    try:
        content = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:  # a directory, a device, not text
        raise CalibrationError(f"{path}: cannot be read as a camera_info YAML "
                               f"({err.__class__.__name__})") from None
    except yaml.YAMLError as err:
        raise CalibrationError(f"{path}: not valid YAML ({err.__class__.__name__})") from None
    if not isinstance(content, dict):
        raise CalibrationError(f"{path}: a camera_info file holds a mapping (K, D, width, height)")

    def numbers(*keys: str, size: int | None = None) -> Array:
        for key in keys:
            value = content.get(key)
            if isinstance(value, dict):
                value = value.get("data")
            if value is not None:
                try:
                    out = np.asarray(value, float).ravel()
                except (TypeError, ValueError):
                    raise CalibrationError(f"{path}: key {key!r} must hold numbers") from None
                if size is not None and out.size != size:
                    raise CalibrationError(f"{path}: key {key!r} must hold {size} numbers, got {out.size}")
                if not np.isfinite(out).all():
                    raise CalibrationError(f"{path}: key {key!r} holds {out[~np.isfinite(out)][0]}: "
                                           "its numbers must be finite")
                return out
        raise CalibrationError(f"{path}: key {keys[0]!r} is missing")

    model = content.get("distortion_model", "plumb_bob")
    if model != "plumb_bob":
        raise CalibrationError(f"{path}: distortion_model {model!r}: only plumb_bob (k1, k2, p1, p2, k3) "
                               "is read")
    spellings = [key for key in ("K", "k", "camera_matrix") if content.get(key) is not None]
    k = numbers(*spellings or ["K"], size=9).reshape(3, 3)
    for other in spellings[1:]:
        if not np.allclose(numbers(other, size=9).reshape(3, 3), k, rtol=1e-12, atol=0.0):
            raise CalibrationError(f"{path}: keys {spellings[0]!r} and {other!r} hold different camera "
                                   "matrices: keep one")
    d = numbers("D", "d", "distortion_coefficients")
    if d.size not in (4, 5):
        raise CalibrationError(f"{path}: D must hold 4 or 5 plumb_bob coefficients, got {d.size}")
    size = np.r_[numbers("width", "image_width", size=1), numbers("height", "image_height", size=1)]
    _check_intrinsics(path, k, d, size)
    return CameraIntrinsics(k, np.r_[d, np.zeros(5 - d.size)], int(size[0]), int(size[1]))


def camera_info_text(intrinsics: CameraIntrinsics, camera_name: str = "camera") -> str:
    """A ROS ``camera_info`` YAML of ``intrinsics`` (image_width, image_height, camera_name,
    camera_matrix, distortion_model plumb_bob, distortion_coefficients, rectification_matrix I,
    projection_matrix [K | 0]), which :func:`read_camera_info` reads back."""
    import yaml

    k = np.asarray(intrinsics.matrix, float)
    projection = np.c_[k, np.zeros(3)]

    def matrix(rows: int, cols: int, values: Array) -> dict[str, Any]:
        return {"rows": rows, "cols": cols, "data": [float(v) for v in np.ravel(values)]}

    content = {"image_width": int(intrinsics.width), "image_height": int(intrinsics.height),
               "camera_name": camera_name, "camera_matrix": matrix(3, 3, k),
               "distortion_model": "plumb_bob",
               "distortion_coefficients": matrix(1, 5, np.asarray(intrinsics.distortion, float)[:5]),
               "rectification_matrix": matrix(3, 3, np.eye(3)), "projection_matrix": matrix(3, 4, projection)}
    return yaml.safe_dump(content, sort_keys=False, default_flow_style=None)


IMAGE_MARGIN_PX = 1.0
"""How far outside its image (px) a measured pixel may lie (sub-pixel corners at the border)."""

MAX_IMAGE_PX = 1e5
"""No camera image is 100,000 px across; K's focal lengths and principal point are within it."""

MAX_DISTORTION = 1e3
"""No lens has a plumb_bob coefficient beyond +-1000 (real ones are below 10)."""


def _check_intrinsics(path: Path, k: Array, d: Array, size: Array) -> None:
    """Refuse intrinsics outside the stated ranges (``MAX_IMAGE_PX``, ``MAX_DISTORTION``) before OpenCV."""
    if not ((size == np.round(size)).all() and (size > 0).all() and (size <= MAX_IMAGE_PX).all()):
        raise CalibrationError(f"{path}: the image size {size[0]:g} x {size[1]:g} px must be whole numbers "
                               f"of pixels, 1 to {MAX_IMAGE_PX:g}")
    if not (0 < k[0, 0] <= MAX_IMAGE_PX and 0 < k[1, 1] <= MAX_IMAGE_PX):
        raise CalibrationError(f"{path}: K's focal lengths ({k[0, 0]:.4g}, {k[1, 1]:.4g} px) must be "
                               f"positive and at most {MAX_IMAGE_PX:g} px")
    if k[0, 1] != 0.0 or k[1, 0] != 0.0:  # OpenCV's projection reads fx, fy, cx, cy only
        raise CalibrationError(f"{path}: K has a skew ({k[0, 1]:.4g}) or a K[1][0] ({k[1, 0]:.4g}): "
                               "OpenCV's pinhole model has none, and it would be ignored; calibrate "
                               "the camera without skew")
    if np.abs(k[:2, 2]).max() > MAX_IMAGE_PX or not np.array_equal(k[2], [0.0, 0.0, 1.0]):
        raise CalibrationError(f"{path}: K's principal point must be within {MAX_IMAGE_PX:g} px and its last "
                               "row 0, 0, 1")
    if np.abs(d).max() > MAX_DISTORTION:
        raise CalibrationError(f"{path}: D holds {d[np.argmax(np.abs(d))]:.4g}: plumb_bob coefficients are "
                               f"within +-{MAX_DISTORTION:g}")


def project(points_camera_mm: Array, intrinsics: CameraIntrinsics) -> tuple[Array, Array]:
    """Pixels (N, 2) of points in the camera frame (mm; OpenCV's units are the caller's),
    and d pixel / d point (N, 2, 3), by ``cv2.projectPoints`` (its Jacobian in tvec)."""
    import cv2  # here: the command line starts without OpenCV

    points = np.ascontiguousarray(points_camera_mm, dtype=np.float64).reshape(-1, 1, 3)
    pixels, jacobian = cv2.projectPoints(points, np.zeros(3), np.zeros(3), intrinsics.matrix,
                                         intrinsics.distortion)
    return (np.asarray(pixels, np.float64).reshape(-1, 2),
            np.asarray(jacobian[:, 3:6], np.float64).reshape(-1, 2, 3))


def in_view(points_camera_mm: Array, pixels: Array, intrinsics: CameraIntrinsics) -> NDArray[np.bool_]:
    """Whether each point (..., 3), mm in the camera frame, with its pixel (..., 2) is seen: at
    least :data:`MIN_DEPTH_MM` in front of the camera and inside the image."""
    u, v = pixels[..., 0], pixels[..., 1]
    return np.asarray((points_camera_mm[..., 2] > MIN_DEPTH_MM) & (u >= 0) & (u < intrinsics.width)
                      & (v >= 0) & (v < intrinsics.height))


class CameraMeasurement(MeasurementModel):
    kind: ClassVar[str] = "camera"
    rows = 2  # per instance: 2 per target; no row a position (pixels)
    position_rows: tuple[int, ...] = ()
    reading_size = 2
    sigma_unit = "px"
    reading_columns: ClassVar[tuple[str, ...]] = ("u", "v")
    numbered: ClassVar[bool] = True
    header: ClassVar[str] = "q1..qn,u1,v1,..."
    compared: ClassVar[str] = "target pixels"
    needs: ClassVar[str] = "pixel columns u1,v1,..."
    reading_limit: ClassVar[tuple[float, str]] = (1e6, f"any camera image ({1e6:g} px)")

    def __init__(self, intrinsics: CameraIntrinsics | None = None, count: int = 1,
                 pixel_noise_px: float = 0.5, design_offsets_mm: Array | None = None,
                 second: CameraIntrinsics | None = None):
        if not (np.isfinite(pixel_noise_px) and pixel_noise_px > 0):
            raise ParameterError(f"the pixel noise must be a positive number of px, got {pixel_noise_px}")
        self.intrinsics = intrinsics or CameraIntrinsics.ideal()
        self.count = int(count)
        self.second = second
        self.cameras = 1 if second is None else 2
        self.rows = 2 * self.count * self.cameras
        self.position_rows = ()
        self.reading_size = 2
        self.distance_unit = "sigma"
        self.pixel_noise_px = float(pixel_noise_px)
        self._targets = ReflectorsMeasurement(self.count, design_offsets_mm=design_offsets_mm)

    @classmethod
    def for_data(cls, em: ErrorModel, data: MeasurementSet, **options: Any) -> CameraMeasurement:
        if data.readings is None or data.kind != cls.kind:
            raise CalibrationError(f"{data.source}: not a camera file (header q1..qn,u1,v1,...)")
        if options.get("intrinsics") is None:
            raise CalibrationError(f"{data.source}: a camera measurement needs the camera's intrinsics "
                                   "(--camera camera_info.yaml)")
        cameras = 1 if options.get("second") is None else 2
        if data.cameras != cameras:
            raise CalibrationError(f"{data.source}: the file holds pixels of {data.cameras} camera(s) but "
                                   f"{cameras} camera_info file(s) were given (--camera once per camera)")
        model = cls(count=data.readings.shape[1] // (2 * cameras), **options)
        model.check_in_image(data)
        return model

    @classmethod
    def for_design(cls, count: int) -> CameraMeasurement:
        return cls(count=count)

    @classmethod
    def header_sizes(cls, width: int) -> list[tuple[int, int]]:
        """One camera's targets u1, v1, ..., or two cameras' (camera 2's u1_cam2, v1_cam2, ... after)."""
        return super().header_sizes(width) + ([(width // 4, 2)] if width > 0 and width % 4 == 0 else [])

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        if not options.cameras:
            raise ParameterError(f"{data.source}: pixel data need the camera's intrinsics: pass --camera "
                                 "camera_info.yaml")
        return cls.for_data(em, data, intrinsics=options.cameras[0], pixel_noise_px=options.pixel_noise_px,
                            second=options.cameras[1] if len(options.cameras) == 2 else None)

    def settings(self) -> tuple[dict[str, float], dict[str, Any]]:
        return {"pixel_noise_px": self.pixel_noise_px}, {}

    @classmethod
    def from_settings(cls, em: ErrorModel, data: MeasurementSet, noise: dict[str, float],
                      reference: dict[str, Any], cameras: tuple[Any, ...] = (),
                      source: str = "") -> MeasurementModel:
        """The calibration's camera(s), with the intrinsics given again (a record keeps none)."""
        if not cameras:
            raise ParameterError(f"{data.source}: pixel data need the camera's intrinsics: pass --camera "
                                 "camera_info.yaml (once per camera, as to calibrate)")
        if len(cameras) > 2:
            raise ParameterError(f"{len(cameras)} cameras given: at most two cameras are read")
        return cls.for_data(em, data, **noise, intrinsics=cameras[0],
                            second=cameras[1] if len(cameras) == 2 else None)

    def record_positions(self, result: Fit, data: MeasurementSet,
                         nominal_mm: Array | None = None) -> RecordPositions:
        """The first target camera 1 sees in each row, else camera 2's, its pixel as the point on its
        ray at the calibrated depth (camera 1's frame); nominal: the arm at zero errors with the
        offsets and registration the fit started from."""
        em = result.error_model
        registration = self.register(em, data)
        start = self.initial_instrument(em, data, registration)
        targets = self.target_positions_mm(em, result.x, result.instrument, result.registration, data.q_rad)
        zero = np.zeros(em.n_parameters)
        start_targets = self.target_positions_mm(em, zero, start, registration, data.q_rad)
        measured, first = self.ray_points_mm(data, targets, result.instrument)
        rows = np.arange(len(data))
        return RecordPositions(measured, targets[rows, first], start_targets[rows, first])

    def check_in_image(self, data: MeasurementSet) -> None:
        """Refuse a pixel outside its camera's image (beyond ``IMAGE_MARGIN_PX``): such a reading
        is of another camera, or of a camera_info whose size is wrong; name its line and column."""
        from ..data import DataFileError

        assert data.readings is not None  # a camera file
        pixels = data.readings.reshape(len(data), self.cameras, self.count, 2)
        for c, intrinsics in enumerate([self.intrinsics, self.second][: self.cameras]):
            assert intrinsics is not None
            size = np.array([intrinsics.width, intrinsics.height], float)
            with np.errstate(invalid="ignore"):
                outside = (pixels[:, c] < -IMAGE_MARGIN_PX) | (pixels[:, c] > size + IMAGE_MARGIN_PX)
            if outside.any():
                row, target, axis = (int(i) for i in np.argwhere(outside)[0])
                column = f"{'uv'[axis]}{target + 1}" + ("" if c == 0 else "_cam2")
                line = data.lines[row] if data.lines else None
                value = pixels[row, c, target, axis]
                raise DataFileError(data.source, f"pixel {value:.6g} is outside camera {c + 1}'s image "
                                    f"({intrinsics.width} x {intrinsics.height} px in its camera_info): "
                                    "another camera, or the wrong image size", line, column)

    @property
    def instrument_layout(self) -> ParameterLayout:
        targets = tuple(Parameter(f"target{j + 1}", "offset", axis, "mm")
                        for j in range(self.count) for axis in "xyz")
        if self.second is None:
            return ParameterLayout(targets)
        return ParameterLayout(targets + tuple(Parameter("camera2", kind, axis, unit)
                                               for kind, unit in (("trans", "mm"), ("rot", "rad"))
                                               for axis in "xyz"))

    def observations(self, data: MeasurementSet) -> Array:
        if data.readings is None or data.readings.shape[1] != self.rows:
            raise CalibrationError(f"{data.source}: {self.count} targets seen by {self.cameras} "
                                   f"camera(s) need {self.rows} columns u1,v1,...")
        return data.readings

    def _initial(self, em: ErrorModel, data: MeasurementSet) -> tuple[Registration, Array]:
        """Camera pose by ``cv2.solvePnP`` on the nominal flange positions offset by the design
        offsets (all seen targets of all poses), then offsets by Gauss-Newton on that pose."""
        import cv2
        import pinocchio as pin

        placements = em.placements(np.zeros(em.n_parameters), data.q_rad)
        offsets = np.zeros((self.count, 3))
        model = placements[:, None, :3, 3] + np.einsum("nij,kj->nki", placements[:, :3, :3], offsets)
        poses = []
        for c, intrinsics in enumerate([self.intrinsics, self.second][: self.cameras]):
            assert intrinsics is not None
            pixels = self.observations(data)[:, 2 * self.count * c: 2 * self.count * (c + 1)]
            pixels = pixels.reshape(len(data), self.count, 2)
            seen = np.isfinite(pixels).all(axis=2)
            ok, rvec, tvec = cv2.solvePnP(model[seen].reshape(-1, 1, 3), pixels[seen].reshape(-1, 1, 2),
                                          intrinsics.matrix, intrinsics.distortion,
                                          flags=cv2.SOLVEPNP_ITERATIVE)
            if not ok:
                raise CalibrationError(f"{data.source}: camera {c + 1}'s pose cannot be found from its "
                                       "pixels")
            poses.append((np.asarray(cv2.Rodrigues(rvec)[0], np.float64),
                          np.asarray(tvec, np.float64).ravel()))
        (rotation, translation), instrument = poses[0], offsets.ravel()
        if self.second is not None:
            rotation_21 = poses[1][0] @ rotation.T
            instrument = np.r_[instrument, poses[1][1] - rotation_21 @ translation, pin.log3(rotation_21)]
        return Registration(rotation, translation), instrument

    def register(self, em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Registration:
        return self._initial(em, data)[0]

    def initial_instrument(self, em: ErrorModel, data: MeasurementSet, registration: Registration) -> Array:
        return self._initial(em, data)[1]

    def _linearize(self, em: ErrorModel, x: Array, offsets: Array, q_rad: Array, registration: Registration,
                   columns: ArrayLike | None = None,
                   payload_kg: Array | None = None) -> tuple[Array, Array, Array]:
        """Pixels (N, rows), d pixels / d x and d pixels / d instrument (target offsets, then
        camera 2's pose if there is one)."""
        import pinocchio as pin

        k3 = 3 * self.count
        points, arm, inst = self._targets._jacobians(em, x, offsets[:k3], q_rad, registration.rotation,
                                                     columns, payload_kg)
        n = len(q_rad)
        in_camera = registration.apply(points.reshape(-1, 3))
        views = [(in_camera, self.intrinsics, np.eye(3), np.zeros((len(in_camera), 3, 6)))]
        if self.second is not None:
            rotation_21 = pin.exp3(offsets[k3 + 3: k3 + 6])
            d_rot = -rotation_21 @ _skew(in_camera) @ pin.Jexp3(offsets[k3 + 3: k3 + 6])
            d_pose = np.concatenate([np.broadcast_to(np.eye(3), d_rot.shape), d_rot], axis=2)
            views.append((in_camera @ rotation_21.T + offsets[k3: k3 + 3], self.second, rotation_21, d_pose))
        arm_px = np.empty((n, self.rows, arm.shape[2]))
        inst_px = np.zeros((n, self.rows, len(offsets)))
        pixels = np.empty((n, self.rows))
        for c, (seen_points, intrinsics, turn, d_pose) in enumerate(views):
            px, d_pixel = project(seen_points, intrinsics)
            pixels[:, 2 * self.count * c: 2 * self.count * (c + 1)] = px.reshape(n, -1)
            d_pixel = d_pixel.reshape(n, self.count, 2, 3)
            d_pose = d_pose.reshape(n, self.count, 3, 6)
            for j in range(self.count):
                row = 2 * (self.count * c + j)
                rows, block = slice(row, row + 2), slice(3 * j, 3 * j + 3)
                arm_px[:, rows] = d_pixel[:, j] @ turn @ arm[:, block]
                inst_px[:, rows, :k3] = d_pixel[:, j] @ turn @ inst[:, block]
                if c == 1:
                    inst_px[:, rows, k3:] = d_pixel[:, j] @ d_pose[:, j]
        return pixels, arm_px, inst_px

    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: ArrayLike | None = None) -> Linearization:
        predicted, arm, inst = self._linearize(em, x, instrument, data.q_rad, registration, columns,
                                               data.payload_kg)
        return masked_linearization(predicted, self.observations(data), arm, inst)

    def _design_registration(self, em: ErrorModel) -> Registration:
        """A camera 2.5 m from the base, looking at it along -x (optical z towards the arm)."""
        return Registration(self._design_registration_rotation(), np.array([0.0, 0.0, 2500.0]))

    def _design_instrument(self) -> Array:
        """The design target offsets; a second camera 2.5 m from the base along -y, looking at it
        (camera 1 turned by 90 degrees about the base's z)."""
        offsets = DESIGN_OFFSETS_MM[: self.count].ravel()
        if self.second is None:
            return offsets
        import pinocchio as pin

        turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # base z, +90 degrees
        first = self._design_registration_rotation()
        rotation_21 = first @ turn.T @ first.T  # camera 2 <- camera 1, both 2.5 m from the base
        translation = np.array([0.0, 0.0, 2500.0])
        return np.r_[offsets, translation - rotation_21 @ translation, pin.log3(rotation_21)]

    @staticmethod
    def _design_registration_rotation() -> Array:
        return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        offsets = self._design_instrument()
        return self._linearize(em, np.zeros(em.n_parameters), offsets, q_rad, self._design_registration(em),
                               columns)[1]

    def design_instrument_jacobian(self, em: ErrorModel, q_rad: Array) -> Array:
        offsets = self._design_instrument()
        return self._linearize(em, np.zeros(em.n_parameters), offsets, q_rad, self._design_registration(em),
                               [])[2]

    def target_positions_mm(self, em: ErrorModel, x: Array, offsets: Array, registration: Registration,
                            q_rad: Array) -> Array:
        """(N, k, 3) the targets in the camera's optical frame, mm: what ``predict`` gives."""
        points = self._targets._jacobians(em, x, offsets[: 3 * self.count], q_rad, registration.rotation,
                                          [])[0]
        return registration.apply(points.reshape(-1, 3)).reshape(len(q_rad), self.count, 3)

    def on_rays_mm(self, pixels: Array, depth_mm: Array, intrinsics: CameraIntrinsics | None = None) -> Array:
        """(N, 3) the points at ``depth_mm`` (optical z) on the rays of ``pixels`` (N, 2) of the
        camera ``intrinsics`` (camera 1's by default), undistorted by ``cv2.undistortPoints``:
        a measured pixel as a position in that camera's frame."""
        import cv2

        camera = intrinsics or self.intrinsics
        normalised = cv2.undistortPoints(np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2),
                                         camera.matrix, camera.distortion).reshape(-1, 2)
        return np.column_stack([normalised * depth_mm[:, None], depth_mm])

    def ray_points_mm(self, data: MeasurementSet, targets_mm: Array,
                      instrument: Array) -> tuple[Array, NDArray[np.intp]]:
        """One seen reading per pose as a position in camera 1's frame (the instrument frame):
        camera 1's first seen target, else camera 2's; the point on its pixel's ray at the
        depth of ``targets_mm`` (N, k, 3, camera 1's frame), for camera 2 taken through its pose
        in ``instrument``. Returns the points (N, 3) and each pose's target index (N,)."""
        import pinocchio as pin

        n, k = len(data), self.count
        pixels = self.observations(data).reshape(n, self.cameras, k, 2)
        seen: NDArray[np.bool_] = np.asarray(np.isfinite(pixels).all(axis=3))
        by_first: NDArray[np.bool_] = np.asarray(seen[:, 0].any(axis=1))
        target: NDArray[np.intp] = np.where(by_first, np.argmax(seen[:, 0], axis=1),
                                            np.argmax(seen[:, -1], axis=1))
        rows = np.arange(n)
        chosen = targets_mm[rows, target]
        out = np.empty((n, 3))
        out[by_first] = self.on_rays_mm(pixels[rows, 0, target][by_first], chosen[by_first, 2])
        if self.second is not None and not by_first.all():  # seen by camera 2 only
            k3 = 3 * k
            rotation_21, translation_21 = pin.exp3(instrument[k3 + 3: k3 + 6]), instrument[k3: k3 + 3]
            other = ~by_first
            in_second = chosen[other] @ rotation_21.T + translation_21
            on_ray = self.on_rays_mm(pixels[rows, 1, target][other], in_second[:, 2], self.second)
            out[other] = (on_ray - translation_21) @ rotation_21  # R_21^T (p_2 - t_21)
        return out, target

    def whitening(self, data: MeasurementSet) -> Array:
        return np.broadcast_to(np.eye(self.rows) / self.pixel_noise_px, (len(data), self.rows, self.rows))

    def position_sigma_mm(self, noise_scale: float) -> float:
        """No position is measured: the fitted noise in px (scale x stated pixel noise)."""
        return noise_scale * self.pixel_noise_px

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        from .planes import PlanesMeasurement

        out = self._targets.structural_eliminations(em, axis_tolerance_mm)
        out.append(PlanesMeasurement._scale_elimination(
            em, {e.parameter for e in out}, "a camera measures no length: scaling the arm, the target "
            "offsets and the camera's distance together changes no pixel"))
        return out
