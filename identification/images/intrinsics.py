"""A camera's intrinsics from the board's views alone: Zhang's calibration, the start of the joint
fit; and which distortion terms the joint fit estimates, by cross-validation.

``cv2.calibrateCamera`` (Zhang 2000, "A flexible new technique for camera calibration") fits
K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] and the plumb_bob distortion D = (k1, k2, p1, p2, k3)
to the corners of a planar board seen in several views, with one board pose per view (6
unknowns each). It does not know that the views are tied by the arm's kinematics: that is
what the joint fit (:mod:`identification.instruments.board_intrinsics`) adds.

The terms of D not chosen are held at 0 (OpenCV's ``CALIB_FIX_K1..K3``, ``CALIB_ZERO_TANGENT_DIST``);
the skew is 0 (OpenCV has none). Views with fewer than :data:`~.handeye.MIN_CORNERS` corners
are left out, as in the hand-eye start.

Which terms (:func:`choose_distortion`): each candidate of :data:`DISTORTION_CANDIDATES` is fitted
jointly with the geometric arm on all views, then k-fold cross-validated over the views by
``--model auto``'s machinery (:func:`identification.terms.selection.cross_validate`: a fold's
parameters are one Gauss-Newton step from the fit of all views on the others; its error, the
held-out views' pixels predicted from their joint angles alone); the choice is the smallest
candidate that no larger one beats by more than that one's standard error
(:func:`identification.terms.selection.first_unbeaten`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from .handeye import MIN_CORNERS

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..instruments.board_intrinsics import BoardIntrinsicsMeasurement
    from ..instruments.camera import CameraIntrinsics
    from ..kinematic_errors import ErrorModel

__all__ = ["DISTORTION_CANDIDATES", "ZhangCalibration", "board_views", "choose_distortion",
           "reprojection_rms", "zhang_calibration"]

Array = NDArray[np.float64]

DISTORTION_CANDIDATES: tuple[tuple[str, ...], ...] = ((), ("k1",), ("k1", "k2"), ("k1", "k2", "p1", "p2"),
                                                      ("k1", "k2", "p1", "p2", "k3"))
"""The distortion terms :func:`choose_distortion` cross-validates, smallest first."""

MIN_ZHANG_VIEWS = 3
"""Views Zhang's method needs for fx, fy, cx, cy from a planar board (two give the focal lengths only)."""


@dataclass(frozen=True)
class ZhangCalibration:
    intrinsics: CameraIntrinsics
    rms_px: float
    """OpenCV's RMS reprojection error over the views used, px (per corner, both coordinates)."""
    views: tuple[int, ...]
    """The rows (views) used."""


def _fix_flags(terms: tuple[str, ...]) -> int:
    """OpenCV's flags that hold the plumb_bob terms not in ``terms`` at 0."""
    import cv2

    flags = 0
    for term, flag in (("k1", cv2.CALIB_FIX_K1), ("k2", cv2.CALIB_FIX_K2), ("k3", cv2.CALIB_FIX_K3)):
        if term not in terms:
            flags |= flag
    if "p1" not in terms or "p2" not in terms:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def board_views(pixels: Array, points_mm: Array) -> tuple[list[Array], list[Array], tuple[int, ...]]:
    """The object points (K_i, 3) and image points (K_i, 2) of each view with at least
    ``MIN_CORNERS`` corners seen, and the views' rows."""
    points = np.asarray(points_mm, float).reshape(-1, 3)
    per_view = np.asarray(pixels, float).reshape(len(pixels), -1, 2)
    objects, images, rows = [], [], []
    for row, seen_px in enumerate(per_view):
        seen = np.isfinite(seen_px).all(axis=1)
        if seen.sum() >= MIN_CORNERS:
            objects.append(points[seen].astype(np.float32))
            images.append(seen_px[seen].astype(np.float32))
            rows.append(row)
    return objects, images, tuple(rows)


def zhang_calibration(pixels: Array, points_mm: Array, width: int, height: int,
                      terms: tuple[str, ...] = ("k1", "k2")) -> ZhangCalibration:
    """``cv2.calibrateCamera`` on the views of ``pixels`` (N, 2K; NaN where not seen) of the
    board's ``points_mm`` (K, 3, z = 0: planar) in ``width`` x ``height`` px images, with the
    distortion ``terms`` free (module docstring)."""
    import cv2

    from ..instruments.camera import CameraIntrinsics

    objects, images, rows = board_views(pixels, points_mm)
    if len(rows) < MIN_ZHANG_VIEWS:
        raise CalibrationError(f"the camera's intrinsics need {MIN_ZHANG_VIEWS} views or more of the board "
                               f"with {MIN_CORNERS} corners each, got {len(rows)}: pass --camera "
                               "camera_info.yaml, or take more images")
    rms, matrix, distortion, _, _ = cv2.calibrateCamera(objects, images, (width, height), None, None,
                                                        flags=_fix_flags(terms))
    matrix = np.asarray(matrix, np.float64)
    matrix[0, 1] = 0.0
    d = np.zeros(5)
    d[: min(5, np.size(distortion))] = np.asarray(distortion, np.float64).ravel()[:5]
    return ZhangCalibration(CameraIntrinsics(matrix, d, int(width), int(height)), float(rms), rows)


def reprojection_rms(pixels: Array, points_mm: Array, intrinsics: CameraIntrinsics) -> float:
    """RMS pixel error (per corner, the distance) of each view of ``pixels`` re-projected after
    its own board pose (``cv2.solvePnP``) through ``intrinsics``: how well the intrinsics
    explain views they were not fitted to, whatever their board poses."""
    import cv2

    objects, images, _ = board_views(pixels, points_mm)
    squared, count = 0.0, 0
    for obj, img in zip(objects, images):
        ok, rvec, tvec = cv2.solvePnP(obj.astype(np.float64), img.astype(np.float64), intrinsics.matrix,
                                      intrinsics.distortion, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        projected = cv2.projectPoints(obj.astype(np.float64), rvec, tvec, intrinsics.matrix,
                                      intrinsics.distortion)[0].reshape(-1, 2)
        squared += float(np.sum((projected - img) ** 2))
        count += len(img)
    return float(np.sqrt(squared / max(count, 1)))


def choose_distortion(em: ErrorModel, data: MeasurementSet, points_mm: Array, width: int, height: int,
                      pixel_noise_px: float = 0.5, folds: int = 5,
                      candidates: tuple[tuple[str, ...], ...] = DISTORTION_CANDIDATES,
                      ) -> BoardIntrinsicsMeasurement:
    """The board-with-intrinsics instrument of ``data`` with the distortion terms cross-validation
    chooses (module docstring); its ``choice`` holds each candidate's CV RMS and standard error (px)."""
    from ..estimation import fit_data
    from ..folds import cv_folds
    from ..instruments.board_intrinsics import BoardIntrinsicsMeasurement
    from ..instruments.camera import CameraIntrinsics
    from ..redundancy import analytical_elimination
    from ..terms.selection import Candidate, cross_validate, first_unbeaten

    camera = CameraIntrinsics.ideal(1000.0, int(width), int(height))
    parts = cv_folds(len(data), folds)
    fitted, models = [], {}
    for terms in candidates:
        name = ",".join(terms) or "none"
        model = BoardIntrinsicsMeasurement.for_data(em, data, intrinsics=camera, points_mm=points_mm,
                                                    pixel_noise_px=pixel_noise_px, distortion_terms=terms)
        identifiable = analytical_elimination(em, model)
        try:
            result, jac = fit_data(em, data, model, identifiable)
        except CalibrationError:
            continue
        cv, se, per_fold = cross_validate(result, jac, data, model, parts)
        fitted.append(Candidate(name, identifiable.count + len(model.instrument_layout), cv, se, per_fold))
        models[name] = model
    chosen = first_unbeaten(fitted)
    if chosen is None:
        raise CalibrationError(f"{data.source}: no distortion model could be fitted to the board's pixels")
    choice = {"chosen": chosen.name, "folds": folds, "unit": "px",
              "rule": "the fewest terms that no larger set predicts better by more than its standard error",
              "candidates": [{"terms": c.name, "cv_rms_px": c.cv_rms, "cv_se_px": c.cv_se} for c in fitted]}
    best = models[chosen.name]
    return BoardIntrinsicsMeasurement.for_data(em, data, intrinsics=camera, points_mm=points_mm,
                                               pixel_noise_px=pixel_noise_px,
                                               distortion_terms=best.distortion_terms, choice=choice)
