"""The instrument frame registered on the arm: Kabsch's rigid fit and Umeyama's similarity.

Below the measurement models (:mod:`identification.instruments`), which register
their instrument with it, and the estimator (:mod:`identification.estimation`), which
re-exports it. Positions in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

__all__ = ["Registration", "RegistrationError", "register_points", "register_similarity"]


@dataclass(frozen=True, eq=False)
class Registration:
    """Instrument frame <- robot base: p_instrument = rotation @ p_base + translation_mm."""

    rotation: NDArray[np.float64]
    translation_mm: NDArray[np.float64]

    def apply(self, points_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        return points_mm @ self.rotation.T + self.translation_mm


class RegistrationError(CalibrationError):
    """The instrument frame cannot be registered on these points (too few, or on a line)."""

    def __init__(self, n_poses: int, reason: str):
        self.n_poses, self.reason = n_poses, reason
        super().__init__(reason)


def _best_fit(
    model_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float, NDArray[np.float64], NDArray[np.float64]]:
    """(R, scale, model centroid, measured centroid) of measured = scale R model + t.

    Kabsch's rotation and Umeyama's (1991) scale share one SVD of the cross-covariance.
    """
    if len(model_mm) < 3:
        raise RegistrationError(len(model_mm), "registration needs at least 3 poses")
    mc, sc = model_mm.mean(axis=0), measured_mm.mean(axis=0)
    centred = model_mm - mc
    h = centred.T @ (measured_mm - sc)
    u, s, vt = np.linalg.svd(h)
    if s[1] < 1e-9 * max(s[0], 1e-300):
        raise RegistrationError(
            len(model_mm),
            "the measured points are (nearly) on a line: the instrument frame cannot be registered",
        )
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    scale = float((s[0] + s[1] + d * s[2]) / np.sum(centred**2))
    return rotation, scale, mc, sc


def register_points(model_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]) -> Registration:
    """Best-fit rigid transform taking ``model_mm`` onto ``measured_mm`` (Kabsch 1976)."""
    rotation, _, mc, sc = _best_fit(model_mm, measured_mm)
    return Registration(rotation, sc - rotation @ mc)


def register_similarity(model_mm: NDArray[np.float64],
                        measured_mm: NDArray[np.float64]) -> tuple[Registration, float]:
    """Best-fit similarity: measured = scale R model + t (Umeyama 1991). Returns (R, t), scale.

    The scale of a rigid arm against its nominal model is 1 up to its small errors; the
    unit checks read the unit of the measurements off it.
    """
    rotation, scale, mc, sc = _best_fit(model_mm, measured_mm)
    return Registration(rotation, sc - scale * rotation @ mc), scale
