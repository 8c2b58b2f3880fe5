"""Gross outliers: find them from the data's own noise level, then fit without them.

Tracker data has dropped beams and mis-sighted reflectors: a few poses off by
millimetres while the rest are good to a few hundredths. The procedure:

1. a plain least-squares fit of all poses (:func:`identification.estimation.calibrate`);
2. iteratively reweighted least squares (a Gauss-Newton step or two per round) with
   Cauchy weights on the per-pose distance d_i = |r_i|:
   w_i = 1 / (1 + (d_i / (c s))^2), c = 2.3849 (95% efficiency at the normal),
   s re-estimated at every round from the median distance (below), so outliers lose
   their pull on the fit without any fixed millimetre threshold;
3. a pose is an outlier when d_i > ``threshold`` * sigma_hat (default 4.5), where
   sigma_hat = median(d) / 1.5382 is the robust per-coordinate noise level (for
   isotropic normal noise sigma, d / sigma follows a chi distribution with 3 degrees of
   freedom, whose median is 1.5382). For clean data 4.5 sigma flags a pose with
   probability 1.5e-4;
4. a final plain least-squares fit on the inliers only, warm-started from the robust fit
   (its registration is kept; frame 0's errors refine it): its estimates and covariance
   are those of a clean data set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .error_model import ErrorModel
from .estimation import CalibrationResult, calibrate
from .redundancy import IdentifiableSet, analytical_elimination

__all__ = ["RobustCalibration", "calibrate_robust", "CHI3_MEDIAN", "DEFAULT_THRESHOLD"]

CHI3_MEDIAN = 1.5382
"""Median of the chi distribution with 3 degrees of freedom."""

DEFAULT_THRESHOLD = 4.5
"""Outlier threshold in units of the robust noise level sigma_hat."""

_CAUCHY_C = 2.3849


@dataclass(frozen=True)
class RobustCalibration:
    """The final inlier fit, and which poses were left out and why."""

    result: CalibrationResult
    outliers: tuple[int, ...]
    """Indices (0-based) of the poses left out."""
    outlier_distances_mm: tuple[float, ...]
    """Their distance to the robust fit's prediction."""
    sigma_hat_mm: float
    threshold_mm: float


def _robust_sigma(distances_mm: np.ndarray) -> float:
    return float(np.median(distances_mm) / CHI3_MEDIAN)


def calibrate_robust(
    em: ErrorModel,
    q_rad,
    measured_mm,
    identifiable: IdentifiableSet | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    rounds: int = 6,
) -> RobustCalibration:
    """Calibrate with gross outliers detected and excluded (module docstring)."""
    q, measured = np.asarray(q_rad, float), np.asarray(measured_mm, float)
    identifiable = identifiable or analytical_elimination(em, "position")
    fit = calibrate(em, q, measured, identifiable)
    weights = np.ones(len(q))
    for _ in range(rounds):
        distances = np.linalg.norm(fit.residuals_mm, axis=1)
        scale = _CAUCHY_C * max(_robust_sigma(distances), 1e-12)
        new_weights = 1.0 / (1.0 + (distances / scale) ** 2)
        if np.max(np.abs(new_weights - weights)) < 0.01:
            break
        weights = new_weights
        # One or two Gauss-Newton steps per reweighting are enough: the weights move on.
        fit = calibrate(em, q, measured, identifiable, max_evaluations=3, weights=weights, start=fit)
    distances = np.linalg.norm(fit.residuals_mm, axis=1)  # unweighted, at the last fit
    sigma_hat = _robust_sigma(distances)
    limit = threshold * sigma_hat
    outliers = np.flatnonzero(distances > limit)
    inliers = np.flatnonzero(distances <= limit)
    final = calibrate(em, q[inliers], measured[inliers], identifiable, start=fit)
    return RobustCalibration(
        result=final,
        outliers=tuple(int(i) for i in outliers),
        outlier_distances_mm=tuple(float(distances[i]) for i in outliers),
        sigma_hat_mm=sigma_hat,
        threshold_mm=float(limit),
    )
