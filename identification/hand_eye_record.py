"""A camera on the tool (eye-in-hand), as model.json keeps it for the pixels' accuracy.

The pixels of a camera on the tool looking at a board fixed in the cell
(:mod:`identification.instruments.eye_in_hand`) depend on the arm's identified parameters and on
the camera's pose on the flange, the hand-eye transform (t mm, r rad): a predicted pixel is off
by J_a delta_a + J_h delta_h, (delta_a, delta_h) of the fit's joint covariance. model.json keeps
(``hand_eye``, for such a calibration only)::

    names            ["camera.trans_x", ..., "camera.rot_z"]
    values           the hand-eye transform camera <- tool: t (mm), r (rad, the rotation vector)
    board_points_mm  (K, 3) the board's points in its own frame (the registration's frame)
    covariance       (p + 6) x (p + 6): the identified parameters', then the hand-eye transform's

With the camera's intrinsics (``--camera``, as given to calibrate) that is every pixel's
prediction and its covariance: ``accuracy --camera`` and ``predict --camera``
(:meth:`identification.calibrated_model.CalibratedModel.target_pixel_jacobians`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .estimation import CalibrationResult
    from .instruments.camera import CameraIntrinsics
    from .kinematic_errors import ErrorModel
    from .registration import Registration

__all__ = ["HandEyeRecord", "read_hand_eye"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class HandEyeRecord:
    """A camera on the tool's hand-eye transform, the board's points and the joint covariance."""

    values: Array
    board_points_mm: Array
    covariance: Array

    @classmethod
    def of(cls, result: CalibrationResult) -> HandEyeRecord | None:
        """The record of an eye-in-hand fit; None for another instrument (or no covariance)."""
        from .instruments.eye_in_hand import EyeInHandMeasurement

        if not isinstance(result.measurement, EyeInHandMeasurement) or result.joint_covariance is None:
            return None
        return cls(result.instrument.copy(), result.measurement.points_mm, result.joint_covariance)

    def to_json(self, names: list[str]) -> dict[str, Any]:
        return {"names": names, "values": [float(v) for v in self.values],
                "board_points_mm": np.asarray(self.board_points_mm, float).tolist(),
                "covariance": [[float(c) if np.isfinite(c) else None for c in row]
                               for row in self.covariance]}

    @property
    def names(self) -> tuple[str, ...]:
        """The board's points as the pixels' targets: ``target1``... (predict's columns)."""
        return tuple(f"target{k + 1}" for k in range(len(self.board_points_mm)))

    def pixels(self, em: ErrorModel, x: Array, q_rad: Array, registration: Registration,
               identified: tuple[int, ...], camera: CameraIntrinsics,
               payload_kg: Array | None) -> tuple[Array, Array, Array]:
        """(pixels (N, K, 2), d pixel / d (identified, hand-eye) (N, K, 2, p + 6), the points in
        the camera's optical frame (N, K, 3) mm) at ``q_rad``, through ``camera``."""
        from .instruments.eye_in_hand import EyeInHandMeasurement

        model = EyeInHandMeasurement(camera, self.board_points_mm)
        pixels, arm, inst = model._linearize(em, x, self.values, q_rad, registration, identified, payload_kg)
        k = len(self.board_points_mm)
        jac = np.concatenate([arm, inst], axis=2).reshape(len(q_rad), k, 2, -1)
        in_camera = model.target_positions_mm(em, x, self.values, registration, q_rad)
        return pixels.reshape(len(q_rad), k, 2), jac, in_camera


def read_hand_eye(content: Any, n_identified: int, path: Path) -> HandEyeRecord | None:
    """model.json's ``hand_eye``, or None (absent: not a camera on the tool)."""
    from .calibrated_model import ModelFileError
    from .integrity import check_covariance, json_matrix

    if content is None:
        return None
    size = n_identified + 6
    try:
        values = np.array(content["values"], float)
        points = np.array(content["board_points_mm"], float)
        if values.shape != (6,) or points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"values {values.shape}, board_points_mm {points.shape}")
        covariance = json_matrix(content["covariance"], (size, size))
    except (TypeError, KeyError, ValueError) as err:
        raise ModelFileError(path, f"must be {{names, values (6), board_points_mm (K x 3), covariance "
                             f"({size} x {size})}} or absent", "hand_eye") from err
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(points)) and len(points)):
        raise ModelFileError(path, "holds a value that is not finite, or no board point", "hand_eye")
    check_covariance(covariance, path, "hand_eye.covariance")
    return HandEyeRecord(values, points, covariance)
