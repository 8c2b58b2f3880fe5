"""A board on the tool seen by a fixed camera whose intrinsics are estimated with the arm: pixels.

As :mod:`.board` (the camera pose by registration and frame 0's errors, the board's pose on the
flange), and the camera's intrinsics too: ``camera.fx``, ``camera.fy``, ``camera.cx``, ``camera.cy``
(px) and the plumb_bob distortion terms chosen (``camera.k1``, ``camera.k2``, ``camera.p1``,
``camera.p2``, ``camera.k3``, no unit; those not chosen are 0). The instrument vector is
(board pose, fx, fy, cx, cy, chosen terms).

Projection: OpenCV's pinhole model with plumb_bob distortion, ``cv2.projectPoints`` at the
instrument's intrinsics; d pixel / d intrinsics is OpenCV's analytic Jacobian in the focal
lengths, the principal point and the distortion coefficients, for points given in the camera
frame (rvec = tvec = 0); tests/test_board_intrinsics.py checks it against finite differences.

Start: Zhang's calibration on the board's views alone (``cv2.calibrateCamera``:
:func:`identification.images.intrinsics.zhang_calibration`), then the hand-eye start of
:mod:`.board` through those intrinsics.

Which terms: the choice of :func:`identification.images.intrinsics.choose_distortion`, by
k-fold cross-validation over the views with the one-standard-error rule of ``--model auto``.

What the data determine: with a board of known size the intrinsics are determined by Zhang's
views alone; tied by the arm, the views share the arm's ~30 parameters instead of six board
poses each, and fx, fy (coupled with the camera's distance) and cx, cy (coupled with its
rotation) are better determined. A parameter the fit cannot determine has an infinite std
(:func:`identification.estimation.fit_data`); the record lists which are determined.

Record: ``measurement.reference`` keeps the image size, the terms and their choice, and the
fitted intrinsics with their std; ``camera_info.yaml`` beside calibrated.urdf is the ROS
camera_info of the fitted intrinsics (:func:`.camera.camera_info_text`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ta40_pin.errors import ParameterError

from ..parameters import Parameter, ParameterLayout
from ..registration import Registration
from .base import Array, Fit, MeasurementModel, SettingsError
from .board import BoardMeasurement
from .camera import CameraIntrinsics, camera_info_text

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["BoardIntrinsicsMeasurement", "CAMERA_INFO", "FOCAL_TERMS", "DISTORTION_TERMS",
           "intrinsics_jacobian"]

FOCAL_TERMS = ("fx", "fy", "cx", "cy")
DISTORTION_TERMS = ("k1", "k2", "p1", "p2", "k3")
"""plumb_bob's coefficients, in its order."""
CAMERA_INFO = "camera_info.yaml"
"""The fitted intrinsics' file beside calibrated.urdf."""


def intrinsics_jacobian(points_camera_mm: Array, intrinsics: CameraIntrinsics) -> Array:
    """(N, 2, 9) d pixel / d (fx, fy, cx, cy, k1, k2, p1, p2, k3) of points (N, 3) in the camera
    frame: OpenCV's analytic Jacobian of ``cv2.projectPoints``."""
    import cv2

    points = np.ascontiguousarray(points_camera_mm, dtype=np.float64).reshape(-1, 1, 3)
    _, jacobian = cv2.projectPoints(points, np.zeros(3), np.zeros(3), intrinsics.matrix,
                                    np.asarray(intrinsics.distortion, float)[:5])
    return np.asarray(jacobian[:, 6:15], np.float64).reshape(-1, 2, 9)


class BoardIntrinsicsMeasurement(BoardMeasurement):
    kind: ClassVar[str] = "board_intrinsics"
    compared: ClassVar[str] = "board point pixels"

    def __init__(self, intrinsics: CameraIntrinsics | None = None, points_mm: ArrayLike | None = None,
                 pixel_noise_px: float = 0.5, second: CameraIntrinsics | None = None,
                 distortion_terms: tuple[str, ...] = ("k1", "k2"), choice: dict[str, Any] | None = None):
        """``intrinsics``: the image size, and the intrinsics of the rank tests (the fit starts from
        Zhang's); ``distortion_terms``: the plumb_bob terms estimated; ``choice``: how they were chosen
        (for the record)."""
        if intrinsics is None:
            raise ParameterError("a camera whose intrinsics are estimated needs its image size (target.json)")
        unknown = [t for t in distortion_terms if t not in DISTORTION_TERMS]
        if unknown:
            raise ParameterError(f"unknown distortion term(s) {', '.join(unknown)}; plumb_bob's are "
                                 f"{', '.join(DISTORTION_TERMS)}")
        self.distortion_terms = tuple(t for t in DISTORTION_TERMS if t in distortion_terms)
        self.choice = dict(choice or {})
        super().__init__(intrinsics, points_mm, pixel_noise_px, second)

    @classmethod
    def for_data(cls, em: ErrorModel, data: MeasurementSet, **options: Any) -> BoardIntrinsicsMeasurement:
        model = super().for_data(em, data, **options)
        assert isinstance(model, BoardIntrinsicsMeasurement)  # cls(**options)
        return model

    @property
    def intrinsic_names(self) -> tuple[str, ...]:
        return FOCAL_TERMS + self.distortion_terms

    @property
    def instrument_layout(self) -> ParameterLayout:
        camera = tuple(Parameter("camera", name, "", "px") for name in FOCAL_TERMS)
        camera += tuple(Parameter("camera", name, "", "1") for name in self.distortion_terms)
        return ParameterLayout(super().instrument_layout.parameters + camera)

    def _columns(self) -> list[int]:
        """The intrinsics' columns of :func:`intrinsics_jacobian`."""
        order = FOCAL_TERMS + DISTORTION_TERMS
        return [order.index(name) for name in self.intrinsic_names]

    def camera_at(self, instrument: Array) -> CameraIntrinsics:
        """The camera of the instrument vector (the terms not chosen 0)."""
        values = dict(zip(self.intrinsic_names, np.asarray(instrument, float)[6:]))
        matrix = np.array([[values["fx"], 0.0, values["cx"]], [0.0, values["fy"], values["cy"]],
                           [0.0, 0.0, 1.0]])
        distortion = np.array([values.get(t, 0.0) for t in DISTORTION_TERMS])
        return CameraIntrinsics(matrix, distortion, self.intrinsics.width, self.intrinsics.height)

    def intrinsic_values(self, camera: CameraIntrinsics) -> Array:
        """fx, fy, cx, cy and the chosen terms of ``camera``."""
        k, d = camera.matrix, dict(zip(DISTORTION_TERMS, camera.distortion))
        return np.r_[k[0, 0], k[1, 1], k[0, 2], k[1, 2], [d[t] for t in self.distortion_terms]]

    def _seen_by(self, instrument: Array) -> BoardMeasurement:
        """The board of known intrinsics that the instrument vector's camera sees."""
        return BoardMeasurement(self.camera_at(instrument), self.points_mm, self.pixel_noise_px)

    def _initial(self, em: ErrorModel, data: MeasurementSet) -> tuple[Registration, Array]:
        """Zhang's intrinsics, then the hand-eye start through them (module docstring)."""
        from ..images.intrinsics import zhang_calibration

        zhang = zhang_calibration(self.observations(data), self.points_mm, self.intrinsics.width,
                                  self.intrinsics.height, self.distortion_terms)
        registration, pose = self._hand_eye(em, data, zhang.intrinsics)
        return registration, np.r_[pose, self.intrinsic_values(zhang.intrinsics)]

    def _linearize(self, em: ErrorModel, x: Array, offsets: Array, q_rad: Array, registration: Registration,
                   columns: ArrayLike | None = None,
                   payload_kg: Array | None = None) -> tuple[Array, Array, Array]:
        """The board's pixels through the instrument's camera, and d pixels / d (board pose,
        intrinsics) (``offsets`` is the instrument vector)."""
        offsets = np.asarray(offsets, float)
        seen_by = self._seen_by(offsets)
        pixels, arm, inst = seen_by._linearize(em, x, offsets[:6], q_rad, registration, columns, payload_kg)
        board = seen_by.tool_targets(offsets[:6])[0].ravel()
        points = self._targets._jacobians(em, x, board, q_rad, registration.rotation, [], payload_kg)[0]
        in_camera = registration.apply(points.reshape(-1, 3))
        d_camera = intrinsics_jacobian(in_camera, seen_by.intrinsics)[:, :, self._columns()]
        d_camera = d_camera.reshape(len(q_rad), self.count, 2, -1).reshape(len(q_rad), self.rows, -1)
        return pixels, arm, np.concatenate([inst, d_camera], axis=2)

    def _design_instrument(self) -> Array:
        return np.r_[super()._design_instrument(), self.intrinsic_values(self.intrinsics)]

    def ray_points_mm(self, data: MeasurementSet, targets_mm: Array, instrument: Array) -> tuple[Array, Any]:
        """As a camera's, through the fitted intrinsics."""
        return self._seen_by(instrument).ray_points_mm(data, targets_mm, np.asarray(instrument)[:6])

    def reference_settings(self) -> dict[str, Any]:
        return {**super().reference_settings(), "image_width": self.intrinsics.width,
                "image_height": self.intrinsics.height, "distortion_terms": list(self.distortion_terms),
                **({"distortion_choice": self.choice} if self.choice else {})}

    def fitted_settings(self, result: Fit) -> tuple[dict[str, float], dict[str, Any]]:
        """Its settings, and the fitted intrinsics with their std and whether the data determine
        them (a finite std)."""
        noise, reference = self.settings()
        estimates = result.instrument_estimates
        intrinsics = {name: {"value": value, "std": std if np.isfinite(std) else None,
                             "determined": bool(np.isfinite(std))}
                      for name, (value, std) in estimates.items() if name.startswith("camera.")}
        return noise, {**reference, "intrinsics": intrinsics}

    def fitted_files(self, result: Fit) -> dict[str, str]:
        """camera_info.yaml: the fitted intrinsics as a ROS camera_info."""
        return {CAMERA_INFO: camera_info_text(self.camera_at(result.instrument))}

    @classmethod
    def from_settings(cls, em: ErrorModel, data: MeasurementSet, noise: dict[str, float],
                      reference: dict[str, Any], cameras: tuple[Any, ...] = (),
                      source: str = "") -> MeasurementModel:
        """The calibration's board and camera; its intrinsics are the record's estimates (``cameras``
        are not needed, and not read)."""
        try:
            points = np.array(reference["points_mm"], float).reshape(-1, 3)
            size = int(reference["image_width"]), int(reference["image_height"])
            terms = tuple(str(t) for t in reference["distortion_terms"])
        except (KeyError, TypeError, ValueError) as err:
            raise SettingsError("must hold the board's points_mm, image_width, image_height and "
                                "distortion_terms (a calibration with estimated intrinsics keeps them there)",
                                fix="re-run ta40-calib calibrate with --target and without --camera") from err
        camera = CameraIntrinsics.ideal(1000.0, *size)
        return cls.for_data(em, data, **noise, intrinsics=camera, points_mm=points, distortion_terms=terms)
