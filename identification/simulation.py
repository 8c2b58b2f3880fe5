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
  calibration poses: error that no geometric parameter holds; ``sag="nonlinear"`` bends
  it as dq_i = c_i tau_i |tau_i| instead, a joint softer as it is loaded, which no
  compliance model holds exactly;
* ``harmonic_mrad``: joint transmission errors, first and second harmonics of each
  revolute joint's own angle (:mod:`identification.terms.harmonics`), amplitudes drawn
  normal with this standard deviation (mrad): a cable or harmonic drive;
  ``harmonic_orders`` other orders (``(3,)``: third harmonics, which no candidate of
  ``auto`` has).

Two twins of what real data do that the post-fit guard once refused: a camera whose
target is on the tool point (:func:`simulate_camera` with offset 0: the last axis's tilts
are barely seen), and an arm measured at commanded angles on a grid of joint values
(:func:`grid_configurations`, :func:`simulate_commanded`: joint noise of a cable-driven
arm's repeatability, its tool point off the last axis, harmonics and compliance).

The true joint terms are in the layout of
``NonGeometricModel(robot, model_terms("full"))`` (:meth:`SimulatedExperiment.true_terms`),
so a calibration with that model can be compared with them.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.dynamics import gravity_torques, lumped_mass_model
from ta40_pin.errors import CalibrationError, ParameterError
from ta40_pin.robot import Robot

from .data import MeasurementSet, write_measurements
from .estimation import Registration
from .instruments.planes import touch_planes
from .kinematic_errors import ErrorModel
from .metrics import rms
from .terms.harmonics import JointHarmonics

if TYPE_CHECKING:
    from .instruments.camera import CameraIntrinsics
    from .instruments.eye_in_hand import EyeInHandMeasurement
    from .instruments.noise import TrackerNoise
    from .terms.compliance import Payload
from .outputs import atomic_output_dir

__all__ = ["SIMULATION_FILES", "CIRCLES_FILE", "SimulatedExperiment", "InstrumentExperiment", "simulate",
           "circle_configurations", "simulate_wrench_compliant", "grid_configurations", "simulate_commanded",
           "simulate_reflectors", "simulate_planes", "simulate_camera", "random_errors", "random_instrument",
           "TruthFile", "read_truth", "not_a_truth", "EyeInHandCell", "eye_in_hand_cell", "BoardExperiment",
           "simulate_board", "poses_on_arm", "truth_content", "urdf_relative"]

SIMULATION_FILES = ("calibration.csv", "heldout.csv", "truth.json")
CIRCLES_FILE = "circles.csv"
"""Written beside them when the simulation has circles (one joint moving at a time)."""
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
    circles: MeasurementSet | None = None
    """Points measured with one joint moving at a time (:func:`circle_configurations`), if asked for."""
    sag: str = "lumped"
    """How the compliant arm bends (:data:`SAGS`)."""
    harmonic_orders: tuple[int, ...] = (1, 2)
    """The orders of ``harmonics_rad``: sin k q, cos k q of each revolute joint for each k."""

    def true_terms(self, n_joints: int, n_harmonics: int) -> np.ndarray:
        """The true joint terms in the full model's layout: compliances, then harmonics
        (zeros where the true arm has none)."""
        if (self.sag, self.harmonic_orders) != ("lumped", (1, 2)):
            raise ParameterError("the full model holds a lumped sag and harmonics 1 and 2 only, not "
                                 f"this twin's {self.sag} sag and harmonics {self.harmonic_orders}")
        c = np.zeros(n_joints) if self.compliance_rad_per_nm is None else self.compliance_rad_per_nm
        h = np.zeros(n_harmonics) if self.harmonics_rad is None else self.harmonics_rad
        return np.r_[c, h]

    def truth(self, robot: Robot) -> dict:
        """The content of truth.json: what a calibration of ``robot`` should find (mm, rad)."""
        return truth_content(robot, self.seed, self.noise_mm, self.true_x, self.instrument,
                             {"compliance_rad_per_nm": _listed(self.compliance_rad_per_nm),
                              "harmonics_rad": _listed(self.harmonics_rad), **self._twin_kinds()},
                             self.heldout_true_mm)

    def _twin_kinds(self) -> dict[str, object]:
        """The sag and the harmonic orders when they are not the default (which truth.json omits)."""
        kinds: dict[str, object] = {} if self.sag == "lumped" else {"sag": self.sag}
        if self.harmonic_orders != (1, 2):
            kinds["harmonic_orders"] = list(self.harmonic_orders)
        return kinds

    def write(self, directory: str | Path, robot: Robot, force: bool = False) -> Path:
        """Write calibration.csv, heldout.csv, truth.json (and circles.csv) into ``directory``, atomically
        (all or none); ``robot`` is the arm simulated. ``force`` replaces a previous output
        of ta40-calib only (:func:`identification.outputs.check_output_dir`)."""
        joint_types = ErrorModel(robot).joint_types
        note = (f"simulated by ta40-calib (seed {self.seed}, noise {self.noise_mm} mm); "
                "joints rad, positions mm in the instrument frame")
        calibration, heldout, truth = SIMULATION_FILES
        with atomic_output_dir(directory, force, inputs=(robot.source,)) as tmp:
            write_measurements(tmp / calibration, self.calibration, note, joint_types)
            write_measurements(tmp / heldout, self.heldout, note, joint_types)
            if self.circles is not None:
                write_measurements(tmp / CIRCLES_FILE, self.circles, note + "; one joint moving at a time",
                                   joint_types)
            stored = urdf_relative(self.truth(robot), Path(directory))  # the URDF relative to truth.json
            (tmp / truth).write_text(json.dumps(stored, indent=1) + "\n")
        return Path(directory)


def truth_content(robot: Robot, seed: int, noise_mm: float | None, true_x: NDArray[np.float64],
                  instrument: Registration, joint_terms: Mapping[str, object],
                  heldout_true_mm: NDArray[np.float64]) -> dict:
    """truth.json's common keys (:meth:`SimulatedExperiment.truth`, :meth:`BoardExperiment.truth`)."""
    return {
        "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame},
        "seed": seed,
        "noise_mm": noise_mm,
        "true_errors": {n: float(v) for n, v in zip(ErrorModel(robot).names, true_x)},
        "instrument_rotation": instrument.rotation.tolist(),
        "instrument_translation_mm": instrument.translation_mm.tolist(),
        "joint_terms": dict(joint_terms),
        "heldout_true_mm": np.asarray(heldout_true_mm).tolist(),
    }


def urdf_relative(truth: dict, directory: Path) -> dict:
    """``truth`` with its robot's URDF relative to ``directory``, where truth.json lies (a
    copy of the repository elsewhere, with its simulations, still finds it): as it is when
    it names no file, or one on another drive."""
    urdf = truth["robot"]["urdf"]
    if not Path(urdf).is_file():
        return truth
    try:
        relative = os.path.relpath(Path(urdf).resolve(), directory.resolve())
    except ValueError:  # Windows: another drive
        return truth
    return {**truth, "robot": {**truth["robot"], "urdf": Path(relative).as_posix()}}


def _listed(values: NDArray[np.float64] | None) -> list[float] | None:
    return None if values is None else [float(v) for v in values]


SAGS = ("lumped", "nonlinear")
"""The gravity sags of :func:`simulate`: ``"lumped"``, dq_i = c_i tau_i (what the compliance
model fits); ``"nonlinear"``, dq_i = c_i tau_i |tau_i| / (1 Nm), a joint whose stiffness
falls as it is loaded, which no compliance c_i holds exactly."""


@dataclass(frozen=True)
class TruthFile:
    """truth.json of ``ta40-calib simulate``, read back (:func:`read_truth`): the true arm."""

    path: str
    urdf: Path
    """The simulated arm's URDF (a relative path not found as written: beside truth.json)."""
    tool_frame: str
    true_errors: Mapping[str, float]
    """Every geometric error by name (mm, rad), as :meth:`SimulatedExperiment.truth` wrote them."""
    instrument: Registration
    """True instrument <- base."""
    compliance_rad_per_nm: NDArray[np.float64] | None
    harmonics_rad: NDArray[np.float64] | None
    sag: str = "lumped"
    """How the true arm sags (:data:`SAGS`)."""
    harmonic_orders: tuple[int, ...] = (1, 2)
    """The orders of its transmission harmonics."""

    def errors_of(self, names: Sequence[str]) -> NDArray[np.float64]:
        """The true errors in the layout ``names`` (an error model's); refused if one is missing."""
        try:
            return np.array([float(self.true_errors[name]) for name in names])
        except (ValueError, KeyError, TypeError) as err:
            raise not_a_truth(self.path, err) from err


def read_truth(path: str) -> TruthFile:
    """truth.json at ``path`` (:meth:`SimulatedExperiment.write`), refused in one line if it is not one."""
    try:
        truth = json.loads(open(path, encoding="utf-8").read())
        robot_info = truth["robot"]
        urdf = Path(robot_info["urdf"])
        beside = Path(path).parent / urdf  # relative to truth.json's directory, as simulate writes it
        if not urdf.is_absolute() and (beside.exists() or not urdf.exists()):  # else an older truth.json
            urdf = beside
        instrument = Registration(np.array(truth["instrument_rotation"], float).reshape(3, 3),
                                  np.array(truth["instrument_translation_mm"], float).reshape(3))
        terms = truth.get("joint_terms") or {}  # older truth.json: a rigid arm
        compliance, harmonics = (None if terms.get(key) is None else np.array(terms[key], float)
                                 for key in ("compliance_rad_per_nm", "harmonics_rad"))
        sag = str(terms.get("sag", "lumped"))
        orders = tuple(int(k) for k in terms.get("harmonic_orders", (1, 2)))
        if sag not in SAGS:
            raise ValueError(f"joint_terms.sag {sag!r} is not one of {', '.join(SAGS)}")
        return TruthFile(path, urdf, robot_info["tool_frame"], truth["true_errors"], instrument, compliance,
                         harmonics, sag, orders)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise not_a_truth(path, err) from err


def not_a_truth(path: str, err: Exception) -> CalibrationError:
    """The refusal of a file at ``path`` that is not a truth.json (``err``: why)."""
    return CalibrationError(f"{path}: not a truth.json of ta40-calib simulate "
                            f"({err.__class__.__name__}: {err})")


def joint_deflections(em: ErrorModel, q_rad: NDArray[np.float64],
                      compliance: ArrayLike, sag: str = "lumped") -> NDArray[np.float64]:
    """dq = c * tau(q) (rad), tau the gravity torques of unit masses at the chain's link
    origins; ``sag="nonlinear"``: dq = c * tau * |tau| / (1 Nm) (:data:`SAGS`)."""
    model = lumped_mass_model(em.robot, em.chain)
    full = np.tile(pin.neutral(model), (len(q_rad), 1))
    full[:, em.q_indices] = q_rad
    tau = gravity_torques(model, full)[:, [model.joints[j].idx_v for j in em.chain]]
    if sag == "nonlinear":
        tau = tau * np.abs(tau)
    return tau * np.asarray(compliance, float)


def scaled_compliance(em: ErrorModel, true_x: NDArray[np.float64], q_rad: NDArray[np.float64],
                      shape: NDArray[np.float64], deflection_mm: float,
                      sag: str = "lumped") -> NDArray[np.float64]:
    """Compliances (rad/Nm) proportional to ``shape`` that move the tool by ``deflection_mm``
    RMS over the poses ``q_rad``: scaled in two passes (deflection is nearly linear in c)."""
    rigid = em.positions_mm(true_x, q_rad)
    compliance = shape * 1e-6
    for _ in range(2):
        bent = em.positions_mm(true_x, q_rad + joint_deflections(em, q_rad, compliance, sag))
        moved_mm = rms(bent - rigid)
        compliance = compliance * (deflection_mm / moved_mm if moved_mm > 0 else 0.0)
    return compliance


def harmonic_basis(em: ErrorModel, q_rad: NDArray[np.float64], orders: tuple[int, ...] = (1, 2)
                   ) -> NDArray[np.float64]:
    """(N, n, m): sin(k q_i), cos(k q_i) of each revolute joint i and each order k of
    ``orders``, joint by joint; orders (1, 2) are :class:`JointHarmonics` (2)'s basis."""
    terms = [(i, k) for i, t in enumerate(em.joint_types) if t == "revolute" for k in orders]
    out = np.zeros((len(q_rad), em.n_joints, 2 * len(terms)))
    for m, (i, k) in enumerate(terms):
        out[:, i, 2 * m] = np.sin(k * q_rad[:, i])
        out[:, i, 2 * m + 1] = np.cos(k * q_rad[:, i])
    return out


def true_joint_angles(em: ErrorModel, q_rad: NDArray[np.float64], compliance_rad_per_nm: ArrayLike | None,
                      harmonics_rad: ArrayLike | None, sag: str = "lumped",
                      harmonic_orders: tuple[int, ...] = (1, 2)) -> NDArray[np.float64]:
    """The true arm's joint angles at commanded ``q_rad`` (N, n): bent under gravity by
    :func:`joint_deflections` (``sag``) and shifted by transmission harmonics of
    ``harmonic_orders`` (:func:`harmonic_basis`: sin q, cos q, sin 2q, cos 2q of each
    revolute joint by default, rad); None: no such error."""
    out = np.asarray(q_rad, float)
    if compliance_rad_per_nm is not None:
        out = out + joint_deflections(em, q_rad, compliance_rad_per_nm, sag)
    if harmonics_rad is not None:
        out = out + harmonic_basis(em, q_rad, harmonic_orders) @ np.asarray(harmonics_rad, float)
    return out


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


@dataclass(frozen=True)
class InstrumentExperiment:
    """A simulated experiment of an instrument with parameters of its own (reflectors, planes)."""

    calibration: MeasurementSet
    heldout: MeasurementSet
    heldout_true: np.ndarray
    """Noise-free readings of the held-out poses (N, rows), NaN where not seen."""
    true_x: np.ndarray
    instrument: Registration
    true_instrument: np.ndarray
    """The instrument's own parameters (reflector offsets, mm...), in its layout's order."""
    seed: int


def simulate_reflectors(
    em: ErrorModel,
    offsets_mm: ArrayLike,
    n_poses: int = 100,
    n_heldout: int = 100,
    noise: float | TrackerNoise = 0.05,
    seed: int = 0,
    visible: float = 0.9,
    translation_mm: float = 1.0,
    rotation_deg: float = 0.2,
    distance_m: tuple[float, float] = (2.0, 3.0),
) -> InstrumentExperiment:
    """Several reflectors at ``offsets_mm`` (k, 3) in the tool frame, followed by a tracker.

    The readings are computed here from the true arm's tool placements, p + R o_j, not by
    the measurement model. Each reflector is seen in a pose with probability ``visible``
    (at least one per pose); ``noise`` is a standard deviation per coordinate in mm, or a
    :class:`~identification.instruments.noise.TrackerNoise` (radial and angular).
    """
    offsets = np.asarray(offsets_mm, float).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    instrument = random_instrument(rng, distance_m)
    noise_rng = np.random.default_rng([seed, 3])

    def measure(n: int, source: str) -> tuple[MeasurementSet, np.ndarray]:
        q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
        tool = em.placements(true_x, q)
        exact = np.stack([instrument.apply(tool[:, :3, 3] + tool[:, :3, :3] @ o) for o in offsets], axis=1)
        if isinstance(noise, (int, float)):
            measured = exact + noise_rng.normal(0.0, float(noise), exact.shape)
        else:
            measured = np.stack([exact[:, j] + noise.sample(exact[:, j], noise_rng)
                                 for j in range(len(offsets))], axis=1)
        seen = noise_rng.uniform(size=(n, len(offsets))) < visible
        seen[np.arange(n), noise_rng.integers(0, len(offsets), n)] = True
        measured[~seen] = np.nan
        exact[~seen] = np.nan
        readings = measured.reshape(n, -1)
        data = MeasurementSet(q, readings, source, kind="reflectors")
        return data, exact.reshape(n, -1)

    calibration, _ = measure(n_poses, "<simulated reflectors>")
    heldout, heldout_true = measure(n_heldout, "<simulated reflectors held-out>")
    return InstrumentExperiment(calibration, heldout, heldout_true, true_x, instrument, offsets.ravel(), seed)


def look_at(eye_mm: np.ndarray, target_mm: np.ndarray) -> Registration:
    """Camera <- base of an OpenCV optical frame at ``eye_mm`` looking at ``target_mm`` (z
    forward, x right, y down; the base's z up in the image)."""
    z = (target_mm - eye_mm) / np.linalg.norm(target_mm - eye_mm)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
    rotation = np.array([x, np.cross(z, x), z])
    return Registration(rotation, -rotation @ eye_mm)


def simulate_camera(
    em: ErrorModel,
    offsets_mm: ArrayLike,
    intrinsics: CameraIntrinsics | None = None,
    n_poses: int = 100,
    n_heldout: int = 200,
    pixel_noise_px: float = 0.5,
    seed: int = 0,
    distance_m: float = 4.0,
    translation_mm: float = 1.0,
    rotation_deg: float = 0.2,
    second_azimuth_deg: float | None = None,
    deflection_mm: float = 0.0,
) -> InstrumentExperiment:
    """Targets at ``offsets_mm`` (k, 3) on the tool seen by a camera ``distance_m`` from the
    base, above it, looking at the middle of the reach: pixels with normal noise. A target
    behind the camera or outside the image is not seen (NaN); a pose that sees none is
    drawn again. ``heldout_true``: the held-out targets' noise-free pixels (N, 2k); the
    true targets in the camera frame are ``true_camera_points(...)`` of the experiment's
    arm (here, positions for the position checks are recomputed by the caller).
    ``second_azimuth_deg``: a second camera (same intrinsics), as far and as high, turned
    by that azimuth about the reach's middle; its pixels follow the first's and
    ``true_instrument`` ends with its pose in the first's frame (t_21 mm, rotation vector rad).
    ``deflection_mm``: the true arm bends under gravity (as :func:`simulate`'s), moving the tool
    by that much RMS over 300 random poses."""
    import pinocchio as pin

    from .instruments.camera import CameraIntrinsics, CameraMeasurement, in_view, project

    intrinsics = intrinsics or CameraIntrinsics.ideal()
    offsets = np.asarray(offsets_mm, float).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    reach = em.positions_mm(true_x, em.random_configurations(300, seed))
    centre = reach.mean(axis=0)
    azimuth = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(azimuth), np.sin(azimuth), 0.5]) / np.linalg.norm([1.0, 0.5])
    camera = look_at(centre + distance_m * 1e3 * direction, centre)
    cameras = [camera]
    true_instrument = offsets.ravel()
    if second_azimuth_deg is not None:
        a = azimuth + np.deg2rad(second_azimuth_deg)
        other = np.array([np.cos(a), np.sin(a), 0.5]) / np.linalg.norm([1.0, 0.5])
        cameras.append(look_at(centre + distance_m * 1e3 * other, centre))
        rotation_21 = cameras[1].rotation @ camera.rotation.T
        translation_21 = cameras[1].translation_mm - rotation_21 @ camera.translation_mm
        true_instrument = np.r_[true_instrument, translation_21, pin.log3(rotation_21)]
    noise_rng = np.random.default_rng([seed, 5])
    compliance = None
    if deflection_mm > 0:
        sag_rng = np.random.default_rng([seed, 6])
        compliance = scaled_compliance(em, true_x, em.random_configurations(300, seed + 7),
                                       sag_rng.uniform(0.5, 1.5, em.n_joints), deflection_mm)

    def measure(n: int, source: str) -> tuple[MeasurementSet, np.ndarray]:
        rows_q: list[np.ndarray] = []
        rows_px: list[np.ndarray] = []
        rows_true: list[np.ndarray] = []
        while len(rows_q) < n:
            q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
            tool = em.placements(true_x, true_joint_angles(em, q, compliance, None))
            targets = np.stack([tool[:, :3, 3] + tool[:, :3, :3] @ o for o in offsets], axis=1)
            points = np.concatenate([c.apply(targets.reshape(-1, 3)).reshape(targets.shape) for c in cameras],
                                    axis=1)
            pixels = project(points.reshape(-1, 3), intrinsics)[0].reshape(n, points.shape[1], 2)
            seen = in_view(points, pixels, intrinsics)
            noisy = pixels + noise_rng.normal(0.0, pixel_noise_px, pixels.shape)
            noisy[~seen], pixels[~seen] = np.nan, np.nan
            keep = seen.any(axis=1)
            rows_q += list(q[keep])
            rows_px += list(noisy[keep].reshape(-1, 2 * points.shape[1]))
            rows_true += list(pixels[keep].reshape(-1, 2 * points.shape[1]))
        q_all = np.array(rows_q[:n])
        data = MeasurementSet(q_all, np.array(rows_px[:n]), source, kind="camera",
                              columns=tuple(CameraMeasurement.columns(0, len(offsets), len(cameras))))
        return data, np.array(rows_true[:n])

    calibration, _ = measure(n_poses, "<simulated camera>")
    heldout, heldout_true = measure(n_heldout, "<simulated camera held-out>")
    return InstrumentExperiment(calibration, heldout, heldout_true, true_x, camera, true_instrument, seed)


@dataclass(frozen=True)
class EyeInHandCell:
    """A simulated camera on the tool looking at a board fixed in the cell (eye-in-hand): the true
    arm's errors, the hand-eye transform and the board's pose; pixels with normal noise at poses
    around ``q0`` that see enough of the board (:func:`eye_in_hand_cell`)."""

    model: EyeInHandMeasurement
    """The camera (its intrinsics) and the board (its points)."""
    x: NDArray[np.float64]
    """The true errors: every error but those the hand-eye transform absorbs (frame n's six,
    frame n-1's along and about the last axis), so that the tool point is determined."""
    hand_eye: NDArray[np.float64]
    """camera <- tool: (t mm, r rad)."""
    board: Registration
    """board <- base."""
    q0: NDArray[np.float64]

    def seen(self, em: ErrorModel, q_rad: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N, K): whether the camera sees each board point (in front of it, inside the image)."""
        from .instruments.camera import in_view

        pixels = self.model._linearize(em, self.x, self.hand_eye, q_rad, self.board)[0]
        in_camera = self.model.target_positions_mm(em, self.x, self.hand_eye, self.board, q_rad)
        return in_view(in_camera, pixels.reshape(len(q_rad), -1, 2), self.model.intrinsics)

    def configurations(self, em: ErrorModel, n: int, rng: np.random.Generator, spread_rad: float = 0.35,
                       min_seen: int = 12) -> NDArray[np.float64]:
        """``n`` poses uniform within ``spread_rad`` of q0 that see ``min_seen`` points or more."""
        out: list[NDArray[np.float64]] = []
        while len(out) < n:
            q = self.q0 + rng.uniform(-spread_rad, spread_rad, (200, len(self.q0)))
            out += list(q[self.seen(em, q).sum(axis=1) >= min_seen])
        return np.array(out[:n])

    def pixels(self, em: ErrorModel, q_rad: NDArray[np.float64], noise_px: float,
               rng: np.random.Generator) -> NDArray[np.float64]:
        """(N, 2K) the board points' pixels with normal noise, NaN where the camera does not see them."""
        pixels = self.model._linearize(em, self.x, self.hand_eye, q_rad, self.board)[0]
        noisy = pixels.reshape(len(q_rad), -1, 2)
        noisy = noisy + rng.normal(0.0, noise_px, noisy.shape)
        noisy[~self.seen(em, q_rad)] = np.nan
        return noisy.reshape(len(q_rad), -1)

    def tool_points_mm(self, em: ErrorModel, q_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 3) the true tool points in the board's frame, mm."""
        return self.board.apply(em.positions_mm(self.x, q_rad))


def eye_in_hand_cell(em: ErrorModel, intrinsics: CameraIntrinsics, points_mm: ArrayLike,
                     rng: np.random.Generator, distance_mm: float = 500.0) -> EyeInHandCell:
    """The TA-40's cell of ``tests/test_eye_in_hand.py``: errors of 1 mm and 0.2 deg (but those
    :attr:`EyeInHandCell.x` says), a camera 70 mm out on the flange, turned a little, and the board
    ``distance_mm`` in front of it at q0, facing it, its points' centre on the optical axis."""
    from .instruments.eye_in_hand import EyeInHandMeasurement

    n = em.n_joints
    x = random_errors(em, rng, 1.0, 0.2)
    x[6 * n:] = 0.0
    x[6 * (n - 1) + 2] = x[6 * (n - 1) + 5] = 0.0
    rotation = pin.exp3(np.array([0.02, -0.03, 0.05]))
    centre_in_tool = np.array([15.0, -10.0, 70.0])
    q0 = np.array([0.3, -0.6, 0.9, 0.2, 0.5, 0.1])
    tool0 = em.placements(x, q0[None])[0]
    camera_in_base = tool0[:3, :3] @ rotation.T
    model = EyeInHandMeasurement(intrinsics, points_mm)
    origin = tool0[:3, :3] @ centre_in_tool + tool0[:3, 3] + distance_mm * camera_in_base[:, 2]
    origin -= camera_in_base @ model.points_mm.mean(axis=0)
    return EyeInHandCell(model, x, np.r_[-rotation @ centre_in_tool, pin.log3(rotation)],
                         Registration(camera_in_base.T, -camera_in_base.T @ origin), q0)
def poses_on_arm(em: ErrorModel, x: NDArray[np.float64], q_rad: NDArray[np.float64], camera: Registration,
                 target_in_tool: Registration) -> list[Registration]:
    """Camera <- target at each configuration of ``q_rad`` (N, n), for a target fixed on the tool
    (``target_in_tool``: tool <- target) of the arm ``em`` with errors ``x``, seen by a camera fixed
    in the cell (``camera``: camera <- base, as :func:`look_at`)."""
    tools = em.placements(x, np.atleast_2d(q_rad))
    return [Registration(camera.rotation @ tool[:3, :3] @ target_in_tool.rotation,
                         camera.apply(tool[:3, :3] @ target_in_tool.translation_mm + tool[:3, 3]))
            for tool in tools]


@dataclass(frozen=True)
class BoardExperiment:
    """A board on the tool of a randomly perturbed arm, a camera fixed in the cell (eye-to-hand):
    what :func:`simulate_board` draws; the images are rendered from it
    (:mod:`identification.images.simulated`)."""

    q_calibration: NDArray[np.float64]
    q_heldout: NDArray[np.float64]
    true_x: NDArray[np.float64]
    camera: Registration
    """True camera <- base (the instrument)."""
    board_in_tool: Registration
    """True tool <- board: p_tool = R p_board + t (mm)."""
    seed: int

    def board_poses(self, em: ErrorModel, q_rad: NDArray[np.float64]) -> list[Registration]:
        """Camera <- board at each configuration of ``q_rad`` (N, n), on the true arm."""
        return poses_on_arm(em, self.true_x, q_rad, self.camera, self.board_in_tool)

    def points_in_camera_mm(self, em: ErrorModel, q_rad: NDArray[np.float64],
                            points_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, K, 3) the board's points ``points_mm`` (board frame) in the camera frame, true arm."""
        return np.array([pose.apply(points_mm) for pose in self.board_poses(em, q_rad)])

    def truth(self, robot: Robot, points_mm: NDArray[np.float64]) -> dict:
        """truth.json of an image set: :meth:`SimulatedExperiment.truth`'s keys (the instrument
        is the camera; no position noise: ``noise_mm`` null; ``heldout_true_mm`` the held-out
        flange positions in the camera frame), the board's pose on the tool and
        ``heldout_true_targets_mm``, the held-out board points in the camera frame (N, K, 3):
        what a board calibration predicts (``target_positions_mm``)."""
        em = ErrorModel(robot)
        flange = self.camera.apply(em.positions_mm(self.true_x, self.q_heldout))
        content = truth_content(robot, self.seed, None, self.true_x, self.camera,
                                {"compliance_rad_per_nm": None, "harmonics_rad": None}, flange)
        content["board_in_tool"] = {"rotation": self.board_in_tool.rotation.tolist(),
                                    "translation_mm": self.board_in_tool.translation_mm.tolist()}
        content["heldout_true_targets_mm"] = self.points_in_camera_mm(em, self.q_heldout, points_mm).tolist()
        return content


def _well_conditioned(em: ErrorModel, true_x: NDArray[np.float64], rng: np.random.Generator,
                      candidates: int = 20) -> NDArray[np.float64]:
    """Of ``candidates`` configurations drawn within the middle half of each joint's range, the
    one whose flange pose moves most evenly with the joints (the largest smallest singular value
    of d (position mm, rotation rad x 1000 mm) / d q, by central differences): no singularity."""
    low = 0.75 * em.lower_rad + 0.25 * em.upper_rad
    high = 0.25 * em.lower_rad + 0.75 * em.upper_rad
    q = rng.uniform(low, high, size=(candidates, em.n_joints))
    step = 1e-5

    def pose(qs: NDArray[np.float64]) -> NDArray[np.float64]:
        placements = em.placements(true_x, qs)
        turn = np.array([pin.log3(m[:3, :3]) for m in placements])
        return np.hstack([placements[:, :3, 3], 1e3 * turn])

    jac = np.stack([(pose(q + step * e) - pose(q - step * e)) / (2 * step) for e in np.eye(em.n_joints)],
                   axis=2)
    return q[int(np.argmax(np.linalg.svd(jac, compute_uv=False)[:, -1]))]


def simulate_board(
    em: ErrorModel,
    points_mm: ArrayLike,
    n_poses: int = 30,
    n_heldout: int = 20,
    seed: int = 0,
    distance_mm: float = 1200.0,
    spread_rad: float = 0.25,
    lift_mm: float = 80.0,
    translation_mm: float = 1.0,
    rotation_deg: float = 0.2,
    intrinsics: CameraIntrinsics | None = None,
) -> BoardExperiment:
    """A board (its points ``points_mm`` in its own frame) ``lift_mm`` out along the flange's z
    of a true arm with random errors (``translation_mm``, ``rotation_deg``; frame n's included:
    the board pose absorbs them), seen by a camera ``distance_mm`` from the flange.

    The arm stands about a well-conditioned configuration q0 (:func:`_well_conditioned`);
    the camera looks at the flange at q0 from outside the arm (away from the base's z axis,
    raised at 40 degrees) and the board faces it there; each pose is q0 plus uniform
    +-``spread_rad`` on every joint (clipped to the limits), so the board turns and moves in
    the view and some poses see it partly. A pose is kept when the board's centre is in the
    middle 70% of the image of ``intrinsics`` and the board faces the camera within 60 degrees
    (:func:`_board_in_view`)."""
    points = np.asarray(points_mm, float).reshape(-1, 3)
    rng = np.random.default_rng([seed, 8])
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    q0 = _well_conditioned(em, true_x, rng)
    flange0 = em.placements(true_x, q0[None])[0]
    outward = np.r_[flange0[:2, 3], 0.0]
    outward = outward / np.linalg.norm(outward) if np.linalg.norm(outward) > 1.0 else np.r_[1.0, 0.0, 0.0]
    direction = np.cos(np.radians(40.0)) * outward + np.r_[0.0, 0.0, np.sin(np.radians(40.0))]
    camera = look_at(flange0[:3, 3] + distance_mm * direction, flange0[:3, 3])
    rotation_tb = flange0[:3, :3].T @ camera.rotation.T  # the board's z along the camera's at q0
    board = Registration(rotation_tb, np.array([0.0, 0.0, lift_mm]) - rotation_tb @ points.mean(axis=0))

    none = np.zeros((0, em.n_joints))
    experiment = BoardExperiment(none, none, true_x, camera, board, seed)

    def poses(n: int) -> NDArray[np.float64]:
        kept: list[NDArray[np.float64]] = []
        for _ in range(100):
            q = np.clip(q0 + rng.uniform(-spread_rad, spread_rad, (n, em.n_joints)),
                        em.lower_rad, em.upper_rad)
            kept += list(q[_board_in_view(experiment, em, q, points, intrinsics)])
            if len(kept) >= n:
                return np.array(kept[:n])
        raise ParameterError(f"the camera {distance_mm:g} mm from the flange hardly sees the board at "
                             f"+-{spread_rad:g} rad about q0: place it farther")

    return replace(experiment, q_calibration=poses(n_poses), q_heldout=poses(n_heldout))


def _board_in_view(experiment: BoardExperiment, em: ErrorModel, q_rad: NDArray[np.float64],
                   points_mm: NDArray[np.float64], intrinsics: CameraIntrinsics | None) -> NDArray[np.bool_]:
    """(N,) whether the board's centre is in the middle 70% of the image (any point in front of
    the camera without ``intrinsics``) and it faces the camera within 60 degrees: a pose an
    operator would keep."""
    from .instruments.camera import project

    centre = experiment.points_in_camera_mm(em, q_rad, points_mm.mean(axis=0)[None])[:, 0]
    normals = np.array([pose.rotation[:, 2] for pose in experiment.board_poses(em, q_rad)])
    facing = np.sum(normals * centre, axis=1) / np.linalg.norm(centre, axis=1) > 0.5  # z into the board
    if intrinsics is None:
        return np.asarray(facing & (centre[:, 2] > 0))
    pixels = project(centre, intrinsics)[0]
    size = np.array([intrinsics.width, intrinsics.height])
    inside = np.all((pixels > 0.15 * size) & (pixels < 0.85 * size), axis=1)
    return np.asarray(facing & inside & (centre[:, 2] > 0))


PLANE_NORMALS = np.array([[1.0, 0.1, 0.3], [0.2, 1.0, -0.2], [-0.1, 0.3, 1.0], [1.0, -1.0, 0.5]])
"""Normals of the simulated planes (root frame; normalised): three nearly orthogonal, then a fourth."""


def simulate_planes(
    em: ErrorModel,
    n_planes: int = 3,
    touches_per_plane: int = 40,
    n_heldout: int = 200,
    noise_mm: float = 0.01,
    seed: int = 0,
    translation_mm: float = 1.0,
    rotation_deg: float = 0.2,
) -> InstrumentExperiment:
    """The tool point touching ``n_planes`` planes (normals :data:`PLANE_NORMALS`, each at the
    70th percentile of the true arm's reach along it: in the workspace, away from the base),
    ``touches_per_plane`` times each; a touch
    misses its plane by normal noise of ``noise_mm`` (the probe's). Readings: the plane ids.
    Held-out: the true arm's tool positions in its root frame at random poses (a point
    set, ``heldout_true`` (N, 3)). ``true_instrument``: each plane's normal and distance (k, 4).
    """
    if not 1 <= n_planes <= len(PLANE_NORMALS):
        raise ParameterError(f"simulate_planes places 1 to {len(PLANE_NORMALS)} planes, not {n_planes}")
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    normals = PLANE_NORMALS[:n_planes] / np.linalg.norm(PLANE_NORMALS[:n_planes], axis=1)[:, None]
    reach = em.positions_mm(true_x, em.random_configurations(500, seed))
    distances = np.quantile(reach @ normals.T, 0.7, axis=0)
    noise_rng = np.random.default_rng([seed, 4])
    q, ids = [], []
    for k, (normal, distance) in enumerate(zip(normals, distances)):
        found: list[np.ndarray] = []
        while len(found) < touches_per_plane:
            tries = distance + noise_rng.normal(0.0, noise_mm, 2 * touches_per_plane)
            start = rng.uniform(em.lower_rad, em.upper_rad, size=(len(tries), em.n_joints))
            poses = touch_planes(em, true_x, start, np.tile(normal, (len(tries), 1)), tries)
            found += list(poses[np.isfinite(poses).all(axis=1)])
        q += found[:touches_per_plane]
        ids += [k] * touches_per_plane
    q_cal = np.array(q)
    readings = np.array(ids, float)[:, None]
    calibration = MeasurementSet(q_cal, readings, "<simulated planes>", kind="planes")
    q_val = rng.uniform(em.lower_rad, em.upper_rad, size=(n_heldout, em.n_joints))
    true_val = em.positions_mm(true_x, q_val)
    heldout = MeasurementSet(q_val, true_val, "<simulated planes held-out>")
    return InstrumentExperiment(calibration, heldout, true_val, true_x,
                                Registration(np.eye(3), np.zeros(3)),
                                np.hstack([normals, distances[:, None]]), seed)


def circle_configurations(em: ErrorModel, q0_rad: NDArray[np.float64], steps: int = 9,
                          sweep_rad: float = 1.0) -> NDArray[np.float64]:
    """Circle point analysis poses: from ``q0_rad``, each joint in turn through ``steps``
    values over +-``sweep_rad`` (clipped to its limits), the others at ``q0_rad``."""
    rows = []
    for j in range(em.n_joints):
        for a in np.linspace(-sweep_rad, sweep_rad, steps):
            q = np.array(q0_rad, dtype=float)
            q[j] = np.clip(q[j] + a, em.lower_rad[j], em.upper_rad[j])
            rows.append(q)
    return np.array(rows)


@dataclass(frozen=True)
class _TrueArm:
    """The arm and instrument of :func:`simulate`: what a measurement at commanded q sees."""

    em: ErrorModel
    true_x: NDArray[np.float64]
    instrument: Registration
    compliance: NDArray[np.float64] | None
    harmonics: NDArray[np.float64] | None
    sag: str = "lumped"
    harmonic_orders: tuple[int, ...] = (1, 2)

    def joints(self, q_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        return true_joint_angles(self.em, q_rad, self.compliance, self.harmonics, self.sag,
                                 self.harmonic_orders)

    def measure(self, q_rad: NDArray[np.float64], rng: np.random.Generator, noise_mm: float,
                rotation_rng: np.random.Generator, rotation_noise_rad: float | None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
        """(exact, measured positions, quaternions xyzw or None) at commanded ``q_rad``:
        position noise from ``rng``, orientations (a right-multiplied exp3 of normal noise
        from ``rotation_rng``) when ``rotation_noise_rad`` is given."""
        q_true = self.joints(q_rad)
        exact = self.instrument.apply(self.em.positions_mm(self.true_x, q_true))
        measured = exact + rng.normal(0.0, noise_mm, exact.shape)
        if rotation_noise_rad is None:
            return exact, measured, None
        quats = []
        for tool in self.em.placements(self.true_x, q_true)[:, :3, :3]:
            turn = pin.exp3(rotation_rng.normal(0.0, rotation_noise_rad, 3))
            rotation = self.instrument.rotation @ tool @ turn
            quats.append(pin.Quaternion(rotation).coeffs())  # x, y, z, w
        return exact, measured, np.array(quats)


def _uniform_poses(em: ErrorModel, n: int, rng: np.random.Generator, twin_rng: np.random.Generator,
                   frozen: Mapping[int, tuple[float, float]]) -> NDArray[np.float64]:
    """``n`` poses uniform within the joint limits, each frozen joint j (where, width) spread
    uniformly over ``width`` about the fraction ``where`` of its range."""
    q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
    for j, (where, width) in frozen.items():
        centre = em.lower_rad[j] + where * (em.upper_rad[j] - em.lower_rad[j])
        q[:, j] = centre + twin_rng.uniform(-0.5 * width, 0.5 * width, n)
    return q


def _check_twins(measurement: str, sag: str, harmonic_orders: tuple[int, ...]) -> None:
    if measurement not in ("point", "position", "pose"):
        raise ParameterError(f"simulate measures a point or a pose, not {measurement!r}")
    if sag not in SAGS:
        raise ParameterError(f"the sag is one of {', '.join(SAGS)}, not {sag!r}")
    if not harmonic_orders or any(int(k) != k or k < 1 for k in harmonic_orders):
        raise ParameterError(f"harmonic orders are whole numbers from 1, got {harmonic_orders!r}")


def _simulated_circles(arm: _TrueArm, seed: int, circle_points: int, noise_mm: float) -> MeasurementSet:
    """Points of :func:`circle_configurations` from a random configuration, positions only."""
    em = arm.em
    circle_rng = np.random.default_rng([seed, 4])
    q_circ = circle_configurations(em, circle_rng.uniform(em.lower_rad, em.upper_rad), circle_points)
    exact_circ = arm.instrument.apply(em.positions_mm(arm.true_x, arm.joints(q_circ)))
    return MeasurementSet(q_circ, exact_circ + circle_rng.normal(0.0, noise_mm, exact_circ.shape),
                          "<simulated circles>")


def _tool_set(q_rad: NDArray[np.float64], positions_mm: NDArray[np.float64],
              orientations_xyzw: NDArray[np.float64] | None, source: str) -> MeasurementSet:
    """A point set, or a pose set when orientations are given."""
    if orientations_xyzw is None:
        return MeasurementSet(q_rad, positions_mm, source)
    return MeasurementSet.poses(q_rad, positions_mm, orientations_xyzw, source)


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
    circle_points: int = 0,
    sag: str = "lumped",
    harmonic_orders: tuple[int, ...] = (1, 2),
) -> SimulatedExperiment:
    """A calibration set and a held-out set from one random true arm and instrument.

    ``frozen_joints`` maps a chain joint index (0-based) to its spread in rad;
    ``deflection_mm`` is the RMS tool deflection of a gravity-compliant true arm, bent as
    ``sag`` says (:data:`SAGS`; ``"nonlinear"``: a twin the compliance model does not hold);
    ``harmonic_mrad`` the spread of its joints' transmission harmonics, of ``harmonic_orders``
    (``(3,)``: a third harmonic, an order that no candidate of ``auto`` has).
    ``measurement="pose"`` also measures the tool frame's orientation, with normal
    rotation noise of ``rotation_noise_deg`` per axis (a right-multiplied exp3 of it).
    ``circle_points`` > 0 also measures circles (:func:`circle_configurations`, that many
    points per joint, from a random configuration), positions only, with the same noise;
    the other sets are the same with or without them.
    """
    harmonic_orders = tuple(harmonic_orders)
    _check_twins(measurement, sag, harmonic_orders)
    rng = np.random.default_rng(seed)
    twin_rng = np.random.default_rng([seed, 1])
    true_x = random_errors(em, rng, translation_mm, rotation_deg)
    instrument = random_instrument(rng, distance_m)
    frozen = {j: (twin_rng.uniform(0.25, 0.75), width) for j, width in (frozen_joints or {}).items()}
    compliance = twin_rng.uniform(0.5, 1.5, em.n_joints) if deflection_mm > 0 else None
    n_harmonics = int(harmonic_basis(em, np.zeros((1, em.n_joints)), harmonic_orders).shape[2])
    harmonics = (np.random.default_rng([seed, 3]).normal(0.0, harmonic_mrad * 1e-3, n_harmonics)
                 if harmonic_mrad > 0 else None)
    q_cal = _uniform_poses(em, n_poses, rng, twin_rng, frozen)
    if compliance is not None:
        compliance = scaled_compliance(em, true_x, q_cal, compliance, deflection_mm, sag)
    arm = _TrueArm(em, true_x, instrument, compliance, harmonics, sag, harmonic_orders)
    rotation_rng = np.random.default_rng([seed, 2])
    rotation_noise_rad = np.radians(rotation_noise_deg) if measurement == "pose" else None
    _, measured_cal, quats_cal = arm.measure(q_cal, rng, noise_mm, rotation_rng, rotation_noise_rad)
    q_val = _uniform_poses(em, n_heldout, rng, twin_rng, frozen)
    exact_val, measured_val, quats_val = arm.measure(q_val, rng, noise_mm, rotation_rng, rotation_noise_rad)
    return SimulatedExperiment(
        calibration=_tool_set(q_cal, measured_cal, quats_cal, "<simulated calibration>"),
        heldout=_tool_set(q_val, measured_val, quats_val, "<simulated held-out>"),
        heldout_true_mm=exact_val,
        true_x=true_x,
        instrument=instrument,
        noise_mm=noise_mm,
        seed=seed,
        compliance_rad_per_nm=compliance,
        harmonics_rad=harmonics,
        circles=_simulated_circles(arm, seed, circle_points, noise_mm) if circle_points > 0 else None,
        sag=sag,
        harmonic_orders=harmonic_orders,
    )


def grid_configurations(em: ErrorModel, levels: int = 6, margin: float = 0.2) -> NDArray[np.float64]:
    """levels^3 poses on a grid of joint values, as a cable-driven arm's data are taken: each
    joint at ``levels`` values evenly over its limits less ``margin`` of its range at each
    end; the first three joints on a full grid, joint k > 3 at level (sum of a subset of
    their levels) mod ``levels``, so that every joint takes every level equally often."""
    low = em.lower_rad + margin * (em.upper_rad - em.lower_rad)
    high = em.upper_rad - margin * (em.upper_rad - em.lower_rad)
    values = np.linspace(low, high, levels)  # (levels, n)
    grid = np.array(np.meshgrid(*[np.arange(levels)] * 3, indexing="ij")).reshape(3, -1).T
    subsets = [(0,), (1,), (2,), (0, 1), (1, 2), (0, 2), (0, 1, 2)]
    level = np.stack([grid[:, list(subsets[j % len(subsets)])].sum(axis=1) % levels
                      for j in range(em.n_joints)], axis=1)
    return values[level, np.arange(em.n_joints)]


def simulate_commanded(
    em: ErrorModel,
    q_rad: ArrayLike,
    n_heldout: int = 200,
    repeatability_mm: float = 2.0,
    tool_offset_mm: float = 3.0,
    harmonic_mrad: float = 3.0,
    compliance_rad_per_nm: float = 3e-5,
    noise_mm: float = 0.02,
    seed: int = 0,
    margin: float = 0.2,
) -> SimulatedExperiment:
    """A cable-driven arm measured at commanded joint angles ``q_rad`` (a grid, say): the
    data's joint values are not the arm's.

    The true arm: random errors (0.5 mm, 0.1 deg), its tool point ``tool_offset_mm`` off the
    last joint's axis (frame n's x), transmission harmonics (first and second, of each
    joint's own angle, ``harmonic_mrad`` standard deviation), a little joint compliance
    (gravity torques of lumped unit masses, ``compliance_rad_per_nm`` x uniform [0.5, 1.5]).
    At each pose it stands at the commanded angles plus normal joint noise, the same
    in rad for every joint and scaled so that the tool point moves by ``repeatability_mm``
    RMS; the tracker adds ``noise_mm`` per coordinate. Held-out: ``n_heldout`` random poses
    within the grid's range (``margin`` of each joint's range left out at each end),
    measured the same way; ``heldout_true_mm``: their positions at the commanded angles,
    without the joint noise."""
    q = np.asarray(q_rad, float)
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng, 0.5, 0.1)
    true_x[em.names.index(f"frame{em.n_joints}.trans_x")] += tool_offset_mm
    instrument = random_instrument(rng)
    compliance = np.random.default_rng([seed, 1]).uniform(0.5, 1.5, em.n_joints) * compliance_rad_per_nm
    harmonic_terms = JointHarmonics(2).bind(em)
    n_harmonics = len(harmonic_terms.parameters)
    harmonics = np.random.default_rng([seed, 3]).normal(0.0, harmonic_mrad * 1e-3, n_harmonics)
    joint_rng, noise_rng = np.random.default_rng([seed, 6]), np.random.default_rng([seed, 7])

    def true_joints(commanded: NDArray[np.float64]) -> NDArray[np.float64]:
        return (commanded + joint_deflections(em, commanded, compliance)
                + harmonic_terms.basis(commanded) @ harmonics)

    unit = joint_rng.normal(size=q.shape) * 1e-3  # 1 mrad per joint: the scale of the noise
    spread_mm = rms(em.positions_mm(true_x, true_joints(q) + unit) - em.positions_mm(true_x, true_joints(q)))
    sigma_rad = 1e-3 * repeatability_mm / spread_mm

    def measure(commanded: NDArray[np.float64], source: str) -> tuple[MeasurementSet, NDArray[np.float64]]:
        jittered = true_joints(commanded) + joint_rng.normal(0.0, sigma_rad, commanded.shape)
        exact = instrument.apply(em.positions_mm(true_x, jittered))
        measured = exact + noise_rng.normal(0.0, noise_mm, exact.shape)
        return (MeasurementSet(commanded, measured, source),
                instrument.apply(em.positions_mm(true_x, true_joints(commanded))))

    low = em.lower_rad + margin * (em.upper_rad - em.lower_rad)
    high = em.upper_rad - margin * (em.upper_rad - em.lower_rad)
    calibration, _ = measure(q, "<simulated commanded arm>")
    heldout, heldout_true = measure(rng.uniform(low, high, size=(n_heldout, em.n_joints)),
                                    "<simulated commanded arm held-out>")
    return SimulatedExperiment(calibration, heldout, heldout_true, true_x, instrument, noise_mm, seed,
                               compliance_rad_per_nm=compliance, harmonics_rad=harmonics)


def simulate_wrench_compliant(robot: Robot, truth_entries: Mapping[str, float], payload: Payload,
                              seed: int = 1) -> tuple[MeasurementSet, MeasurementSet, NDArray[np.float64]]:
    """(calibration, held-out, held-out truth mm) of an arm whose frames turn and shift
    linearly in the wrench they carry (Meggiolaro's generalized compliance, lumped masses,
    ``payload`` on the tool): random geometric errors (seed ``seed``), the compliance entries
    ``truth_entries`` (names of that model, e.g. ``frame1.rot_x_per_mx``), a per-row payload
    of 0-10 kg, 250 calibration and 300 held-out poses at 0.03 mm noise per coordinate."""
    from .terms.generalized import GeneralizedCompliance
    from .terms.nongeometric import NonGeometricModel

    truth = NonGeometricModel(robot, (GeneralizedCompliance("lumped", None, payload),))
    x = np.r_[random_errors(ErrorModel(robot), np.random.default_rng(seed)),
              np.zeros(truth.n_parameters - truth.n_geometric)]
    for name, value in truth_entries.items():
        x[truth.layout.index(name)] = value
    instrument = simulate(ErrorModel(robot), n_poses=3, n_heldout=1, seed=0).instrument

    def measured(n: int, s: int) -> tuple[MeasurementSet, NDArray[np.float64]]:
        q = ErrorModel(robot).random_configurations(n, seed=s)
        mass = np.random.default_rng(s + 7).uniform(0.0, 10.0, n)
        exact = instrument.apply(truth.positions_mm(x, q, mass))
        noisy = exact + np.random.default_rng(s + 100).normal(0.0, 0.03, exact.shape)
        return MeasurementSet(q, noisy, payload_kg=mass), exact

    (calibration, _), (heldout, heldout_true) = measured(250, 1), measured(300, 2)
    return calibration, heldout, heldout_true
