"""The accuracy a camera calibration has, in its own unit: px (:mod:`identification.accuracy`
for positions).

``validate --camera`` compares each seen target's pixel: the reading error is |m - p|, px, the
distance between the measured and the predicted pixel, RMS over the seen readings. At a
workspace pose v the prediction of target j is off by e_vj = J_vj delta, J_vj (2 x (p + 3k))
the pixel's Jacobian in the identified parameters and the k targets' offsets
(:meth:`identification.calibrated_model.CalibratedModel.target_pixel_jacobians`) and delta ~ N(0, C), C
their joint covariance (model.json's ``targets.covariance``). A new reading adds the fit's
scatter n ~ N(0, sigma^2 I), sigma px per coordinate (the record's ``sigma``). Over the
readings R the camera would see at the workspace poses (a target in front of it and inside
the image; :func:`identification.instruments.camera.in_view`):

* ``model_error_rms_px``: sqrt(mean_R trace(J C J^T)), the model's error against the true
  arm's pixels;
* ``model_error_p95_px``: the 95th percentile of |e| over readings and estimates (draws);
* ``heldout_rms_bound95_px``: the 95% bound of one calibration's model-error RMS,
  sqrt(delta^T M delta), M = mean_R J^T J (draws);
* ``heldout_measured_rms_px``: sqrt(mean_R trace(J C J^T) + 2 sigma^2), the expected held-out
  RMS that ``validate`` measures;
* ``heldout_measured_p95_px``: the 95th percentile of |e + n|.

The camera's intrinsics come from ``--camera`` as for validate. When the calibration estimated
them with the arm (a board without ``--camera``: pass the camera_info.yaml it wrote), their
uncertainty is in C too: J gains d pixel / d intrinsics and C is the joint covariance of the
parameters, offsets and intrinsics (:mod:`identification.estimated_intrinsics`; without their
correlation with the arm's parameters the figures are some 30 times too large).
Camera 1's pixels only: a calibration with two cameras is refused (the second camera's pose
is not in model.json's covariance).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from .accuracy import covariance_draws, record_workspace
from .calibrated_model import record_model

if TYPE_CHECKING:
    from .calibrated_model import CalibratedModel
    from .instruments.camera import CameraIntrinsics
    from .record import CalibrationRecord

__all__ = ["PixelAccuracy", "predict_pixel_accuracy", "record_pixel_prediction"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PixelAccuracy:
    """A camera calibration's accuracy over a workspace, px (module docstring)."""

    model_error_rms_px: float
    model_error_p95_px: float
    rms_bound95_px: float
    heldout_measured_rms_px: float
    measured_p95_px: float
    sigma_px: float
    n_readings: int
    """Target readings the camera would see at the workspace poses."""
    n_workspace: int
    n_parameters: int
    """The rows of the covariance drawn from: the arm's identified parameters and every target's
    offset (3 each; a board's follow from its pose, 6 parameters)."""
    n_arm_parameters: int = 0
    """The arm's identified parameters among them."""
    intrinsics: tuple[str, ...] = ()
    """The camera's intrinsics among them, estimated with the arm (none when given)."""


def predict_pixel_accuracy(model: CalibratedModel, camera: CameraIntrinsics, q_rad: Array,
                           n_draws: int = 4000, seed: int = 0) -> PixelAccuracy:
    """The pixel accuracy (module docstring) of ``model`` seen by ``camera`` at the poses ``q_rad``."""
    predicted = model.target_pixels(q_rad, camera)
    if not predicted.seen.any():
        raise CalibrationError(f"the camera sees none of the targets at these {len(q_rad)} poses")
    jac = predicted.jacobian[predicted.seen]
    covariance, sigma = model.determined_target_covariance(), model.sigma
    per_reading = np.einsum("rip,pq,riq->r", jac, covariance, jac)
    rng = np.random.default_rng([seed, 13])
    delta = covariance_draws(covariance, n_draws, rng)
    moment = np.einsum("rip,riq->pq", jac, jac) / len(jac)
    errors = np.einsum("rip,kp->kri", jac, delta[:200])
    scatter = rng.normal(0.0, sigma, errors.shape)
    return PixelAccuracy(
        model_error_rms_px=float(np.sqrt(per_reading.mean())),
        model_error_p95_px=float(np.percentile(np.linalg.norm(errors, axis=2), 95)),
        rms_bound95_px=float(np.percentile(np.sqrt(np.einsum("kp,pq,kq->k", delta, moment, delta)), 95)),
        heldout_measured_rms_px=float(np.sqrt(per_reading.mean() + 2 * sigma**2)),
        measured_p95_px=float(np.percentile(np.linalg.norm(errors + scatter, axis=2), 95)),
        sigma_px=sigma, n_readings=len(jac), n_workspace=len(q_rad), n_parameters=len(covariance),
        n_arm_parameters=len(model.identified),
        intrinsics=() if model.target_intrinsics is None else model.target_intrinsics.names)


def record_pixel_prediction(record: CalibrationRecord, camera: CameraIntrinsics,
                            workspace: str | Array = "calibrated") -> tuple[PixelAccuracy, str]:
    """(pixel accuracy, where) of a camera calibration record over ``workspace`` (as
    :func:`identification.accuracy.record_prediction`)."""
    if any(e.name.startswith("camera2.") for e in record.instrument):
        raise CalibrationError(f"{record.source}: a calibration with two cameras: its accuracy in px is "
                               "computed for one camera (model.json holds no covariance of camera 2's pose)")
    model = record_model(record)
    if model is None:
        raise CalibrationError(f"{record.source}: has no model.json: re-run ta40-calib calibrate")
    if isinstance(workspace, str):
        q, where = record_workspace(record, workspace, model.error_model)
    else:
        q, where = np.asarray(workspace, float), f"{len(workspace)} given poses"
    return predict_pixel_accuracy(model, camera, q), where
