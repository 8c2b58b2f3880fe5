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
every :data:`REFRESH` updates bounds round-off); the greedy start keeps G_c of every
candidate by that same step once the set determines the parameters. ``o4`` and ``o5``
start from the D-optimal plan and exchange on the eigenvalues of each candidate set: a
Schur-Horn upper bound of every candidate's addition or member's removal (matrix products,
O(p^2) each) leaves an eigendecomposition for the few that can win.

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

    @property
    def limits_anything(self) -> bool:
        """Whether a pose can be refused (else its tool position is not needed)."""
        return self.min_z_mm is not None or self.instrument_range_mm is not None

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
        if constraints.limits_anything:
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
    jac = d.rows[selected].reshape(-1, d.rows.shape[2])
    try:
        value = float(np.trace(np.linalg.solve(jac.T @ jac, d.workspace)))
    except np.linalg.LinAlgError:
        return float("inf")
    s = np.linalg.svd(jac, compute_uv=False)
    if s[-1] <= 1e-10 * s[0]:
        return float("inf")
    return float(np.sqrt(max(value, 0.0)))


def set_indices(d: Design, selected: NDArray[np.int_]) -> dict[str, float]:
    """O1..O5 of the poses ``selected``, as the record computes them (the set's own scaling)."""
    jac = d.rows[selected].reshape(-1, d.rows.shape[2])
    norms = np.linalg.norm(jac, axis=0)
    s = np.linalg.svd(jac / np.where(norms > 0, norms, 1.0), compute_uv=False)
    return observability_indices(s, len(selected))


def _congruence(rows: Array, middle: Array) -> Array:
    """J_c M J_c^T (K, r, r) for every candidate's rows J_c (K, r, p): one matrix product for
    J_c M over all candidates, then r (r + 1) / 2 row products, symmetric by construction."""
    k, r, p = rows.shape
    product = (rows.reshape(-1, p) @ middle).reshape(k, r, p)
    out = np.empty((k, r, r))
    for i in range(r):
        for j in range(i, r):
            out[:, i, j] = out[:, j, i] = np.einsum("kp,kp->k", product[:, i], rows[:, j])
    return out


def _log_det_gain(rows: Array, inverse: Array, sign: float) -> Array:
    """log det(I + sign J_c A^-1 J_c^T) for every candidate (-inf where not positive)."""
    s, logdet = np.linalg.slogdet(sign * _congruence(rows, inverse) + np.eye(rows.shape[1]))
    return np.where(s > 0, logdet, -np.inf)


def _log_det_positive(m: Array) -> Array:
    """log det m_k (K,) of positive definite matrices (K, r, r), by a Cholesky factorisation
    of all of them at once, entry by entry (r small: some twenty array operations for a 3 x 3
    instead of a LAPACK call per matrix); -inf where a pivot is not positive."""
    r = m.shape[1]
    factor: dict[tuple[int, int], Array] = {}
    logdet = np.zeros(len(m))
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(r):
            pivot = m[:, j, j] - sum((factor[j, k] ** 2 for k in range(j)), np.zeros(len(m)))
            logdet += np.log(pivot)
            root = np.sqrt(pivot)
            for i in range(j + 1, r):
                inner = sum((factor[i, k] * factor[j, k] for k in range(j)), np.zeros(len(m)))
                factor[i, j] = (m[:, i, j] - inner) / root
    return np.where(np.isnan(logdet), -np.inf, logdet)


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


def _greedy(d: Design, m: int, ridge: float) -> tuple[list[int], Array]:
    """``m`` D-optimal steps from A = ridge I (the ridge makes every early set regular), and
    A: each adds the candidate of the largest log det(I + G_c), G_c = J_c A^-1 J_c^T, A^-1 by
    Woodbury. While the set has fewer than twice the rows the parameters need, A^-1 is
    dominated by the ridge's 1/ridge and G is computed afresh (O(r p^2) a candidate);
    afterwards it follows A^-1's Woodbury step for every candidate, G_c - (J_c U) M^-1
    (J_c U)^T, U = A^-1 J^T and M = I + J U of the pose added (O(r^2 p))."""
    k, r, p = d.rows.shape
    info = ridge * np.eye(p)
    inverse = np.eye(p) / ridge
    g = _congruence(d.rows, inverse)
    chosen: list[int] = []
    available = np.ones(k, bool)
    for _ in range(m):
        pool = np.flatnonzero(available)
        best = int(pool[np.argmax(_log_det_positive(g + np.eye(r))[pool])])
        chosen.append(best)
        available[best] = False
        rows = d.rows[best]
        info = info + rows.T @ rows
        u = inverse @ rows.T
        middle = np.eye(r) + rows @ u
        inverse = _woodbury(inverse, rows, 1.0)
        if r * len(chosen) < 2 * p:
            g = _congruence(d.rows, inverse)
        else:
            g = g - _congruence((d.rows.reshape(-1, p) @ u).reshape(k, r, r), np.linalg.inv(middle))
    return chosen, info


def _exchange_det(d: Design, m: int, criterion: str, max_iterations: int) -> NDArray[np.int_]:
    """Greedy start, then DETMAX exchange, with rank-r updates (module docstring)."""
    p = d.rows.shape[2]
    ridge = float(1e-8 * np.trace(np.einsum("kip,kiq->pq", d.rows, d.rows)) / (len(d.rows) * p))
    chosen, info = _greedy(d, m, ridge)
    info = info - ridge * np.eye(p)
    available = np.ones(len(d.rows), bool)
    available[chosen] = False
    updates = 0

    def refresh() -> Array:
        return np.asarray(np.linalg.inv(info), dtype=np.float64)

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
FIRST_EXACT = 16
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


@dataclass(frozen=True)
class _Candidates:
    """A pool's rows as the O4/O5 exchange uses them."""

    rows: Array
    """(K, r, p) the design rows J_k."""
    blocks: Array
    """(K, p, p) J_k^T J_k."""
    squares: Array
    """(K, p) the diagonals of ``blocks``."""

    @classmethod
    def of(cls, rows: Array) -> _Candidates:
        return cls(rows, np.einsum("kip,kiq->kpq", rows, rows), np.einsum("kip,kip->kp", rows, rows))


def _spectral_upper_bound(info: Array, rows: Array, squares: Array, criterion: str, sign: float = 1.0,
                          tight: bool = False) -> Array:
    """An upper bound (K,) of O4 or O5 of each candidate set ``info + sign rows[k]^T rows[k]``
    (sign -1: a member's removal; ``squares`` the diagonals of those products), without an
    eigendecomposition of each.

    Schur-Horn: the diagonal a of Q^T M Q, Q orthonormal, is majorised by the eigenvalues
    of M, here a candidate set's scaled matrix D (A + sign J^T J) D: sum a_i^-1/2 <= sum
    lam_i^-1/2, lam_min <= min a, lam_max >= max a, so 1 / sum u^-1/2 >= O5 and min u /
    sqrt(max l) >= O4 for any u >= a >= l > 0. Q, Lambda are the eigenvectors and values of
    the current set's scaled matrix S = D0 A D0, and D = D0 diag(h), h the candidate's change
    of scaling: a_i = (h * Q_i)^T S (h * Q_i) + sign |J D Q_i|^2. ``tight``: a itself, O(p^3)
    per candidate. Otherwise O(p^2): with h = 1 - e (e of the order of one pose in the set),
    a_i = lam_i (1 - 2 sum_p e_p Q_pi^2) + x^T S x + sign |J D Q_i|^2, x = e * Q_i, and
    lam_min |x|^2 <= x^T S x <= lam_max |x|^2. Near the optimum the tight bound is within a
    few 1e-4 of lam, the other a few 1e-4 more. Where a bound cannot be had (a removal that
    empties a column, or u <= 0), it is inf."""
    p = len(info)
    root = np.sqrt(np.diag(info))
    scaled = info / root[:, None] / root[None, :]
    lam, q = np.linalg.eigh(scaled)
    lam = np.clip(lam, 0.0, None)
    kept = 1.0 + squares * (sign / root**2)
    regular = np.all(kept > 0, axis=1)  # a removal may empty a column
    h = 1.0 / np.sqrt(kept if sign > 0 else np.where(regular[:, None], kept, 1.0))
    projected = ((rows * (h / root)[:, None, :]).reshape(-1, p) @ q).reshape(rows.shape)
    added = sign * np.einsum("kri,kri->ki", projected, projected)
    if tight:
        moments = (scaled[:, :, None] * q[:, None, :] * q[None, :, :]).reshape(p, p * p)
        upper = lower = np.einsum("kqi,kq->ki", (h @ moments).reshape(-1, p, p), h) + added
    else:
        e, q_squared = 1.0 - h, q * q
        shifted = added + lam - e @ (2.0 * lam * q_squared)
        upper = shifted + (e * e) @ (lam[-1] * q_squared)
        lower = shifted + (e * e) @ (lam[0] * q_squared) if criterion == "o4" else upper
    regular &= np.all(upper > 0, axis=1)
    everywhere = bool(regular.all())
    upper = upper if everywhere else np.where(regular[:, None], upper, 1.0)
    if criterion == "o4":
        bound = upper.min(axis=1) / np.sqrt(np.clip(lower, 1e-300, None).max(axis=1))
    else:
        bound = 1.0 / np.sum(1.0 / np.sqrt(upper), axis=1)
    return bound if everywhere else np.where(regular, bound, np.inf)


def _best_change(info: Array, pool: _Candidates, which: NDArray[np.intp], criterion: str,
                 sign: float = 1.0) -> int:
    """``which[np.argmax(...)]`` of the criterion of every ``info + sign pool.blocks[which]``
    (sign +1 adds a candidate, -1 removes a member),
    the same pose to the bit, with an eigendecomposition only of the candidates whose upper
    bound (:func:`_spectral_upper_bound`, widened by :data:`BOUND_SLACK` for round-off)
    reaches the best exact value: every other candidate is strictly worse. The O(p^2) bound
    first; where it leaves more than :data:`FIRST_EXACT`, the tight one on those, taken in
    its order, :data:`FIRST_EXACT` at a time, while one can still reach the best so far."""
    value = _spectral(criterion)

    def exact_values(k: NDArray[np.intp]) -> Array:
        return value(_scaled_eigenvalues(info[None] + sign * pool.blocks[which[k]]))

    def bound(rows: slice | NDArray[np.intp], tight: bool) -> Array:
        return _spectral_upper_bound(info, pool.rows[rows], pool.squares[rows], criterion, sign,
                                     tight) * (1.0 + BOUND_SLACK)

    exact = np.full(len(which), -np.inf)
    # most of the pool: the bound of every row, rather than a copy of most rows
    loose = bound(slice(None), False)[which] if 2 * len(which) > len(pool.rows) else bound(which, False)
    first = np.argsort(-loose, kind="stable")[:FIRST_EXACT]
    exact[first] = exact_values(first)
    rest = np.flatnonzero((loose >= exact.max()) & np.isneginf(exact))
    if len(rest) <= FIRST_EXACT:
        if len(rest):
            exact[rest] = exact_values(rest)
        return int(which[np.argmax(exact)])
    tight = bound(which[rest], True)
    order = np.argsort(-tight, kind="stable")
    rest, tight = rest[order], tight[order]
    for start in range(0, len(rest), FIRST_EXACT):
        if tight[start] < exact.max():  # and so are all after it
            break
        exact[rest[start:start + FIRST_EXACT]] = exact_values(rest[start:start + FIRST_EXACT])
    return int(which[np.argmax(exact)])


def _exchange_spectral(d: Design, start: NDArray[np.int_], criterion: str,
                       max_iterations: int) -> NDArray[np.int_]:
    """DETMAX exchange on O4 or O5, from ``start``: the best addition, then the best removal,
    each by :func:`_best_change`."""
    chosen = list(start)
    available = np.ones(len(d.rows), bool)
    available[chosen] = False
    pool = _Candidates.of(d.rows)
    info = pool.blocks[chosen].sum(axis=0)
    for _ in range(max_iterations):
        added = _best_change(info, pool, np.flatnonzero(available), criterion)
        info = info + pool.blocks[added]
        removed = _best_change(info, pool, np.array(chosen + [added]), criterion, -1.0)
        info = info - pool.blocks[removed]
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
    iterations = 20 * m if m < n_candidates else 0  # every candidate chosen: nothing to exchange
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
