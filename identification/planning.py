"""Which poses to measure: an exchange algorithm on the identification Jacobian.

The design matrix of a pose set is the identification Jacobian of the identifiable
parameters (:func:`identification.redundancy.analytical_elimination`, as the calibration
has them: frame 0's errors refine the instrument registration, so the registration is in
it), at zero errors, whitened by the instrument's noise: W_i J_i per pose i (3 rows for a
point, 6 for a pose). Its information matrix is A = sum_i J_i^T W_i^T W_i J_i and the
estimate's covariance A^-1 (Cramer-Rao).

Criteria (larger is better), on columns scaled once by the candidate pool's norms (mm and
rad made comparable; a constant factor for the determinant):

* ``heldout`` (the default): -trace(W A^-1), W the workspace moment below: the predicted
  held-out error itself (I-optimality);
* ``d-optimal``: log det A;
* ``o1``: log det(D A D), D = diag(A)^-1/2 the pose set's own column scaling: 2 L log O1
  + const (:mod:`identification.observability`, Borm & Menq);
* ``o4``: s_L^2 / s_1, ``o5``: 1 / sum(1/s_i), with s the singular values of the set's
  column-scaled Jacobian (the eigenvalues of D A D are s^2).

Exchange (Mitchell's DETMAX with excursions of one pose, from a greedy start): add the
candidate that raises the criterion most, then remove the pose whose loss is smallest;
stop when the pose removed is the one just added. For ``heldout``, ``d-optimal`` and ``o1``
a pose's gain or loss is a rank-r update (r rows per pose), evaluated for every candidate
at once: log det(A + J_c^T J_c) = log det A + log det(I + J_c A^-1 J_c^T) and
trace(W (A + J_c^T J_c)^-1) = trace(W A^-1) - trace((I + G_c)^-1 J_c A^-1 W A^-1 J_c^T),
G_c = J_c A^-1 J_c^T; A^-1 follows by Woodbury, with no refactorisation (a fresh inverse
every :data:`REFRESH` updates bounds round-off). ``o4`` and ``o5`` start from the D-optimal
plan and exchange on the eigenvalues of each candidate set: a Schur-Horn upper bound of
every candidate (matrix products) leaves an eigendecomposition for the few that can win.

The predicted held-out error of a set is the Cramer-Rao RMS over a workspace sample V:
sqrt(mean_v trace(J_v A^-1 J_v^T)) (mm), J_v the position rows at pose v.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, ParameterError

from .instruments import MeasurementModel, measurement_model
from .kinematic_errors import ErrorModel
from .observability import observability_indices
from .redundancy import IdentifiableSet, analytical_elimination

__all__ = ["CRITERIA", "Bound", "Constraints", "Design", "Plan", "candidate_poses", "design", "design_bound",
           "plan_poses", "pool_design", "predicted_rms_mm", "set_indices", "random_sets"]

Array = NDArray[np.float64]

CRITERIA = ("heldout", "d-optimal", "o1", "o4", "o5")
REFRESH = 50
"""Woodbury updates between two fresh inverses."""


@dataclass(frozen=True)
class Constraints:
    """Where the tool may be: above a floor, within the instrument's range (mm, robot base frame)."""

    min_z_mm: float | None = None
    instrument_position_mm: tuple[float, float, float] | None = None
    instrument_range_mm: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.instrument_range_mm is not None:
            low, high = self.instrument_range_mm
            if not 0 <= low < high:
                raise ParameterError(f"the instrument range must be MIN,MAX with 0 <= MIN < MAX mm, got "
                                     f"{low:g},{high:g}")
            if self.instrument_position_mm is None:
                raise ParameterError("an instrument range needs the instrument's position (mm, robot base "
                                     "frame): --instrument-position X,Y,Z")

    def allows(self, positions_mm: Array) -> NDArray[np.bool_]:
        keep = np.ones(len(positions_mm), bool)
        if self.min_z_mm is not None:
            keep &= positions_mm[:, 2] >= self.min_z_mm
        if self.instrument_range_mm is not None and self.instrument_position_mm is not None:
            distance = np.linalg.norm(positions_mm - np.asarray(self.instrument_position_mm), axis=1)
            keep &= (distance >= self.instrument_range_mm[0]) & (distance <= self.instrument_range_mm[1])
        return keep


def candidate_poses(em: ErrorModel, n: int, seed: int = 0, constraints: Constraints | None = None) -> Array:
    """``n`` configurations uniform within the joint limits whose nominal tool satisfies
    ``constraints``: (n, n_joints) rad."""
    rng = np.random.default_rng(seed)
    constraints = constraints or Constraints()
    kept: list[Array] = []
    drawn = accepted = 0
    zero = np.zeros(em.n_parameters)
    while accepted < n:
        q = rng.uniform(em.lower_rad, em.upper_rad, size=(max(n, 1000), em.n_joints))
        q = q[constraints.allows(em.positions_mm(zero, q))]
        kept.append(q)
        accepted += len(q)
        drawn += max(n, 1000)
        if drawn >= 50 * n + 10_000 and accepted < n:
            raise CalibrationError(f"the workspace constraints leave {accepted} of {drawn} random poses: "
                                   "relax --min-z or --instrument-range")
    return np.vstack(kept)[:n]


@dataclass(frozen=True)
class Design:
    """The whitened design rows of candidate poses and the workspace's position rows."""

    q_rad: Array
    rows: Array
    """(K, r, p): whitened identification Jacobian per candidate, columns scaled by ``scales``."""
    scales: Array
    """(p,) column norms of the candidate pool (the rows are J / scales)."""
    workspace: Array
    """(p, p): mean over the workspace sample of J_v^T J_v (position rows, mm), scaled alike."""
    identifiable: IdentifiableSet
    measurement: MeasurementModel


def design(em: ErrorModel, candidates_q: Array, workspace_q: Array,
           measurement: MeasurementModel | str = "point", noise_mm: float = 0.05,
           identifiable: IdentifiableSet | None = None) -> Design:
    """The design of ``candidates_q``: a point's rows divided by ``noise_mm``, a pose's
    whitened by its model's stated noise (``measurement_model("pose", position_noise_mm=...)``)."""
    model = measurement_model(measurement)
    kept = identifiable or analytical_elimination(em, model, 1.0)
    columns = list(kept.indices)
    jac = model.design_jacobian(em, candidates_q, columns=columns)
    weights = model.stated_weights()  # a pose's stated noise; None: unit weights at noise_mm
    jac = jac / noise_mm if weights is None else jac * weights[None, :, None]
    scales = np.sqrt(np.sum(jac**2, axis=(0, 1)) / len(jac))
    scales[scales == 0] = 1.0
    rows = jac / scales
    position = em.jacobian(np.zeros(em.n_parameters), workspace_q, columns=columns) / scales
    workspace = np.einsum("nip,niq->pq", position, position) / len(workspace_q)
    return Design(candidates_q, rows, scales, workspace, kept, model)


def pool_design(em: ErrorModel, n_candidates: int, measurement: MeasurementModel | str = "point",
                seed: int = 0, constraints: Constraints | None = None, noise_mm: float = 0.05,
                n_workspace: int = 500, identifiable: IdentifiableSet | None = None) -> Design:
    """The design :func:`plan_poses` plans on: ``n_candidates`` random poses (seed ``seed``)
    and a workspace sample of ``n_workspace`` (its own seed)."""
    candidates = candidate_poses(em, n_candidates, seed, constraints)
    workspace = candidate_poses(em, n_workspace, seed + 1_000_003, constraints)
    return design(em, candidates, workspace, measurement, noise_mm, identifiable)


def predicted_rms_mm(d: Design, selected: NDArray[np.int_]) -> float:
    """Cramer-Rao RMS position error over the workspace sample for the poses ``selected``."""
    info = np.einsum("nip,niq->pq", d.rows[selected], d.rows[selected])
    try:
        value = float(np.trace(np.linalg.solve(info, d.workspace)))
    except np.linalg.LinAlgError:
        return float("inf")
    s = np.linalg.svd(d.rows[selected].reshape(-1, d.rows.shape[2]), compute_uv=False)
    if s[-1] <= 1e-10 * s[0]:
        return float("inf")
    return float(np.sqrt(max(value, 0.0)))


def set_indices(d: Design, selected: NDArray[np.int_]) -> dict[str, float]:
    """O1..O5 of the poses ``selected``, as the record computes them (the set's own scaling)."""
    jac = d.rows[selected].reshape(-1, d.rows.shape[2])
    norms = np.linalg.norm(jac, axis=0)
    s = np.linalg.svd(jac / np.where(norms > 0, norms, 1.0), compute_uv=False)
    return observability_indices(s, len(selected))


def _log_det_gain(rows: Array, inverse: Array, sign: float) -> Array:
    """log det(I + sign J_c A^-1 J_c^T) for every candidate (-inf where not positive)."""
    g = sign * ((rows @ inverse) @ rows.transpose(0, 2, 1)) + np.eye(rows.shape[1])
    s, logdet = np.linalg.slogdet(g)
    return np.where(s > 0, logdet, -np.inf)


def _trace_gain(rows: Array, inverse: Array, workspace: Array, sign: float) -> Array:
    """Decrease of trace(W A^-1) when J_c^T J_c is added (sign +1) or removed (-1), per candidate:
    trace((I + sign G)^-1 sign H), G = J_c A^-1 J_c^T, H = J_c A^-1 W A^-1 J_c^T (Woodbury)."""
    ra = rows @ inverse
    g = sign * (ra @ rows.transpose(0, 2, 1)) + np.eye(rows.shape[1])
    h = ra @ workspace @ ra.transpose(0, 2, 1)
    try:
        return sign * np.einsum("kii->k", np.linalg.solve(g, h))
    except np.linalg.LinAlgError:  # a pose whose removal leaves A singular: never remove it
        det = np.linalg.det(g)
        safe = np.where(np.abs(det)[:, None, None] > 1e-12, g, np.eye(rows.shape[1]))
        return np.where(np.abs(det) > 1e-12, sign * np.einsum("kii->k", np.linalg.solve(safe, h)), -np.inf)


def _woodbury(inverse: Array, rows_c: Array, sign: float) -> Array:
    """(A + sign J^T J)^-1 from A^-1."""
    aj = inverse @ rows_c.T
    middle = np.eye(rows_c.shape[0]) + sign * rows_c @ aj
    return inverse - sign * aj @ np.linalg.solve(middle, aj.T)


def _gains(d: Design, criterion: str, info: Array, inverse: Array, sign: float,
           which: NDArray[np.int_]) -> Array:
    """Change of the criterion when each pose ``which`` is added (sign +1) or removed (-1)."""
    rows = d.rows[which]
    if criterion == "heldout":
        return _trace_gain(rows, inverse, d.workspace, sign)
    gain = _log_det_gain(rows, inverse, sign)
    if criterion == "o1":
        diag = np.diag(info)
        changed = diag[None, :] + sign * np.sum(rows**2, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = gain - np.sum(np.log(changed) - np.log(diag), axis=1)
    return gain


def _exchange_det(d: Design, m: int, criterion: str, max_iterations: int) -> NDArray[np.int_]:
    """Greedy start, then DETMAX exchange, with rank-r updates (module docstring)."""
    p = d.rows.shape[2]
    ridge = 1e-8 * np.trace(np.einsum("kip,kiq->pq", d.rows, d.rows)) / (len(d.rows) * p)
    info = ridge * np.eye(p)
    inverse = np.eye(p) / ridge
    chosen: list[int] = []
    available = np.ones(len(d.rows), bool)
    updates = 0

    def refresh() -> Array:
        return np.linalg.inv(info)

    for _ in range(m):  # greedy: D-optimal steps (the ridge makes every early set regular)
        pool = np.flatnonzero(available)
        best = int(pool[np.argmax(_log_det_gain(d.rows[pool], inverse, 1.0))])
        chosen.append(best)
        available[best] = False
        info = info + d.rows[best].T @ d.rows[best]
        inverse = _woodbury(inverse, d.rows[best], 1.0)
    info = info - ridge * np.eye(p)
    inverse = refresh()
    for _ in range(max_iterations):
        pool = np.flatnonzero(available)
        added = int(pool[np.argmax(_gains(d, criterion, info, inverse, 1.0, pool))])
        info = info + d.rows[added].T @ d.rows[added]
        inverse = _woodbury(inverse, d.rows[added], 1.0)
        members = np.array(chosen + [added])
        removed = int(members[np.argmax(_gains(d, criterion, info, inverse, -1.0, members))])
        info = info - d.rows[removed].T @ d.rows[removed]
        inverse = _woodbury(inverse, d.rows[removed], -1.0)
        updates += 2
        if updates >= REFRESH:
            inverse, updates = refresh(), 0
        if removed == added:
            break
        chosen.remove(removed)
        chosen.append(added)
        available[added], available[removed] = False, True
    return np.array(chosen)


BOUND_SLACK = 1e-9
"""Relative widening of the O4/O5 upper bound against round-off (its own is ~1e-15)."""
FIRST_EXACT = 32
"""Candidates of the largest bound whose criterion is computed first (the best among them
sets the bar the rest's bounds must reach)."""


def _spectral(criterion: str) -> Callable[[Array], Array]:
    """The criterion from the eigenvalues (K, p) of column-scaled information matrices."""
    def o4(lam: Array) -> Array:
        return lam[:, 0] / np.sqrt(lam[:, -1])

    def o5(lam: Array) -> Array:
        return 1.0 / np.sum(1.0 / np.sqrt(lam), axis=1)

    return o4 if criterion == "o4" else o5


def _scaled_eigenvalues(infos: Array) -> Array:
    diag = np.sqrt(np.einsum("kii->ki", infos))
    lam = np.linalg.eigvalsh(infos / diag[:, :, None] / diag[:, None, :])
    return np.clip(lam, 1e-300, None)


def _spectral_upper_bound(info: Array, rows: Array, criterion: str) -> Array:
    """An upper bound (K,) of O4 or O5 of each candidate set ``info + rows[k]^T rows[k]``, in
    two matrix products over all candidates instead of an eigendecomposition each.

    The diagonal a of Q^T M Q, for the orthonormal eigenvectors Q of the current set's
    scaled matrix and M a candidate set's scaled matrix D (A + J^T J) D, is majorised by
    M's eigenvalues (Schur-Horn): sum a_i^-1/2 <= sum lam_i^-1/2, lam_min <= min a,
    lam_max >= max a, so 1 / sum a^-1/2 >= O5 and min a / sqrt(max a) >= O4. Near the
    optimum a is within a few 1e-4 of lam (one pose among a hundred), so the bound leaves
    few candidates to check. a_i = sum_pq g_p g_q A_pq Q_pi Q_qi + |J (g * Q_i)|^2, g the
    candidate's 1/sqrt(diag)."""
    p = len(info)
    diag = np.sqrt(np.diag(info))
    _, q = np.linalg.eigh(info / diag[:, None] / diag[None, :])
    g = 1.0 / np.sqrt(np.diag(info)[None, :] + np.einsum("kip,kip->kp", rows, rows))
    moments = (info[:, :, None] * q[:, None, :] * q[None, :, :]).reshape(p, p * p)
    a = np.einsum("kqi,kq->ki", (g @ moments).reshape(-1, p, p), g)
    projected = ((rows * g[:, None, :]).reshape(-1, p) @ q).reshape(rows.shape)
    a = np.clip(a + np.einsum("kri,kri->ki", projected, projected), 1e-300, None)
    if criterion == "o4":
        return np.asarray(a.min(axis=1) / np.sqrt(a.max(axis=1)))
    return np.asarray(1.0 / np.sum(1.0 / np.sqrt(a), axis=1))


def _best_addition(info: Array, blocks: Array, rows: Array, pool: NDArray[np.intp], criterion: str) -> int:
    """``pool[np.argmax(...)]`` of the criterion of every ``info + blocks[pool]`` (``blocks[k]``
    = ``rows[k]^T rows[k]``), the same pose to the bit, with an eigendecomposition only of
    the candidates whose upper bound (:func:`_spectral_upper_bound`, widened by 1e-9 for
    round-off) reaches the best exact value: every other candidate is strictly worse."""
    value = _spectral(criterion)
    bound = _spectral_upper_bound(info, rows[pool], criterion) * (1.0 + BOUND_SLACK)
    exact = np.full(len(pool), -np.inf)
    first = np.argsort(-bound, kind="stable")[:FIRST_EXACT]
    exact[first] = value(_scaled_eigenvalues(info[None] + blocks[pool[first]]))
    rest = np.flatnonzero((bound >= exact.max()) & np.isneginf(exact))
    if len(rest):
        exact[rest] = value(_scaled_eigenvalues(info[None] + blocks[pool[rest]]))
    return int(pool[np.argmax(exact)])


def _exchange_spectral(d: Design, start: NDArray[np.int_], criterion: str,
                       max_iterations: int) -> NDArray[np.int_]:
    """DETMAX exchange on O4 or O5, from ``start``: batched eigenvalues of every candidate set."""
    value = _spectral(criterion)
    chosen = list(start)
    available = np.ones(len(d.rows), bool)
    available[chosen] = False
    blocks = np.einsum("kip,kiq->kpq", d.rows, d.rows)
    info = blocks[chosen].sum(axis=0)
    for _ in range(max_iterations):
        pool = np.flatnonzero(available)
        added = _best_addition(info, blocks, d.rows, pool, criterion)
        info = info + blocks[added]
        members = np.array(chosen + [added])
        removed = int(members[np.argmax(value(_scaled_eigenvalues(info[None] - blocks[members])))])
        info = info - blocks[removed]
        if removed == added:
            break
        chosen.remove(removed)
        chosen.append(added)
        available[added], available[removed] = False, True
    return np.array(chosen)


@dataclass(frozen=True)
class Bound:
    """A certified lower bound on trace(W A^-1) over every design of the candidate pool.

    ``weights`` is the approximate design found; ``phi`` = trace(W M(w)^-1) at it and
    ``lower`` = 2 phi - max_i d_i <= phi* (convexity), M(w) = sum_i w_i J_i^T J_i, sum w = 1."""

    weights: Array
    phi: float
    lower: float

    def rms_mm(self, m: int) -> float:
        """No set of ``m`` candidates predicts a held-out RMS below this (mm): an exact design
        of m poses has A = m M(w) with w = 1/m on its poses, so trace(W A^-1) >= phi* / m."""
        return float(np.sqrt(max(self.lower, 0.0) / m))


def design_bound(d: Design, iterations: int = 500) -> Bound:
    """The approximate (continuous) I-optimal design of the pool by the multiplicative
    algorithm w_i <- w_i d_i / phi, d_i = trace(J_i M^-1 W M^-1 J_i^T) (the directional
    derivative; sum_i w_i d_i = phi), from uniform weights, and its convexity bound: phi is
    convex in w, so phi* >= phi(w) + min_i (phi(w) - d_i) = 2 phi(w) - max_i d_i."""
    weights = np.full(len(d.rows), 1.0 / len(d.rows))
    blocks = np.einsum("kip,kiq->kpq", d.rows, d.rows)

    def derivatives(w: Array) -> tuple[float, Array]:
        inverse = np.linalg.inv(np.einsum("k,kpq->pq", w, blocks))
        middle = inverse @ d.workspace @ inverse
        flat = d.rows.reshape(-1, d.rows.shape[2])
        grads = np.sum((flat @ middle) * flat, axis=1).reshape(len(d.rows), -1).sum(axis=1)
        return float(np.trace(d.workspace @ inverse)), grads

    for _ in range(iterations):
        phi, grads = derivatives(weights)
        weights = weights * grads / phi
        weights = weights / weights.sum()
    phi, grads = derivatives(weights)
    return Bound(weights, phi, 2.0 * phi - float(grads.max()))


@dataclass(frozen=True)
class Plan:
    """A planned pose set and how it compares with random sets of the same size."""

    q_rad: Array
    """(M, n) the planned poses, in the candidates' order."""
    selected: NDArray[np.int_]
    criterion: str
    indices: dict[str, float]
    predicted_rms_mm: float
    random_indices: dict[str, Array]
    """O1..O5 of each random set."""
    random_rms_mm: Array
    """Predicted held-out RMS of each random set (inf: it cannot determine every parameter)."""
    identifiable: IdentifiableSet

    @property
    def random_median_rms_mm(self) -> float:
        return float(np.median(self.random_rms_mm))

    @property
    def improvement(self) -> float:
        """1 - planned / median random predicted held-out RMS."""
        return 1.0 - self.predicted_rms_mm / self.random_median_rms_mm


def random_sets(n_candidates: int, m: int, count: int, seed: int) -> list[NDArray[np.int_]]:
    rng = np.random.default_rng([seed, 7])
    return [np.sort(rng.choice(n_candidates, m, replace=False)) for _ in range(count)]


def plan_poses(em: ErrorModel, m: int, criterion: str = "heldout", n_candidates: int = 5000,
               measurement: MeasurementModel | str = "point", seed: int = 0,
               constraints: Constraints | None = None, noise_mm: float = 0.05, n_random: int = 100,
               n_workspace: int = 500) -> Plan:
    """Choose ``m`` of ``n_candidates`` random poses (within the joint limits and
    ``constraints``) by ``criterion``; compare with ``n_random`` random sets of ``m``.

    Args:
        em: The error model of the arm.
        m: How many poses to plan.
        criterion: One of :data:`CRITERIA` (``heldout``: the predicted held-out RMS).
        n_candidates: Random candidate poses to choose from.
        measurement: The instrument's model, or its kind.
        seed: Seed of the candidates and the random sets.
        constraints: Limits on the candidates beyond the joint limits; None: none.
        noise_mm: The instrument's noise (mm, a point's) behind the predicted RMS.
        n_random: Random sets of ``m`` to compare with.
        n_workspace: Workspace poses over which the held-out RMS is predicted.

    Returns:
        The planned poses, their indices and predicted RMS, and those of the random sets.
    """
    if criterion not in CRITERIA:
        raise ParameterError(f"the criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if m > n_candidates:
        raise ParameterError(f"{m} poses cannot be chosen from {n_candidates} candidates")
    model = measurement_model(measurement)
    identifiable = analytical_elimination(em, model, 1.0)
    if model.rows * m <= identifiable.count:
        raise ParameterError(f"{m} poses give {model.rows * m} equations for {identifiable.count} "
                             f"identifiable parameters: plan at least "
                             f"{identifiable.count // model.rows + 1} poses")
    d = pool_design(em, n_candidates, model, seed, constraints, noise_mm, n_workspace, identifiable)
    candidates = d.q_rad
    iterations = 20 * m
    selected = _exchange_det(d, m, criterion if criterion in ("o1", "heldout") else "d-optimal", iterations)
    if criterion in ("o4", "o5"):
        selected = _exchange_spectral(d, selected, criterion, iterations)
    selected = np.sort(selected)
    randoms = random_sets(len(candidates), m, n_random, seed)
    random_indices = [set_indices(d, s) for s in randoms]
    return Plan(
        q_rad=candidates[selected],
        selected=selected,
        criterion=criterion,
        indices=set_indices(d, selected),
        predicted_rms_mm=predicted_rms_mm(d, selected),
        random_indices={k: np.array([r[k] for r in random_indices]) for k in random_indices[0]},
        random_rms_mm=np.array([predicted_rms_mm(d, s) for s in randoms]),
        identifiable=identifiable,
    )
