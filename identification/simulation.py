"""Synthetic experiments: a randomly perturbed arm seen from a displaced instrument.

The true arm has every one of its 6(n+1) generalized errors drawn at random (normal,
``translation_mm`` and ``rotation_deg`` standard deviations), so it is a physical arm,
not one built inside the identifiable set. The instrument frame is turned at random
(uniform over rotations) and placed ``distance_m`` away in a random direction. Poses
are uniform over the joint limits; measurements get isotropic normal noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .data import MeasurementSet
from .error_model import ErrorModel
from .estimation import Registration

__all__ = ["SimulatedExperiment", "simulate", "random_errors"]


@dataclass(frozen=True)
class SimulatedExperiment:
    calibration: MeasurementSet
    heldout: MeasurementSet
    heldout_true_mm: np.ndarray
    """Noise-free positions of the held-out poses, instrument frame."""
    true_x: np.ndarray
    instrument: Registration
    """True instrument <- base transform."""
    noise_mm: float
    seed: int


def random_errors(
    em: ErrorModel, rng: np.random.Generator, translation_mm: float = 1.0, rotation_deg: float = 0.2
) -> np.ndarray:
    """All 6(n+1) errors drawn normal with these standard deviations (mm, deg)."""
    scale = np.tile(np.r_[np.full(3, translation_mm), np.full(3, np.radians(rotation_deg))], em.n_frames)
    return rng.normal(0.0, 1.0, em.n_parameters) * scale


def simulate(
    em: ErrorModel,
    n_poses: int = 100,
    n_heldout: int = 100,
    noise_mm: float = 0.05,
    seed: int = 0,
    translation_mm: float = 1.0,
    rotation_deg: float = 0.2,
    distance_m: tuple[float, float] = (2.0, 3.0),
) -> SimulatedExperiment:
    """A calibration set and a held-out set from one random true arm and instrument."""
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    distance_mm = rng.uniform(*distance_m) * 1e3
    # A uniform random rotation: a normalised 4-D normal vector is a uniform unit quaternion.
    rotation = pin.Quaternion(*(rng.normal(size=4))).normalized().toRotationMatrix()
    instrument = Registration(rotation, direction * distance_mm)

    def measure(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
        exact = instrument.apply(em.positions_mm(true_x, q))
        return q, exact, exact + rng.normal(0.0, noise_mm, exact.shape)

    q_cal, _, measured_cal = measure(n_poses)
    q_val, exact_val, measured_val = measure(n_heldout)
    return SimulatedExperiment(
        calibration=MeasurementSet(q_cal, measured_cal, "<simulated calibration>"),
        heldout=MeasurementSet(q_val, measured_val, "<simulated held-out>"),
        heldout_true_mm=exact_val,
        true_x=true_x,
        instrument=instrument,
        noise_mm=noise_mm,
        seed=seed,
    )
