"""Registration of the instrument frame, then nonlinear least squares on the errors.

The estimator reaches the instrument through the measurement-model contract
(:mod:`identification.instruments`) only:

1. Registration (the measurement's :meth:`register`; Kabsch for points): the rigid
   transform that best maps the nominal model's tool positions onto the measured ones.
   The instrument may be metres away and turned any way; after this step the remaining
   base error is small, and frame 0's generalized errors refine it.
2. Levenberg-Marquardt (:mod:`identification.solver`) on the identifiable parameters and
   the instrument's own, with the exact error transforms of
   :class:`~identification.kinematic_errors.ErrorModel`, the measurement's exact residuals and
   Jacobians, whitened by its noise model, and columns scaled by their norms.
3. Uncertainty: s^2 = RSS_w / (m N - p) for the whitened residuals (m rows per pose) and
   covariance s^2 (J_w^T J_w)^-1 at the solution (through the SVD of the column-scaled
   factor); standard deviations are the square roots of its diagonal. For a point
   measurement (unit weights) s is the noise in mm. The condition number is that of the
   scaled J.

Positions in mm; parameters in mm and rad.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import InputShapeError, NonFiniteError, TooFewPosesError

from .data import MeasurementSet
from .instruments import MeasurementModel, PointMeasurement, measurement_for
from .kinematic_errors import ErrorModel
from .linalg import pose_blocks, r_factor
from .metrics import rms
from .redundancy import IdentifiableSet, analytical_elimination, column_scales
from .registration import Registration, RegistrationError, register_points, register_similarity
from .solver import Solution, levenberg_marquardt
from .spelling import plural
from .threads import single_blas_thread

__all__ = [
    "Registration",
    "RegistrationError",
    "Start",
    "NominalLinearization",
    "CalibrationResult",
    "register_points",
    "register_similarity",
    "calibrate",
    "fit_data",
    "fit_with_jacobian",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Start:
    """Where a fit starts when it does not start from the nominal arm: a registration and
    errors (an estimate such as :func:`identification.axes.initial_estimate`'s, not a
    minimum: the solver starts with its usual damping). A :class:`CalibrationResult` is the
    other kind of start (a warm start)."""

    registration: Registration
    x: NDArray[np.float64]
    """All 6(n+1) errors; only the identifiable ones are read."""
    instrument: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """The instrument's own parameters, if it has any."""


@dataclass(frozen=True, eq=False)
class NominalLinearization:
    """Every row's whitened residual and Jacobian at the registered nominal arm (zero errors),
    as :func:`identification.determinability.determinability` computed them: what a fit of
    the same rows from the nominal arm evaluates first (:func:`fit_data`'s ``nominal``)."""

    registration: Registration
    """The measurement's registration of the nominal arm on the data."""
    instrument: NDArray[np.float64]
    """The instrument's initial parameters on that registration."""
    columns: tuple[int, ...]
    """The parameter indices of the Jacobian's arm columns, in order."""
    residual: NDArray[np.float64]
    """(N, m), whitened."""
    jacobian: NDArray[np.float64]
    """(N, m, len(columns) + n_inst), whitened: the arm's ``columns``, then the instrument's."""


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """What a calibration found, with its uncertainty and how the solver got there."""

    error_model: ErrorModel = field(repr=False)
    registration: Registration
    identifiable: IdentifiableSet
    x: NDArray[np.float64]
    """All 6(n+1) errors; the eliminated ones are 0."""
    std: NDArray[np.float64]
    """Standard deviations of ``identifiable`` parameters, same order."""
    covariance: NDArray[np.float64]
    residuals: NDArray[np.float64]
    """Measured minus predicted, (N, rows) in the measurement's units (instrument frame);
    for a pose the last three are log3(R_predicted^T R_measured), rad."""
    sigma_mm: float
    """The position noise in mm the fit implies (for a point: the residual RMS per
    coordinate, corrected for the degrees of freedom)."""
    singular_values: NDArray[np.float64]
    """Of the column-scaled Jacobian at the solution (unit-norm columns), largest first."""
    condition_number: float
    iterations: int
    converged: bool
    message: str
    measurement: MeasurementModel = field(default_factory=PointMeasurement, repr=False)
    noise_scale: float = float("nan")
    """s: the RMS whitened residual, corrected for the degrees of freedom (mm for a point)."""
    instrument: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The instrument's own parameters (``measurement.instrument_layout``), estimated."""
    instrument_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    joint_covariance: np.ndarray | None = field(default=None, repr=False)
    """Covariance of (identifiable parameters, instrument parameters); ``covariance`` is
    its block of the arm's parameters."""
    observed: np.ndarray | None = field(default=None, repr=False)
    """(N, rows) True where an entry was seen (None: all)."""

    @property
    def residuals_mm(self) -> NDArray[np.float64]:
        """The position part of the residuals, (N, 3) mm (several points: (N, 3k))."""
        return self.residuals[:, list(self.measurement.position_rows)]

    @property
    def point_residuals_mm(self) -> np.ndarray:
        """Each seen point's residual, (M, 3) mm: one row per pose for a point, one per seen
        reflector for several."""
        rows = list(self.measurement.position_rows)
        points = self.residuals[:, rows].reshape(-1, 3)
        if self.observed is None:
            return points
        return points[self.observed[:, rows].reshape(-1, 3).all(axis=1)]

    @property
    def instrument_estimates(self) -> dict[str, tuple[float, float]]:
        """name -> (value, standard deviation) of the instrument's parameters."""
        layout = self.measurement.instrument_layout
        return {name: (float(v), float(s)) for name, v, s in zip(layout.names, self.instrument,
                                                                  self.instrument_std)}

    def predict_observations(self, data: MeasurementSet) -> np.ndarray:
        """The calibrated model's prediction of ``data``'s readings, (N, rows) in their units."""
        lin = self.measurement.linearize(self.error_model, self.x, self.instrument, self.registration,
                                         data, columns=self.identifiable.indices)
        return lin.predicted

    def predicted_observation_rms(self, data: MeasurementSet, rows: Sequence[int] | None = None) -> float:
        """Cramer-Rao RMS of the prediction error of ``data``'s seen readings: per reading
        (a point's 3 position rows; a pixel's 2 for a camera), sqrt(mean trace(J_v C J_v^T))
        over the seen readings, with the joint covariance of arm and instrument parameters.
        ``rows`` (default: the position rows, or every row if there are none) selects them."""
        model = self.measurement
        size = model.reading_size
        if rows is None:
            rows = model.position_rows or tuple(range(model.rows))
            size = 3 if model.position_rows else size
        rows = list(rows)
        lin = self.measurement.linearize(self.error_model, self.x, self.instrument, self.registration,
                                         data, columns=self.identifiable.indices)
        jac = np.concatenate([lin.arm_jacobian, lin.instrument_jacobian], axis=2)[:, rows]
        cov = self.joint_covariance if self.joint_covariance is not None else self.covariance
        variance = np.einsum("nip,pq,niq->ni", jac, cov, jac)
        seen = self.measurement.mask(data)[:, rows]
        per_point = np.where(seen, variance, 0.0).reshape(len(data), -1, size).sum(axis=2)
        points = seen.reshape(len(data), -1, size).all(axis=2)
        return float(np.sqrt(per_point[points].mean()))

    @property
    def n_poses(self) -> int:
        return len(self.residuals)

    @property
    def rms_residual_mm(self) -> float:
        """Root mean square of the per-pose distance between measured and predicted (a plane
        touch: of the distance to its plane; a camera: of the pixel error, in px)."""
        if not self.measurement.position_rows:
            return rms(self._readings())
        return rms(self.point_residuals_mm)

    @property
    def max_residual_mm(self) -> float:
        if not self.measurement.position_rows:
            return float(np.linalg.norm(self._readings(), axis=1).max())
        return float(np.linalg.norm(self.point_residuals_mm, axis=1).max())

    def _readings(self) -> np.ndarray:
        """Each seen reading's residual (M, reading_size): a plane distance (mm) or a pixel (px)."""
        size = self.measurement.reading_size
        readings = self.residuals.reshape(-1, size)
        if self.observed is None:
            return readings
        return readings[self.observed.reshape(-1, size).all(axis=1)]

    @property
    def estimates(self) -> dict[str, tuple[float, float]]:
        """name -> (value, standard deviation) of the identified parameters (mm or rad)."""
        return {
            name: (float(self.x[i]), float(s))
            for name, i, s in zip(self.identifiable.names, self.identifiable.indices, self.std)
        }

    def predict_mm(self, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> NDArray[np.float64]:
        """Calibrated tool positions in the instrument frame, (N, 3) mm (``payload_kg`` (N,)
        for a model with compliance; None: the model's own payload)."""
        return self.registration.apply(self.error_model.positions_mm(self.x, q_rad, payload_kg=payload_kg))

    def predicted_rms_mm(self, q_rad: ArrayLike, sigma_mm: float | None = None,
                         up_to_similarity: bool = False) -> float:
        """Expected RMS prediction error at poses ``q_rad`` (Cramer-Rao, first order).

        sqrt(mean_v trace(J_v C J_v^T)), C the parameter covariance; with ``sigma_mm``
        given, C = sigma^2 (J^T J)^-1 instead of the residual-based estimate. With
        ``up_to_similarity`` (instruments that fix neither the frame nor the scale: planes),
        the error left after the best-fit similarity of the predicted point set: the 7
        directions it removes (translations, rotations, scale) projected out of J,
        sqrt(trace((I - P) J C J^T (I - P)) / N).
        """
        jac = self.error_model.jacobian(self.x, q_rad, columns=self.identifiable.indices)
        cov = self.covariance if sigma_mm is None else self.covariance * (sigma_mm / self.sigma_mm) ** 2
        if up_to_similarity:
            centred = self.error_model.positions_mm(self.x, q_rad)
            centred = centred - centred.mean(axis=0)
            basis = [np.tile(np.eye(3)[i], len(centred)) for i in range(3)]
            basis += [np.cross(np.eye(3)[i], centred).ravel() for i in range(3)] + [centred.ravel()]
            g, _ = np.linalg.qr(np.array(basis).T)
            flat = jac.reshape(-1, jac.shape[2])
            jac = (flat - g @ (g.T @ flat)).reshape(jac.shape)
        per_pose = np.einsum("nip,pq,niq->n", jac, cov, jac)
        return float(np.sqrt(per_pose.mean()))


def check_pose_count(n_poses: int, n_parameters: int, rows: int = 3) -> None:
    """Refuse fewer equations (``rows`` per pose) than identifiable parameters."""
    if rows * n_poses <= n_parameters:
        raise TooFewPosesError(n_poses, n_parameters, rows)


def _check_data(em: ErrorModel, data: MeasurementSet, measurement: MeasurementModel) -> None:
    """Joint columns for this chain, and measurements finite wherever they count as seen."""
    if data.n_joints != em.n_joints:
        raise InputShapeError("joint data", f"(N, {em.n_joints})", data.q_rad.shape)
    values = measurement.observations(data)
    bad = np.argwhere(np.isinf(values))
    if bad.size:
        raise NonFiniteError("measurements", tuple(bad[0]))


def _point_set(em: ErrorModel, q_rad: ArrayLike, measured_mm: ArrayLike) -> MeasurementSet:
    q = np.asarray(q_rad, float)
    measured = np.asarray(measured_mm, float)
    if q.ndim != 2 or q.shape[1] != em.n_joints:
        raise InputShapeError("joint data", f"(N, {em.n_joints})", q.shape)
    if measured.shape != (len(q), 3):
        raise InputShapeError("positions", f"({len(q)}, 3)", measured.shape)
    for values, name in ((q, "joint data"), (measured, "positions")):
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            raise NonFiniteError(name, tuple(bad[0]))
    return MeasurementSet(q, measured)


@single_blas_thread
def calibrate(
    em: ErrorModel,
    q_rad: ArrayLike,
    measured_mm: ArrayLike,
    identifiable: IdentifiableSet | None = None,
    max_evaluations: int | None = None,
    weights: ArrayLike | None = None,
    start: CalibrationResult | Start | None = None,
) -> CalibrationResult:
    """Identify the errors of ``em`` from joint angles and measured tool positions.

    ``q_rad`` (N, n_joints) in chain order; ``measured_mm`` (N, 3) in the instrument's
    frame (a point measurement; :func:`fit_data` takes any measurement). ``identifiable``
    defaults to the analytical set for point measurement. ``weights`` (N,), if given,
    weight each pose's squared residual (robust fits); the reported residuals are
    unweighted. ``start`` warm-starts from an earlier result with the same identifiable
    set, or starts from an estimate (:class:`Start`): its registration is kept and its
    errors are the initial guess (the base errors still refine the registration).
    ``max_evaluations`` defaults to the solver's adaptive budget, 100 (p + 1).

    A Jacobian that is rank deficient at the solution (a redundant parameter left in)
    does not stop the fit: the solver's damped steps leave the undetermined directions
    alone, and those parameters get an infinite standard deviation.

    Args:
        em: The error model whose parameters are fitted.
        q_rad: Joint values (N, n_joints), rad (m for a prismatic joint).
        measured_mm: Measured tool positions (N, 3), mm, instrument frame.
        identifiable: The parameters to fit; None: the analytical set for a point.
        max_evaluations: The solver's budget; None: 100 (p + 1).
        weights: Per-pose weights (N,) of the squared residuals; None: 1.
        start: A fit to warm-start from, or an estimate; None: the registered nominal arm.

    Returns:
        The fit: estimates, standard deviations, conditioning and residuals (:class:`CalibrationResult`).
    """
    return fit_with_jacobian(em, q_rad, measured_mm, identifiable, max_evaluations, weights, start)[0]


RANK_RTOL = 1e-10
"""A scaled singular value below this times the largest is an undetermined direction."""


def fit_with_jacobian(
    em: ErrorModel,
    q_rad: ArrayLike,
    measured_mm: ArrayLike,
    identifiable: IdentifiableSet | None = None,
    max_evaluations: int | None = None,
    weights: ArrayLike | None = None,
    start: CalibrationResult | Start | None = None,
) -> tuple[CalibrationResult, NDArray[np.float64]]:
    """:func:`calibrate`, and the unweighted Jacobian (3N, p) at the solution, instrument frame."""
    return fit_data(em, _point_set(em, q_rad, measured_mm), PointMeasurement(), identifiable,
                    max_evaluations=max_evaluations, weights=weights, start=start)


KEPT_BASES_BYTES = 64 * 2**20
"""The most memory a fit keeps of its joint terms' bases (:meth:`_LeastSquares.blocks`): the
5,000 rows auto cross-validates take 7 MB with its largest candidate (``full``), 100,000 rows
144 MB (computed again at each step then, a block of a few MB at a time), the generalized
compliance's frame bases 83 kB a pose."""


@single_blas_thread
def fit_data(
    em: ErrorModel,
    data: MeasurementSet,
    measurement: MeasurementModel | str | None = None,
    identifiable: IdentifiableSet | None = None,
    *,
    max_evaluations: int | None = None,
    weights: ArrayLike | None = None,
    start: CalibrationResult | Start | None = None,
    damping: float | None = None,
    nominal: NominalLinearization | None = None,
) -> tuple[CalibrationResult, NDArray[np.float64]]:
    """Fit the errors of ``em`` to ``data`` through ``measurement`` (the data's own kind
    by default); return the result and the whitened Jacobian (m N, p + n_inst) at the
    solution (the identifiable columns, then the instrument's), without the robust
    ``weights``. Arguments as in :func:`calibrate`; ``damping``, the solver's first lambda
    (its default if None), for a start at the linearised minimum; ``nominal``, these rows'
    linearisation at the registered nominal arm of a geometric ``em`` with ``measurement``,
    if the caller has it: a fit from nominal (``start`` None) takes its registration, and
    its first evaluation when the columns are the same, instead of computing them again (a
    ``nominal`` whose shapes are not these rows' is refused: InputShapeError, naming it).

    The instrument's own parameters (reflector offsets, plane parameters) are estimated
    with the arm's. Entries the data did not see (NaN: a reflector hidden in a pose, a
    pose without orientation) are masked: their residual and Jacobian rows are 0 and the
    degrees of freedom count the observed entries only.

    Args:
        em: The error model whose parameters are fitted.
        data: Joint values (rad; m for a prismatic joint) and readings (N rows).
        measurement: The instrument's model, or its kind; None: the data's own kind.
        identifiable: The parameters to fit; None: the analytical set for ``measurement``.
        max_evaluations: The solver's budget; None: 100 (p + 1).
        weights: Per-pose weights (N,) of the squared residuals (robust fits); None: 1.
        start: A fit to warm-start from, or an estimate; None: the registered nominal arm.
        damping: The solver's first lambda; None: the solver's default.

    Returns:
        The fit, and the whitened Jacobian (m N, p + n_inst) at its solution, unweighted.
    """
    model = measurement_for(em, data, measurement)
    _check_data(em, data, model)
    kept = identifiable or analytical_elimination(em, model)
    idx = np.array(kept.indices, dtype=int)
    n_unknowns = len(idx) + len(model.instrument_layout)
    seen = model.mask(data)
    if int(seen.sum()) <= n_unknowns:
        raise TooFewPosesError(len(data), n_unknowns, model.rows)
    first = None
    if start is None and nominal is not None:
        _check_nominal(nominal, data, model)
        registration, y0 = nominal.registration, np.r_[np.zeros(len(idx)), nominal.instrument]
        if nominal.columns == kept.indices and weights is None:
            first = (nominal.residual.reshape(-1), nominal.jacobian.reshape(-1, nominal.jacobian.shape[2]))
    elif start is None:
        registration = model.register(em, data)
        y0 = np.r_[np.zeros(len(idx)), model.initial_instrument(em, data, registration)]
    else:
        registration, y0 = start.registration, np.r_[start.x[idx], start.instrument]
    row_weight = None if weights is None else np.repeat(np.sqrt(np.asarray(weights, float)), model.rows)
    problem = _LeastSquares(em, data, model, idx, registration, model.whitening(data), row_weight)
    log.info("fitting %d parameters to %d poses", n_unknowns, len(data))
    solution = levenberg_marquardt(problem.residual_and_jacobian, y0, max_evaluations,
                                   **({} if damping is None else {"damping": damping}), first=first)
    return _fit_result(problem, kept, seen, solution)


def _check_nominal(nominal: NominalLinearization, data: MeasurementSet, model: MeasurementModel) -> None:
    """Refuse a ``nominal`` linearisation (:func:`fit_data`) that is not of these rows through
    this measurement, naming it: its shapes are those of the data's rows and the instrument's."""
    n, m, n_instrument = len(data), model.rows, len(model.instrument_layout)
    shapes = {"residual": (nominal.residual.shape, (n, m)),
              "jacobian": (nominal.jacobian.shape, (n, m, len(nominal.columns) + n_instrument)),
              "instrument": (nominal.instrument.shape, (n_instrument,))}
    for name, (got, expected) in shapes.items():
        if got != expected:
            rows = f"{n} rows of {m} through the {model.kind} measurement"
            what = f"fit_data's nominal.{name} (the linearisation of the rows it fits, {rows})"
            raise InputShapeError(what, str(expected), got)


@dataclass(frozen=True, eq=False)
class _LeastSquares:
    """The whitened (and weighted) residual of ``data`` and its Jacobian, as functions of the
    unknowns y: the identifiable parameters ``idx`` of ``em``, then the instrument's."""

    em: ErrorModel
    data: MeasurementSet
    model: MeasurementModel
    idx: NDArray[np.int_]
    registration: Registration
    whitening: NDArray[np.float64] | None
    """Per pose (N, m, m), or None: the residuals are already whitened."""
    row_weight: NDArray[np.float64] | None
    """Square roots of the robust weights, per residual row (m N,), or None."""

    @property
    def n_unknowns(self) -> int:
        return len(self.idx) + len(self.model.instrument_layout)

    @cached_property
    def blocks(self) -> tuple[tuple[slice, MeasurementSet, ErrorModel], ...]:
        """The poses a block at a time (:func:`pose_blocks`: no (N, m, p) array but the
        Jacobian), each block's rows made once for all the solver's steps, with ``em`` for
        them (:meth:`ErrorModel.at_poses`: what depends on the poses alone computed once)
        where what it keeps of every row is at most :data:`KEPT_BASES_BYTES`."""
        keep = len(self.data) * self.em.basis_bytes_per_pose <= KEPT_BASES_BYTES
        out = []
        for block in pose_blocks(len(self.data)):
            rows = self.data.subset(block)
            out.append((block, rows, self.em.at_poses(rows.q_rad, rows.payload_kg) if keep else self.em))
        return tuple(out)

    def linearized(self, y: NDArray[np.float64], block: slice, rows: MeasurementSet,
                   em: ErrorModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Whitened residual (n, m) and Jacobian (n, m, p + n_inst) of the poses ``block``, the
        ``rows`` of the data there, through ``em`` for them (:attr:`blocks`)."""
        x = np.zeros(self.em.n_parameters)
        x[self.idx] = y[: len(self.idx)]
        lin = self.model.linearize(em, x, y[len(self.idx):], self.registration, rows, columns=self.idx)
        jac: NDArray[np.float64] = (lin.arm_jacobian if not lin.instrument_jacobian.shape[2]  # no copy
                                    else np.concatenate([lin.arm_jacobian, lin.instrument_jacobian], axis=2))
        if self.whitening is None:
            return lin.residual, jac
        w = self.whitening[block]
        whitened: NDArray[np.float64] = np.einsum("nij,nj->ni", w, lin.residual)
        return whitened, np.einsum("nij,njp->nip", w, jac)

    def residual_and_jacobian(
        self, y: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The solver's function: residual (m N,) and Jacobian (m N, p + n_inst), weighted."""
        n, m, n_unknowns = len(self.data), self.model.rows, self.n_unknowns
        residual: NDArray[np.float64] = np.empty((n, m))
        jac: NDArray[np.float64] = np.empty((n, m, n_unknowns))
        for block, rows, em in self.blocks:
            residual[block], jac[block] = self.linearized(y, block, rows, em)
        residual, jac = residual.reshape(n * m), jac.reshape(n * m, n_unknowns)
        if self.row_weight is not None:
            residual *= self.row_weight
            jac *= self.row_weight[:, None]
        return residual, jac


def _fit_result(problem: _LeastSquares, kept: IdentifiableSet, seen: NDArray[np.bool_],
                solution: Solution) -> tuple[CalibrationResult, NDArray[np.float64]]:
    """The result of the solver's ``solution`` (uncertainty: module docstring, 3), and the
    unweighted whitened Jacobian at it."""
    em, model, idx, whitening = problem.em, problem.model, problem.idx, problem.whitening
    n, m, dof = len(problem.data), model.rows, int(seen.sum()) - problem.n_unknowns
    jac, residual = solution.jacobian, solution.residual
    if problem.row_weight is not None:
        jac, residual = jac / problem.row_weight[:, None], residual / problem.row_weight
    covariance, s = _covariance(jac, residual, dof)
    noise_scale = float(np.sqrt(float(residual @ residual) / max(dof, 1)))
    log.info("fit: %s after %s (%s), RMS residual %.4g",
             "converged" if solution.converged else "NOT converged", plural(solution.iterations, "iteration"),
             plural(solution.evaluations, "evaluation"), float(np.sqrt(residual @ residual / n)))
    x = np.zeros(em.n_parameters)
    x[idx] = solution.x[: len(idx)]
    raw: NDArray[np.float64] = residual.reshape(n, m)  # predicted - measured, back in the measurement's units
    if whitening is not None:
        raw = np.asarray(np.linalg.solve(whitening, raw[..., None])[..., 0], dtype=np.float64)
    determined = s > RANK_RTOL * s[0]
    std = np.sqrt(np.diag(covariance))
    p = len(idx)
    result = CalibrationResult(
        error_model=em,
        registration=problem.registration,
        identifiable=kept,
        x=x,
        std=std[:p],
        covariance=covariance[:p, :p],
        residuals=np.where(seen, -raw, 0.0),
        sigma_mm=model.position_sigma_mm(noise_scale),
        singular_values=s,
        condition_number=float(s[0] / s[-1]) if determined.all() else float("inf"),
        iterations=solution.iterations,
        converged=solution.converged,
        message=solution.message,
        measurement=model,
        noise_scale=noise_scale,
        instrument=solution.x[p:].copy(),
        instrument_std=std[p:],
        joint_covariance=covariance,
        observed=seen,
    )
    return result, jac


def _covariance(jac: NDArray[np.float64], residual: NDArray[np.float64],
                dof: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """s^2 (J^T J)^-1 through the SVD of the column-scaled J, and its singular values.

    The SVD is that of R / scales, R the triangular factor of J (:mod:`identification.linalg`).

    Directions whose scaled singular value is below ``RANK_RTOL`` of the largest are not
    determined: every parameter that takes part in one gets an infinite variance.
    """
    r = r_factor(jac)  # J^T J = R^T R: the scaled J and R / scales share s and V
    scales = column_scales(r)
    _, s, vt = np.linalg.svd(r / scales)
    sigma2 = float(residual @ residual) / max(dof, 1)
    determined = s > RANK_RTOL * s[0]
    inv_scaled = (vt[determined].T / s[determined] ** 2) @ vt[determined]
    covariance = sigma2 * inv_scaled / np.outer(scales, scales)
    if not determined.all():
        involved = np.any(np.abs(vt[~determined]) > 1e-6, axis=0) | ~np.isfinite(scales)
        covariance[involved, :] = np.inf
        covariance[:, involved] = np.inf
    return covariance, s
