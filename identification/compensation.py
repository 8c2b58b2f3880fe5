"""Compensated joint commands: joint angles that put the calibrated arm's tool on a target.

A target is a point (x, y, z) in mm in the instrument's frame, where the calibration
measured. The commands come from inverse kinematics on a *predictor*, a callable
``q_rad -> (position_mm (3,), jacobian (3, n) mm/rad)``, so any model that predicts
positions serves: :class:`PinocchioPredictor` on the calibrated URDF (geometric errors,
rooted at the instrument frame), :class:`ModelPredictor` on a complete calibrated model
(``model.json``: geometric errors and non-geometric joint terms), or the registered nominal
arm for the uncompensated commands a controller would send.

Method, per target (:func:`compensate`):

1. Starts: a grid of configurations inside the joint limits (3 values per joint, at 1/4,
   1/2 and 3/4 of each range), ordered by how close the nominal tool is to the target.
2. Nominal inverse kinematics: damped Newton steps (Levenberg-Marquardt, minimum-norm
   for a redundant arm) clipped to the joint limits, scipy's bounded trust-region least
   squares (``trf``) where they stall on a limit, on the registered nominal arm, from the
   nearest starts until one reaches the target.
3. Calibrated: the same solver on the calibrated predictor, started from the nominal
   solution (a few iterations: the two arms differ by millimetres), then from the other
   starts if that fails.

A target is reachable when the residual ``|predicted - target|`` falls below
:data:`TOLERANCE_MM` within the joint limits. An unreachable target is never silently
wrong: it is flagged (``reachable`` False), with the closest configuration found and its
residual. Position targets leave the arm's redundant freedoms (orientation) to the
solver's start: the compensated command is the one nearest the nominal solution.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, InputShapeError
from ta40_pin.robot import Robot

from .error_model import ErrorModel
from .estimation import Registration

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["TOLERANCE_MM", "Predictor", "PinocchioPredictor", "ModelPredictor", "Compensation", "compensate",
           "grid_starts", "reachable", "record_predictor", "require_tool_point"]

Array = NDArray[np.float64]

Predictor = Callable[[Array], tuple[Array, Array]]
"""q_rad (n,) -> (tool position (3,) mm, d position / d q (3, n) mm per rad)."""

TOLERANCE_MM = 1e-6
"""A target is reached when the predicted tool is this close to it."""


class PinocchioPredictor:
    """The tool position of a URDF arm and its joint Jacobian, by Pinocchio, in mm.

    ``registration`` (instrument <- root) maps the arm's root frame to the instrument's:
    the nominal arm needs it, the calibrated URDF is already rooted at the instrument.
    """

    def __init__(self, robot: Robot, registration: Registration | None = None):
        self.robot = robot
        em = ErrorModel(robot)
        self.n_joints = em.n_joints
        self.lower_rad, self.upper_rad = em.lower_rad, em.upper_rad
        self._q_index, self._v_index = em.q_indices, np.array([robot.model.joints[j].idx_v for j in em.chain])
        self._data = robot.model.createData()
        self._tool = robot.tool_frame_id
        self._registration = registration or Registration(np.eye(3), np.zeros(3))

    def __call__(self, q_rad: Array) -> tuple[Array, Array]:
        model = self.robot.model
        full = pin.neutral(model)
        full[self._q_index] = q_rad
        jac = pin.computeFrameJacobian(model, self._data, full, self._tool,
                                       pin.LOCAL_WORLD_ALIGNED)[:3, self._v_index] * 1e3
        position = self._data.oMf[self._tool].translation * 1e3
        rotation = self._registration.rotation
        return rotation @ position + self._registration.translation_mm, rotation @ jac


class ModelPredictor:
    """A complete calibrated model as a predictor: any object with ``positions_mm(q_rad (N, n),
    payload_kg=None) -> (N, 3)`` mm in the instrument frame (``identification.model.
    CalibratedModel``: geometric errors and joint terms such as gravity compliance and
    transmission harmonics). The Jacobian is by central differences of ``step_rad``, from one
    call of 2n + 1 configurations; the residual, and so the compensation, is the model's own."""

    def __init__(self, model: object, n_joints: int, payload_kg: float | None = None,
                 step_rad: float = 1e-6):
        self.model, self.n_joints, self.payload_kg, self.step_rad = model, n_joints, payload_kg, step_rad

    def __call__(self, q_rad: Array) -> tuple[Array, Array]:
        q = np.asarray(q_rad, float)
        h = self.step_rad * np.eye(self.n_joints)
        configurations = np.vstack([q[None], q + h, q - h])
        payload = None if self.payload_kg is None else np.full(len(configurations), self.payload_kg)
        p = np.asarray(self.model.positions_mm(configurations, payload))  # type: ignore[attr-defined]
        n = self.n_joints
        return p[0], (p[1: n + 1] - p[n + 1:]).T / (2.0 * self.step_rad)


def record_predictor(record: CalibrationRecord, payload_kg: float | None = None) -> Predictor:
    """The complete calibrated arm of a record, in the instrument frame: model.json's model
    when it has joint terms or a residual GP (a :class:`ModelPredictor`; ``payload_kg`` None:
    the model's own), else calibrated.urdf, which then holds every error (exact Jacobian)."""
    from .model import record_model

    require_tool_point(record)
    model = record_model(record)
    if model is None or not model.beyond_geometry:
        return PinocchioPredictor(record.calibrated_robot())
    return ModelPredictor(model, model.n_joints, payload_kg)


def require_tool_point(record: CalibrationRecord) -> None:
    """Refuse a calibration whose data do not determine its tool point: reflectors or camera
    targets, whose estimated offsets take up the tool frame's errors."""
    kind = record.measurement.kind
    if kind in ("reflectors", "camera"):
        seen = "reflectors" if kind == "reflectors" else "camera targets"
        raise CalibrationError(
            f"{record.source}: a calibration from {kind} readings determines where its {seen} are "
            "(ta40-calib predict), not the tool point, whose errors are in their offsets: a tool-point "
            "target (compensate, ISO 9283) needs a point, pose or planes calibration")


def grid_starts(lower_rad: Array, upper_rad: Array, per_joint: int = 3) -> Array:
    """Configurations on a grid inside the limits: ``per_joint`` values per joint, at
    (k + 1) / (per_joint + 1) of each range. (per_joint^n, n)."""
    fractions = (np.arange(per_joint) + 1.0) / (per_joint + 1.0)
    values = [lo + fractions * (up - lo) for lo, up in zip(lower_rad, upper_rad)]
    return np.array(list(itertools.product(*values)))


@dataclass(frozen=True)
class Compensation:
    """Joint commands for targets, in the targets' order."""

    q_rad: Array
    """(N, n) compensated commands: on the calibrated model they reach the targets."""
    residual_mm: Array
    """(N,) distance from the calibrated prediction at ``q_rad`` to the target."""
    reachable: NDArray[np.bool_]
    """(N,) residual below :data:`TOLERANCE_MM` within the joint limits."""
    nominal_q_rad: Array
    """(N, n) uncompensated commands: inverse kinematics of the registered nominal arm
    (NaN where the nominal arm cannot reach the target)."""


def _solve(predictor: Predictor, target_mm: Array, start: Array, lower: Array,
           upper: Array, max_evaluations: int = 200) -> tuple[Array, float]:
    """Damped Newton (Levenberg-Marquardt in the minimum-norm form J^T (J J^T + l I)^-1 r,
    for an arm with more joints than 3) kept inside the limits, from ``start``; where that
    stalls (a solution on a limit), scipy's bounded trust-region least squares: (q, residual mm)."""
    q = np.clip(start, lower + 1e-9 * (upper - lower), upper - 1e-9 * (upper - lower))
    position, jac = predictor(q)
    r = position - target_mm
    error = float(np.linalg.norm(r))
    damping = 1e-9 * float(np.sum(jac**2))
    evaluations = 1
    while error > 1e-3 * TOLERANCE_MM and evaluations < max_evaluations and damping < 1e12:
        step = -jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(len(r)), r)
        trial = np.clip(q + step, lower, upper)
        trial_position, trial_jac = predictor(trial)
        evaluations += 1
        trial_r = trial_position - target_mm
        trial_error = float(np.linalg.norm(trial_r))
        if trial_error < error:
            q, r, jac, error, damping = trial, trial_r, trial_jac, trial_error, damping / 3.0
        else:
            damping = max(damping, 1e-12) * 4.0
    at_limit = np.any((q <= lower + 1e-9 * (upper - lower)) | (q >= upper - 1e-9 * (upper - lower)))
    if error < TOLERANCE_MM or not at_limit:
        return q, error
    from scipy.optimize import least_squares

    fit = least_squares(lambda v: predictor(v)[0] - target_mm, q, jac=lambda v: predictor(v)[1],
                        bounds=(lower, upper), method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        max_nfev=max_evaluations)
    refined = float(np.linalg.norm(predictor(fit.x)[0] - target_mm))
    return (fit.x, refined) if refined < error else (q, error)


def _reach(predictor: Predictor, target_mm: Array, starts: Array, lower: Array, upper: Array,
           tries: int, max_evaluations: int = 200) -> tuple[Array, float]:
    """The first of ``starts[:tries]`` whose solution reaches the target, else the closest."""
    best_q, best = starts[0], np.inf
    for start in starts[:tries]:
        q, residual = _solve(predictor, target_mm, start, lower, upper, max_evaluations)
        if residual < best:
            best_q, best = q, residual
        if residual < TOLERANCE_MM:
            break
    return best_q, best


def compensate(calibrated: Predictor, nominal: Predictor, targets_mm: Array, lower_rad: Array,
               upper_rad: Array, starts: Array | None = None, tries: int = 8) -> Compensation:
    """Commands reaching ``targets_mm`` (N, 3, instrument frame) on ``calibrated``,
    started from the inverse kinematics of ``nominal`` (module docstring). ``starts``
    default to :func:`grid_starts`; ``tries`` of them, the nearest, are tried per target."""
    targets = np.asarray(targets_mm, float)
    if targets.ndim != 2 or targets.shape[1] != 3:
        raise InputShapeError("targets", "(N, 3)", targets.shape)
    lower, upper = np.asarray(lower_rad, float), np.asarray(upper_rad, float)
    grid = grid_starts(lower, upper) if starts is None else np.asarray(starts, float)
    grid_positions = np.array([nominal(q)[0] for q in grid])
    n = len(lower)
    q_out, residuals = np.empty((len(targets), n)), np.empty(len(targets))
    q_nominal = np.full((len(targets), n), np.nan)
    for i, target in enumerate(targets):
        order = grid[np.argsort(np.linalg.norm(grid_positions - target, axis=1))]
        q_nom, nominal_residual = _reach(nominal, target, order, lower, upper, tries)
        if nominal_residual < TOLERANCE_MM:
            q_nominal[i] = q_nom
        q_out[i], residuals[i] = _reach(calibrated, target, np.vstack([q_nom[None], order]), lower, upper,
                                        tries + 1)
    return Compensation(q_out, residuals, residuals < TOLERANCE_MM, q_nominal)


def reachable(predictor: Predictor, targets_mm: Array, lower_rad: Array, upper_rad: Array,
              starts: Array | None = None, tries: int = 4, all_or_none: bool = False) -> NDArray[np.bool_]:
    """Whether inverse kinematics on ``predictor`` reaches each target within the limits
    (the first stage of :func:`compensate` alone, with a smaller budget per start).
    ``all_or_none``: stop at the first target out of reach (the rest are then False)."""
    lower, upper = np.asarray(lower_rad, float), np.asarray(upper_rad, float)
    grid = grid_starts(lower, upper) if starts is None else np.asarray(starts, float)
    grid_positions = np.array([predictor(q)[0] for q in grid])
    out = np.zeros(len(targets_mm), bool)
    for i, target in enumerate(np.asarray(targets_mm, float)):
        order = grid[np.argsort(np.linalg.norm(grid_positions - target, axis=1))]
        out[i] = _reach(predictor, target, order, lower, upper, tries, max_evaluations=50)[1] < TOLERANCE_MM
        if all_or_none and not out[i]:
            break
    return out
