"""Compensated joint commands: joint angles that put the calibrated arm's tool on a target.

A target is a point (x, y, z) in mm in the instrument's frame, where the calibration
measured. The commands come from inverse kinematics on a *predictor*, a callable
``q_rad -> (position_mm (3,), jacobian (3, n) mm/rad)``, so any model that predicts
positions serves: :class:`PinocchioPredictor` on the calibrated URDF (geometric errors,
rooted at the instrument frame), :class:`ModelPredictor` on a complete calibrated model
(``model.json``: geometric errors and non-geometric joint terms), or the registered nominal
arm for the uncompensated commands a controller would send.

Method (:func:`compensate`):

1. Starts: a table of the nominal arm's tool positions at a dense quasi-random (R_n)
   sample of the joint space inside the limits (:func:`joint_space_starts`, 4096
   configurations, every inverse-kinematics branch among them), computed once per call;
   for each target, the ``tries`` table entries whose tool is nearest the target (every
   distance computed), nearest first.
2. Nominal inverse kinematics: damped Newton steps (Levenberg-Marquardt, minimum-norm
   for a redundant arm) clipped to the joint limits, on the registered nominal arm, from
   the nearest starts until one reaches the target; when none does, scipy's bounded
   trust-region least squares (``trf``) from the closest, should it stall on a limit.
3. Calibrated: the same solver on the calibrated predictor, started from the nominal
   solution (a few iterations: the two arms differ by millimetres), then from the other
   starts if that fails. A complete model with joint terms (:class:`ModelPredictor`)
   is solved first on its geometric part (calibrated.urdf: an exact Jacobian), then
   refined on the complete model for every target at once (:func:`refine`): Newton steps
   with the geometric Jacobian, one batched call of the model per step; a target the
   refinement leaves short is solved on the complete model alone (finite differences).

A target is reachable when the residual ``|predicted - target|`` falls below
:data:`TOLERANCE_MM` within the joint limits. An unreachable target is never silently
wrong: it is flagged (``reachable`` False), with the closest configuration found and its
residual. Position targets leave the arm's redundant freedoms (orientation) to the
solver's start: the compensated command starts from the nominal solution and moves by
minimum-norm steps, so it stays on that solution's branch and redundancy, near it (tens
of mrad: the arms differ by millimetres).
"""

from __future__ import annotations

import functools
import itertools
import logging
import multiprocessing
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, InputShapeError
from ta40_pin.robot import Robot

from .estimation import Registration
from .kinematic_errors import ErrorModel

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["TOLERANCE_MM", "Predictor", "PinocchioPredictor", "ModelPredictor", "Compensation", "compensate",
           "grid_starts", "joint_space_starts", "StartTable", "STARTS", "refine", "reachable",
           "record_predictor", "require_tool_point", "PARALLEL_FROM"]

Array = NDArray[np.float64]

_log = logging.getLogger(__name__)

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

    def positions_mm(self, q_rad: Array) -> Array:
        """Tool positions (N, 3) mm, instrument frame, at ``q_rad`` (N, n): no Jacobian."""
        model, full = self.robot.model, pin.neutral(self.robot.model)
        out = np.empty((len(q_rad), 3))
        for i, q in enumerate(np.asarray(q_rad, float)):
            full[self._q_index] = q
            pin.forwardKinematics(model, self._data, full)
            out[i] = pin.updateFramePlacement(model, self._data, self._tool).translation
        return np.asarray(1e3 * out @ self._registration.rotation.T + self._registration.translation_mm)


class ModelPredictor:
    """A complete calibrated model as a predictor: any object with ``positions_mm(q_rad (N, n),
    payload_kg=None) -> (N, 3)`` mm in the instrument frame (``identification.calibrated_model.
    CalibratedModel``: geometric errors and joint terms such as gravity compliance and
    transmission harmonics). The Jacobian is by central differences of ``step_rad``, from one
    call of 2n + 1 configurations; the residual, and so the compensation, is the model's own.
    ``geometric``, the model's geometric part with an exact Jacobian (calibrated.urdf), lets
    :func:`compensate` solve there first and refine on the model for all targets at once."""

    def __init__(self, model: object, n_joints: int, payload_kg: float | None = None,
                 step_rad: float = 1e-6, geometric: PinocchioPredictor | None = None):
        self.model, self.n_joints, self.payload_kg, self.step_rad = model, n_joints, payload_kg, step_rad
        self.geometric = geometric

    def positions_mm(self, q_rad: Array) -> Array:
        """The model's tool positions (N, 3) mm at ``q_rad`` (N, n), in one call."""
        q = np.asarray(q_rad, float)
        payload = None if self.payload_kg is None else np.full(len(q), self.payload_kg)
        return np.asarray(self.model.positions_mm(q, payload))  # type: ignore[attr-defined]

    def __call__(self, q_rad: Array) -> tuple[Array, Array]:
        q = np.asarray(q_rad, float)
        h = self.step_rad * np.eye(self.n_joints)
        p = self.positions_mm(np.vstack([q[None], q + h, q - h]))
        n = self.n_joints
        return p[0], (p[1: n + 1] - p[n + 1:]).T / (2.0 * self.step_rad)


def record_predictor(record: CalibrationRecord, payload_kg: float | None = None) -> Predictor:
    """The complete calibrated arm of a record, in the instrument frame: model.json's model
    when it has joint terms or a residual GP (a :class:`ModelPredictor`; ``payload_kg`` None:
    the model's own), else calibrated.urdf, which then holds every error (exact Jacobian)."""
    from .calibrated_model import record_model

    require_tool_point(record)
    model = record_model(record)
    geometric = PinocchioPredictor(record.calibrated_robot())
    if model is None or not model.beyond_geometry:
        return geometric
    return ModelPredictor(model, model.n_joints, payload_kg, geometric=geometric)


def require_tool_point(record: CalibrationRecord) -> None:
    """Refuse a calibration whose data do not determine its tool point: reflectors or camera
    targets, whose estimated offsets take up the tool frame's errors, or a camera on the tool,
    whose hand-eye transform takes them up."""
    kind = record.measurement.kind
    if kind in ("reflectors", "camera", "board", "board_intrinsics", "eye_in_hand"):
        seen = {"reflectors": "reflectors are", "eye_in_hand": "camera is on the flange"}.get(
            kind, "camera targets are")
        raised = "in the hand-eye transform" if kind == "eye_in_hand" else "in their offsets"
        raise CalibrationError(
            f"{record.source}: a calibration from {kind} readings determines where its {seen} "
            f"(ta40-calib predict), not the tool point, whose errors are {raised}: a tool-point "
            "target (compensate, ISO 9283) needs a point, pose or planes calibration")


def grid_starts(lower_rad: Array, upper_rad: Array, per_joint: int = 3) -> Array:
    """Configurations on a grid inside the limits: ``per_joint`` values per joint, at
    (k + 1) / (per_joint + 1) of each range. (per_joint^n, n)."""
    fractions = (np.arange(per_joint) + 1.0) / (per_joint + 1.0)
    values = [lo + fractions * (up - lo) for lo, up in zip(lower_rad, upper_rad)]
    return np.array(list(itertools.product(*values)))


STARTS = 4096
"""Configurations in the default start table (:func:`joint_space_starts`)."""


def joint_space_starts(lower_rad: Array, upper_rad: Array, count: int = STARTS) -> Array:
    """``count`` configurations (count, n) spread evenly over the joint space inside the
    limits: the quasi-random R_n sequence (Roberts 2018: x_k = frac(1/2 + k alpha),
    alpha_j = phi_n^-(j+1), phi_n the root > 1 of x^(n+1) = x + 1), deterministic."""
    lower, upper = np.asarray(lower_rad, float), np.asarray(upper_rad, float)
    n = len(lower)
    phi = 2.0
    for _ in range(64):  # fixed point of phi = (1 + phi)^(1 / (n + 1))
        phi = (1.0 + phi) ** (1.0 / (n + 1))
    alpha = phi ** -(np.arange(n) + 1.0)
    unit = np.mod(0.5 + np.arange(1, count + 1)[:, None] * alpha, 1.0)
    return np.asarray(lower + unit * (upper - lower))


class StartTable:
    """Starts and the tool positions of ``predictor`` there: :meth:`nearest` gives the starts
    whose tool is nearest a target (every distance computed: 4,096 starts take 0.05 ms a
    target, and no KD-tree means no scipy.spatial to import, 0.1-0.2 s)."""

    def __init__(self, predictor: Predictor, starts: Array):
        self.starts = np.asarray(starts, float)
        batch = getattr(predictor, "positions_mm", None)
        self._positions = np.asarray(batch(self.starts) if batch is not None
                                     else np.array([predictor(q)[0] for q in self.starts]), float)

    def nearest(self, target_mm: Array, count: int) -> Array:
        """The ``count`` starts (count, n) whose tool is nearest ``target_mm``, nearest first."""
        k = min(count, len(self.starts))
        squared = np.sum((self._positions - np.asarray(target_mm, float)) ** 2, axis=1)
        index = np.argpartition(squared, k - 1)[:k] if k < len(squared) else np.arange(len(squared))
        return self.starts[index[np.argsort(squared[index], kind="stable")]]


def start_table(predictor: Predictor, starts: Array | StartTable | None, lower: Array,
                upper: Array) -> StartTable:
    """``starts`` itself if it is a table (of ``predictor``: the caller's word), else the table
    of ``predictor`` at these starts (None: :func:`joint_space_starts` within the limits)."""
    if isinstance(starts, StartTable):
        return starts
    return StartTable(predictor, joint_space_starts(lower, upper) if starts is None else starts)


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
    for an arm with more joints than 3) kept inside the limits, from ``start``: (q, residual mm)."""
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
    return q, error


def _on_limit(predictor: Predictor, target_mm: Array, q: Array, error: float, lower: Array,
              upper: Array, max_evaluations: int) -> tuple[Array, float]:
    """Where damped Newton stalls with a joint on a limit (a solution there), scipy's bounded
    trust-region least squares from it: (q, residual mm), the better of the two."""
    at_limit = np.any((q <= lower + 1e-9 * (upper - lower)) | (q >= upper - 1e-9 * (upper - lower)))
    if not at_limit:
        return q, error
    from scipy.optimize import least_squares

    fit = least_squares(lambda v: predictor(v)[0] - target_mm, q, jac=lambda v: predictor(v)[1],
                        bounds=(lower, upper), method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        max_nfev=max_evaluations)
    refined = float(np.linalg.norm(predictor(fit.x)[0] - target_mm))
    return (fit.x, refined) if refined < error else (q, error)


def _reach(predictor: Predictor, target_mm: Array, starts: Array, lower: Array, upper: Array,
           tries: int, max_evaluations: int = 200) -> tuple[Array, float]:
    """The first of ``starts[:tries]`` whose damped Newton solution reaches the target; if
    none does, the closest, polished on the limits (:func:`_on_limit`)."""
    best_q, best = starts[0], np.inf
    for start in starts[:tries]:
        q, residual = _solve(predictor, target_mm, start, lower, upper, max_evaluations)
        if residual < TOLERANCE_MM:
            return q, residual
        if residual < best:
            best_q, best = q, residual
    return _on_limit(predictor, target_mm, best_q, best, lower, upper, max_evaluations)


def compensate(calibrated: Predictor, nominal: Predictor, targets_mm: Array, lower_rad: Array,
               upper_rad: Array, starts: Array | StartTable | None = None, tries: int = 8,
               workers: int = 1) -> Compensation:
    """Commands reaching ``targets_mm`` (N, 3, instrument frame) on ``calibrated``,
    started from the inverse kinematics of ``nominal`` (module docstring). ``starts``
    default to :func:`joint_space_starts`; ``tries`` of them, those whose nominal tool is
    nearest the target, are tried per target. ``workers`` > 1 solves the targets in that many
    forked processes (:data:`PARALLEL_FROM` targets or more; the same answer, target by target).
    Logs its progress (``identification.compensation``).

    Args:
        calibrated: The calibrated model: q_rad -> (tool position mm, its Jacobian).
        nominal: The nominal model, the same way.
        targets_mm: Targets (N, 3), mm, instrument frame.
        lower_rad: Lower joint limits (n,), rad.
        upper_rad: Upper joint limits (n,), rad.
        starts: Joint-space starts (K, n), rad, or a :class:`StartTable` of ``nominal`` to
            share between calls; None: :func:`joint_space_starts`.
        tries: Starts tried per target.
        workers: Processes solving the targets.

    Returns:
        The commands, their residuals (mm) and which reach their target, in the targets' order.
    """
    targets = np.asarray(targets_mm, float)
    if targets.ndim != 2 or targets.shape[1] != 3:
        raise InputShapeError("targets", "(N, 3)", targets.shape)
    lower, upper = np.asarray(lower_rad, float), np.asarray(upper_rad, float)
    table = start_table(nominal, starts, lower, upper)
    geometric = getattr(calibrated, "geometric", None)
    first: Predictor = calibrated if geometric is None else geometric
    _log.info("compensating %d targets", len(targets))
    job = _Job(first, nominal, table, targets, lower, upper, tries)
    q_out, residuals, q_nominal = _solve_all(job, workers)
    if geometric is not None:
        q_out, residuals = refine(calibrated, geometric, targets, q_out, lower, upper)
        for k in np.flatnonzero(residuals >= TOLERANCE_MM).tolist():  # the model alone: differences
            order = np.vstack([q_out[k][None], table.nearest(targets[k], tries)])
            q_out[k], residuals[k] = _reach(calibrated, targets[k], order, lower, upper, tries + 1)
    return Compensation(q_out, residuals, residuals < TOLERANCE_MM, q_nominal)


PARALLEL_FROM = 64
"""Fewer targets than this are solved in the calling process whatever ``workers`` says: a
fork costs more than they do."""


@dataclass(frozen=True)
class _Job:
    """The first stages of :func:`compensate` (nominal, then calibrated inverse kinematics),
    for the targets ``rows`` of :meth:`solve`."""

    first: Predictor
    nominal: Predictor
    table: StartTable
    targets: Array
    lower: Array
    upper: Array
    tries: int

    def solve(self, rows: range, log: bool = True) -> tuple[Array, Array, Array]:
        """(q (len, n), residual (len,), nominal q (len, n), NaN where unreached) for ``rows``;
        ``log`` a debug line per target (not in a worker: the parent logs per chunk)."""
        n = len(self.lower)
        q_out, residuals = np.empty((len(rows), n)), np.empty(len(rows))
        q_nominal = np.full((len(rows), n), np.nan)
        for k, i in enumerate(rows):
            target = self.targets[i]
            order = self.table.nearest(target, self.tries)
            q_nom, nominal_residual = _reach(self.nominal, target, order, self.lower, self.upper, self.tries)
            if nominal_residual < TOLERANCE_MM:
                q_nominal[k] = q_nom
            order = np.vstack([q_nom[None], order])
            q_out[k], residuals[k] = _reach(self.first, target, order, self.lower, self.upper, self.tries + 1)
            if log:
                _log.debug("%d of %d targets", i + 1, len(self.targets))
        return q_out, residuals, q_nominal


START_METHOD = "fork"
"""How the workers start. Forked, not spawned: a spawned worker starts a Python and imports
numpy, scipy and Pinocchio (1.2 s each, measured) and receives the job pickled (0.8 MB, bit
for bit the same commands), so two spawned workers took 4.9 s to solve 128 targets that the
calling process solves in 0.26 s and two forked ones in 0.35 s (benchmarks/bench_compensation.py
--start-methods). The hazard of a fork, a lock copied while another thread held it (detect's
forked workers deadlocked in OpenCV, which is why they are spawned), does not reach these
workers: they call numpy, scipy and Pinocchio, never OpenCV, and the library runs
BLAS on one thread (tests/test_compensation.py forks them after OpenCV started its threads)."""

_JOB: _Job | None = None
"""The job of this worker process (:func:`_receive`)."""


def _receive(job: _Job) -> None:
    """A worker's initializer: keep the job (inherited by a fork, pickled to a spawned worker;
    once per worker, not per chunk)."""
    global _JOB
    _JOB = job


def _solve_in_worker(rows: range) -> tuple[Array, Array, Array]:
    assert _JOB is not None
    return _JOB.solve(rows, log=False)


def _solve_all(job: _Job, workers: int, start_method: str = START_METHOD) -> tuple[Array, Array, Array]:
    """:meth:`_Job.solve` of every target, in ``workers`` processes when there are enough,
    chunk by chunk (a progress line per chunk), in the targets' order."""
    count = len(job.targets)
    if workers <= 1 or count < PARALLEL_FROM or start_method not in multiprocessing.get_all_start_methods():
        return job.solve(range(count))
    from .workers import process_pool

    chunk = max(8, -(-count // (8 * workers)))
    chunks = [range(start, min(start + chunk, count)) for start in range(0, count, chunk)]
    context = multiprocessing.get_context(start_method)
    with process_pool(workers, functools.partial(_receive, job), context=context) as pool:
        parts = []
        for done, part in enumerate(pool.map(_solve_in_worker, chunks)):
            parts.append(part)
            _log.debug("%d of %d targets", chunks[done].stop, count)
    return tuple(np.concatenate(column) for column in zip(*parts))  # type: ignore[return-value]


def refine(model: Predictor, geometric: Predictor, targets_mm: Array, q_rad: Array, lower_rad: Array,
           upper_rad: Array, iterations: int = 30) -> tuple[Array, Array]:
    """Newton steps on ``model`` (a predictor with a batched ``positions_mm``) for every target
    at once, with the Jacobian of ``geometric``, a close model whose Jacobian is exact (the
    joint terms move the tool by millimetres: the steps contract by about their relative
    size). A step that does not reduce a target's residual is halved. (q (N, n), residual (N,) mm)."""
    positions: Callable[[Array], Array] = model.positions_mm  # type: ignore[attr-defined]
    q = np.array(q_rad, float)
    r = positions(q) - targets_mm
    residual, scale = np.linalg.norm(r, axis=1), np.ones(len(q))
    for _ in range(iterations):
        active = np.flatnonzero((residual >= 1e-3 * TOLERANCE_MM) & (scale > 1e-6))
        if not len(active):
            break
        steps = np.array([_newton_step(geometric(q[i])[1], r[i]) for i in active])
        trial = np.clip(q[active] + scale[active, None] * steps, lower_rad, upper_rad)
        trial_r = positions(trial) - targets_mm[active]
        trial_residual = np.linalg.norm(trial_r, axis=1)
        better = trial_residual < residual[active]
        kept = active[better]
        q[kept], r[kept], residual[kept] = trial[better], trial_r[better], trial_residual[better]
        scale[kept] = 1.0
        scale[active[~better]] /= 2.0
    _log.debug("refined %d targets on the complete model", len(q))
    return q, residual


def _newton_step(jac: Array, r: Array) -> Array:
    """The minimum-norm Gauss-Newton step -J^T (J J^T)^-1 r, lightly damped."""
    damping = 1e-12 * float(np.sum(jac**2))
    return np.asarray(-jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(len(r)), r))


def reachable(predictor: Predictor, targets_mm: Array, lower_rad: Array, upper_rad: Array,
              starts: Array | StartTable | None = None, tries: int = 4,
              all_or_none: bool = False) -> NDArray[np.bool_]:
    """Whether inverse kinematics on ``predictor`` reaches each target within the limits
    (the first stage of :func:`compensate` alone, with a smaller budget per start).
    ``starts``: a :class:`StartTable` of ``predictor`` to share between calls, or the starts
    of one. ``all_or_none``: stop at the first target out of reach (the rest are then False)."""
    lower, upper = np.asarray(lower_rad, float), np.asarray(upper_rad, float)
    table = start_table(predictor, starts, lower, upper)
    out = np.zeros(len(targets_mm), bool)
    for i, target in enumerate(np.asarray(targets_mm, float)):
        order = table.nearest(target, tries)
        out[i] = _reach(predictor, target, order, lower, upper, tries, max_evaluations=50)[1] < TOLERANCE_MM
        if all_or_none and not out[i]:
            break
    return out
