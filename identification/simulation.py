"""Synthetic experiments: a randomly perturbed arm seen from a displaced instrument.

The true arm has every one of its 6(n+1) generalized errors drawn at random (normal,
``translation_mm`` and ``rotation_deg`` standard deviations), so it is a physical arm,
not one built inside the identifiable set. The instrument frame is turned at random
(uniform over rotations) and placed ``distance_m`` away in a random direction. Poses
are uniform over the joint limits; measurements get isotropic normal noise.

Synthetic twins of what real arms do and simulations usually do not (each drawn from
its own random stream, so the default experiment is the same with or without them):

* ``frozen_joints``: joints that hardly move in the data (a torso), each spread
  uniformly over the given width (rad) around a random angle;
* ``deflection_mm``: joint deflections dq_i = c_i tau_i(q) from gravity torques of
  lumped unit masses at the link origins (:mod:`ta40_pin.dynamics`), c_i drawn uniform
  in [0.5, 1.5] and scaled so the tool moves by ``deflection_mm`` RMS over the
  calibration poses: error that no geometric parameter holds;
* ``harmonic_mrad``: joint transmission errors, first and second harmonics of each
  revolute joint's own angle (:mod:`identification.models.harmonics`), amplitudes drawn
  normal with this standard deviation (mrad): a cable or harmonic drive.

The true joint terms are in the layout of
``NonGeometricModel(robot, model_terms("full"))`` (:meth:`SimulatedExperiment.true_terms`),
so a calibration with that model can be compared with them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.dynamics import gravity_torques, lumped_mass_model
from ta40_pin.errors import ParameterError
from ta40_pin.robot import Robot

from .data import MeasurementSet, write_measurements
from .error_model import ErrorModel
from .estimation import Registration
from .metrics import rms
from .models.harmonics import JointHarmonics
from .outputs import atomic_output_dir

__all__ = ["SIMULATION_FILES", "SimulatedExperiment", "simulate", "random_errors", "random_instrument"]

SIMULATION_FILES = ("calibration.csv", "heldout.csv", "truth.json")
"""What :meth:`SimulatedExperiment.write` writes, in this order."""


@dataclass(frozen=True)
class SimulatedExperiment:
    calibration: MeasurementSet
    heldout: MeasurementSet
    heldout_true_mm: NDArray[np.float64]
    """Noise-free positions of the held-out poses, instrument frame."""
    true_x: NDArray[np.float64]
    instrument: Registration
    """True instrument <- base transform."""
    noise_mm: float
    seed: int
    compliance_rad_per_nm: NDArray[np.float64] | None = None
    """Per chain joint, when the true arm deflects under gravity (lumped unit masses)."""
    harmonics_rad: np.ndarray | None = None
    """sin1, cos1, sin2, cos2 of each revolute joint, when the true arm has transmission errors."""

    def true_terms(self, n_joints: int, n_harmonics: int) -> np.ndarray:
        """The true joint terms in the full model's layout: compliances, then harmonics
        (zeros where the true arm has none)."""
        c = np.zeros(n_joints) if self.compliance_rad_per_nm is None else self.compliance_rad_per_nm
        h = np.zeros(n_harmonics) if self.harmonics_rad is None else self.harmonics_rad
        return np.r_[c, h]

    def truth(self, robot: Robot) -> dict:
        """The content of truth.json: what a calibration of ``robot`` should find (mm, rad)."""
        return {
            "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame},
            "seed": self.seed,
            "noise_mm": self.noise_mm,
            "true_errors": {n: float(v) for n, v in zip(ErrorModel(robot).names, self.true_x)},
            "instrument_rotation": self.instrument.rotation.tolist(),
            "instrument_translation_mm": self.instrument.translation_mm.tolist(),
            "heldout_true_mm": self.heldout_true_mm.tolist(),
        }

    def write(self, directory: str | Path, robot: Robot, force: bool = False) -> Path:
        """Write calibration.csv, heldout.csv and truth.json into ``directory``, atomically
        (all or none); ``robot`` is the arm simulated. ``force`` replaces a previous output
        of ta40-calib only (:func:`identification.outputs.check_output_dir`)."""
        joint_types = ErrorModel(robot).joint_types
        note = (f"simulated by ta40-calib (seed {self.seed}, noise {self.noise_mm} mm); "
                "joints rad, positions mm in the instrument frame")
        calibration, heldout, truth = SIMULATION_FILES
        with atomic_output_dir(directory, force, inputs=(robot.source,)) as tmp:
            write_measurements(tmp / calibration, self.calibration, note, joint_types)
            write_measurements(tmp / heldout, self.heldout, note, joint_types)
            (tmp / truth).write_text(json.dumps(self.truth(robot), indent=1) + "\n")
        return Path(directory)


def joint_deflections(em: ErrorModel, q_rad: NDArray[np.float64],
                      compliance: ArrayLike) -> NDArray[np.float64]:
    """dq = c * tau(q) (rad), tau the gravity torques of unit masses at the chain's link origins."""
    model = lumped_mass_model(em.robot, em.chain)
    full = np.tile(pin.neutral(model), (len(q_rad), 1))
    full[:, em.q_indices] = q_rad
    tau = gravity_torques(model, full)[:, [model.joints[j].idx_v for j in em.chain]]
    return tau * np.asarray(compliance, float)


def random_errors(
    em: ErrorModel, rng: np.random.Generator, translation_mm: float = 1.0, rotation_deg: float = 0.2
) -> NDArray[np.float64]:
    """All 6(n+1) errors drawn normal with these standard deviations (mm, deg)."""
    scale = np.tile(np.r_[np.full(3, translation_mm), np.full(3, np.radians(rotation_deg))], em.n_frames)
    return rng.normal(0.0, 1.0, em.n_parameters) * scale


def random_instrument(rng: np.random.Generator, distance_m: tuple[float, float] = (2.0, 3.0)) -> Registration:
    """An instrument turned at random (uniform over rotations), ``distance_m`` away in a random direction."""
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    distance_mm = rng.uniform(*distance_m) * 1e3
    # A uniform random rotation: a normalised 4-D normal vector is a uniform unit quaternion.
    rotation = pin.Quaternion(*(rng.normal(size=4))).normalized().toRotationMatrix()
    return Registration(rotation, direction * distance_mm)


def simulate(
    em: ErrorModel,
    n_poses: int = 100,
    n_heldout: int = 100,
    noise_mm: float = 0.05,
    seed: int = 0,
    translation_mm: float = 1.0,
    rotation_deg: float = 0.2,
    distance_m: tuple[float, float] = (2.0, 3.0),
    frozen_joints: Mapping[int, float] | None = None,
    deflection_mm: float = 0.0,
    measurement: str = "point",
    rotation_noise_deg: float = 0.01,
    harmonic_mrad: float = 0.0,
) -> SimulatedExperiment:
    """A calibration set and a held-out set from one random true arm and instrument.

    ``frozen_joints`` maps a chain joint index (0-based) to its spread in rad;
    ``deflection_mm`` is the RMS tool deflection of a gravity-compliant true arm;
    ``harmonic_mrad`` the spread of its joints' transmission harmonics.
    ``measurement="pose"`` also measures the tool frame's orientation, with normal
    rotation noise of ``rotation_noise_deg`` per axis (a right-multiplied exp3 of it).
    """
    if measurement not in ("point", "position", "pose"):
        raise ParameterError(f"simulate measures a point or a pose, not {measurement!r}")
    rng = np.random.default_rng(seed)
    twin_rng = np.random.default_rng([seed, 1])
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    instrument = random_instrument(rng, distance_m)
    frozen = {j: (twin_rng.uniform(0.25, 0.75), width) for j, width in (frozen_joints or {}).items()}
    compliance = twin_rng.uniform(0.5, 1.5, em.n_joints) if deflection_mm > 0 else None
    harmonic_terms = JointHarmonics(2).bind(em)
    n_harmonics = len(harmonic_terms.parameters)
    harmonics = (np.random.default_rng([seed, 3]).normal(0.0, harmonic_mrad * 1e-3, n_harmonics)
                 if harmonic_mrad > 0 else None)

    def true_joints(q: np.ndarray) -> np.ndarray:
        """The true joint angles at commanded ``q``: with deflection and transmission errors."""
        out = q if compliance is None else q + joint_deflections(em, q, compliance)
        if harmonics is not None:
            out = out + harmonic_terms.basis(q) @ harmonics
        return out

    def poses(n: int) -> NDArray[np.float64]:
        q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
        for j, (where, width) in frozen.items():
            centre = em.lower_rad[j] + where * (em.upper_rad[j] - em.lower_rad[j])
            q[:, j] = centre + twin_rng.uniform(-0.5 * width, 0.5 * width, n)
        return q

    q_cal = poses(n_poses)
    if compliance is not None:  # scaled in two passes: deflection is nearly linear in c
        rigid = em.positions_mm(true_x, q_cal)
        compliance = compliance * 1e-6
        for _ in range(2):
            bent = em.positions_mm(true_x, q_cal + joint_deflections(em, q_cal, compliance))
            moved_mm = rms(bent - rigid)
            compliance = compliance * (deflection_mm / moved_mm if moved_mm > 0 else 0.0)

    rotation_rng = np.random.default_rng([seed, 2])

    def measure(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                NDArray[np.float64] | None]:
        q_true = true_joints(q)
        exact = instrument.apply(em.positions_mm(true_x, q_true))
        measured = exact + rng.normal(0.0, noise_mm, exact.shape)
        if measurement != "pose":
            return exact, measured, None
        noise_rad = np.radians(rotation_noise_deg)
        quats = []
        for tool in em.placements(true_x, q_true)[:, :3, :3]:
            rotation = instrument.rotation @ tool @ pin.exp3(rotation_rng.normal(0.0, noise_rad, 3))
            quats.append(pin.Quaternion(rotation).coeffs())  # x, y, z, w
        return exact, measured, np.array(quats)

    _, measured_cal, quats_cal = measure(q_cal)
    q_val = poses(n_heldout)
    exact_val, measured_val, quats_val = measure(q_val)
    return SimulatedExperiment(
        calibration=MeasurementSet(q_cal, measured_cal, "<simulated calibration>",
                                   orientations_xyzw=quats_cal),
        heldout=MeasurementSet(q_val, measured_val, "<simulated held-out>", orientations_xyzw=quats_val),
        heldout_true_mm=exact_val,
        true_x=true_x,
        instrument=instrument,
        noise_mm=noise_mm,
        seed=seed,
        compliance_rad_per_nm=compliance,
        harmonics_rad=harmonics,
    )
