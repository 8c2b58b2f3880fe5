"""Gross outliers (blunders) told from the data's own residual distribution, and left out
only when cross-validation agrees.

Real tracker data holds two kinds of large residuals. A *blunder* (a broken beam, a
reflector knocked off its nest, rows of two files pasted together) is one row that no
model of the arm explains. A *model-error tail* (compliance, gear errors: anything no
geometric parameter holds) is legitimate data whose residuals are just wider than a
Gaussian's. Dropping the first helps; dropping the second biases the fit towards the
bulk of the workspace and makes held-out accuracy worse. So:

1. A plain least-squares fit on all rows, then iteratively reweighted least squares on
   its linearisation (the error model is nearly linear at the solution: parameters of a
   few mm and tenths of a degree) with Cauchy weights on the per-pose distance,
   w_i = 1 / (1 + (d_i / (c s))^2), c = 2.3849 (95% efficiency at the normal), s the
   median-based noise level of step 2. Blunders lose their pull on the fit, so they
   cannot mask each other.
2. Standardised distances: u_i = |(I - H_ii)^(-1/2) r_i|, with H_ii the pose's 3x3 block
   of the hat matrix J (J^T J)^-1 J^T. A fit of p parameters to 3N coordinates shrinks
   each residual by its leverage; for isotropic normal noise sigma, u_i / sigma follows a
   chi distribution with 3 degrees of freedom at every N. A pose whose leverage is
   near 1 (its residual says almost nothing about itself: often a pose with 18 in a data
   set) is never a candidate.
3. Candidates: u_i > max(K_N sigma_hat, Q3 + c_K IQR).
   * sigma_hat = median(u) / 1.5382 (the median of chi_3).
   * K_N is the threshold that flags a clean normal row with the probability the
     asymptotic K has, P(chi_3 > K) (1.5e-4 for K = 4.5), once the sampling spread of a
     median of (3N - p)/3 values is accounted for (the residual degrees of freedom):
     with 30 poses, sigma_hat is off by 10% often enough to raise the rate four-fold
     if K were used as it is (K_30 = 4.89 for K = 4.5).
   * The fence Q3 + c_K IQR of the u's themselves (Tukey) rises with residuals whose
     tails are heavier than a Gaussian's, so the tail of the data's own distribution is
     not called a blunder. At the default K = 4.5, c_K = 2.5: 4.34 sigma for normal
     data, below K sigma, so it changes nothing there. For another K the fence moves
     with it, c_K = 2.5 (K - q3) / (4.5 - q3), q3 the upper quartile of chi_3 (2.03):
     a fence of about K sigma for normal data (2.97 sigma at K = 3), so K sets the
     threshold at every K, and PRESS (4.) still keeps a tail that a low K flags. (A
     fixed 2.5 made every K below 4.5 give the same threshold, 4.5 sigma on the real
     UR5: the option did nothing.)
4. The candidates are left out only if all of this holds:
   * the remaining poses still determine every parameter (the same rank test as the
     poses' check in :mod:`identification.determinability`), and are enough for them;
   * leaving them out does not make the leave-one-out prediction error worse. That is
     PRESS, in closed form on the linearisation: a pose in the fit predicts itself
     with residual (I - H_ii)^-1 r_i, a pose left out with its plain residual. Each
     pose's squared error is capped at (3 x the threshold)^2, so a blunder's own error,
     equally huge for both fits, does not decide the comparison; model-error tails,
     within a few thresholds, do.
   Otherwise every row is kept, and the calibration says why.
5. A final plain least-squares fit on the rows kept, warm-started from the robust fit:
   its estimates and covariance are those of a clean data set.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .data import MeasurementSet
from .estimation import CalibrationResult, NominalLinearization, Start, _point_set, fit_data
from .instruments import MeasurementModel, measurement_for
from .kinematic_errors import ErrorModel
from .linalg import hat_blocks, leverage_bounds, lstsq_from_factor, pose_blocks, r_factor, solve_near_identity
from .metrics import median, quantiles
from .redundancy import IdentifiableSet, analytical_elimination, column_scales, dependent_columns
from .threads import single_blas_thread

__all__ = [
    "RobustCalibration",
    "calibrate_robust",
    "robust_fit",
    "CHI3_MEDIAN",
    "DEFAULT_THRESHOLD",
    "chi3_sf",
    "chi_sf",
    "chi_median",
    "small_sample_factor",
    "standardized_distances",
    "outlier_candidates",
    "press",
]

log = logging.getLogger(__name__)

CHI3_MEDIAN = 1.5382
"""Median of the chi distribution with 3 degrees of freedom (:func:`chi_median`)."""

DEFAULT_THRESHOLD = 4.5
"""Outlier threshold K in units of the robust noise level sigma_hat (asymptotic)."""

FENCE_IQR = 2.5
"""The data's own fence at the default threshold: Q3 + FENCE_IQR x IQR of the standardised
distances (:func:`fence_factor` for another threshold)."""

MAX_LEVERAGE = 0.95
"""A pose whose largest leverage eigenvalue exceeds this is never a candidate."""

PRESS_CAP = 3.0
"""Prediction errors are capped at PRESS_CAP x the threshold in the cross-validation."""

_CAUCHY_C = 2.3849
_NOISE_FLOOR_MM = 1e-6
"""Below a nanometre a residual is round-off: noise-free data have no outliers."""


def chi_sf(x: float, k: int) -> float:
    """P(chi_k > x) = Q(k/2, x^2/2), the regularised upper incomplete gamma function, by
    Q(a + 1, z) = Q(a, z) + z^a e^-z / Gamma(a + 1) from Q(1/2, z) = erfc(sqrt z) or
    Q(1, z) = e^-z."""
    z = 0.5 * x * x
    q, a = (math.erfc(math.sqrt(z)), 0.5) if k % 2 else (math.exp(-z), 1.0)
    while a < 0.5 * k - 1e-9:
        if z > 0:
            q += math.exp(a * math.log(z) - z - math.lgamma(a + 1.0))
        a += 1.0
    return q


def chi3_sf(x: float) -> float:
    """P(chi_3 > x) = erfc(x / sqrt 2) + sqrt(2 / pi) x exp(-x^2 / 2)."""
    return chi_sf(x, 3)


def _chi_pdf(x: float, k: int) -> float:
    return math.exp((k - 1) * math.log(x) - 0.5 * x * x - (0.5 * k - 1) * math.log(2.0)
                    - math.lgamma(0.5 * k))


@functools.lru_cache(maxsize=16)
def chi_median(k: int) -> float:
    """Median of the chi distribution with k degrees of freedom, to 4 decimals as reports
    state it (1.5382 for k = 3: a point; 2.3660 for k = 6: a pose)."""
    lo, hi = 0.0, float(k) + 10.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi_sf(mid, k) > 0.5 else (lo, mid)
    return round(0.5 * (lo + hi), 4)


_GH_HALF_NODES = (0.3469641570813559, 1.042945348802751, 1.7452473208141268, 2.458663611172368,
                  3.1890148165533896, 3.9439673506573163, 4.734581334046055, 5.5787388058932015,
                  6.510590157013654, 7.619048541679758)
_GH_HALF_WEIGHTS = (0.2607930634495548, 0.16173933398400003, 0.06150637206397696, 0.013997837447100996,
                    0.0018301031310804924, 0.00012882627996192942, 4.4021210902308646e-06,
                    6.127490259982928e-08, 2.4820623623151797e-10, 1.2578006724379264e-13)
_GH_NODES = np.array([-x for x in reversed(_GH_HALF_NODES)] + list(_GH_HALF_NODES))
_GH_WEIGHTS = np.array(list(reversed(_GH_HALF_WEIGHTS)) + list(_GH_HALF_WEIGHTS))
"""Gauss-Hermite nodes and weights for E[f(Z)], Z standard normal (probabilists', 20 points):
``numpy.polynomial.hermite_e.hermegauss(20)``, the weights divided by their sum, written out
(symmetric about 0): importing numpy.polynomial costs 4 ms of every calibration's start
(issue 22). tests/test_robust.py checks them against it."""


def small_sample_factor(threshold: float, n_effective: float, dof: int = 3) -> float:
    """K_N: the factor whose false-flag rate with a median-based sigma_hat is P(chi_dof > K).

    sigma_hat = median / m of n values (m the chi_dof median) has a relative standard
    deviation of s = 1 / (2 f(m) m sqrt(n)) (the median's asymptotic variance, f the chi
    density at its median), about 0.56 / sqrt(n) for 3 degrees of freedom; it is positive
    and skewed, so it is modelled as log-normal. K_N solves
    E[P(chi_dof > K_N exp(s Z))] = P(chi_dof > K), Z standard normal, by bisection with
    20-point Gauss-Hermite quadrature. Checked by Monte Carlo: the rate is within 1.35x of
    the asymptotic one for n >= 10 (1.06x at n = 100).
    """
    target = chi_sf(threshold, dof)
    median = chi_median(dof)
    rel_sd = 1.0 / (2.0 * _chi_pdf(median, dof) * median * math.sqrt(max(n_effective, 1.0)))
    # Python floats, not numpy scalars: the same doubles, the 1,200 products 1-2 ms faster (issue 22)
    weighted = tuple(zip(_GH_WEIGHTS.tolist(), np.exp(rel_sd * _GH_NODES).tolist()))

    def rate(k: float) -> float:
        return float(sum(w * chi_sf(k * s, dof) for w, s in weighted))

    lo, hi = threshold, 4.0 * threshold
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rate(mid) > target else (lo, mid)
    return hi


def standardized_distances(
    jac: NDArray[np.float64], residuals_mm: NDArray[np.float64], weights: NDArray[np.float64] | None = None,
    factor: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(u, leverage): u_i = |C_ii^(-1/2) r_i| and the largest eigenvalue of the hat block H_ii.

    ``jac`` (m N, p) and ``residuals_mm`` (N, m) are unweighted (whitened by the
    measurement's noise model, mm for a point); ``r`` are the residuals of the fit
    weighted by ``weights`` (N,) (all ones: plain least squares). For that fit
    r = (I - P) y with P = J A J^T W, A = (J^T W J)^-1, so with unit noise the covariance
    of the residuals is (I - P)(I - P)^T, whose m x m block i is

        C_ii = I - w_i (G_i J_i^T + J_i G_i^T) + G_i (J^T W^2 J) G_i^T,   G = J A.

    For equal weights this is I - H_ii; a pose the fit gave almost no weight keeps a
    residual as large as a prediction error, I + J_i A J_i^T, and is not inflated by its
    leverage. A is a pseudo-inverse, so J need not have full rank. The leverage is that
    of the unweighted hat matrix H = J (J^T J)^-1 J^T.

    A comes from the SVD of the triangular factor of W^(1/2) J (:mod:`identification.linalg`),
    ``factor`` if the caller has it, and the blocks are formed a block of poses at a time:
    nothing of size (3N, p) is made.
    """
    u, cov = _distances(jac, residuals_mm, weights, factor)
    return u, _leverage(jac, cov, weights is not None)


def _distances(
    jac: NDArray[np.float64], residuals_mm: NDArray[np.float64], weights: NDArray[np.float64] | None,
    factor: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """u of :func:`standardized_distances`, and the covariance blocks C_ii (N, m, m)."""
    n, rows = residuals_mm.shape
    w = np.ones(n) if weights is None else np.asarray(weights, float)
    w3 = np.repeat(w, rows)
    if factor is None:
        factor = r_factor(jac, row_weights=None if weights is None else np.sqrt(w3))
    _, s, vt = np.linalg.svd(factor)
    keep = s > 1e-12 * s[0]
    a = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    m = np.zeros((jac.shape[1], jac.shape[1]))
    for block in pose_blocks(n):
        part = slice(rows * block.start, rows * block.stop)
        m += (jac[part] * (w3[part] ** 2)[:, None]).T @ jac[part]
    cov = np.empty((n, rows, rows))
    eye = np.eye(rows)
    for block in pose_blocks(n):
        jb = jac[rows * block.start: rows * block.stop]
        gb = (jb @ a).reshape(-1, rows, jac.shape[1])
        jb = jb.reshape(-1, rows, jac.shape[1])
        p_ii = w[block, None, None] * (gb @ jb.transpose(0, 2, 1))
        cov[block] = eye - p_ii - p_ii.transpose(0, 2, 1) + gb @ m @ gb.transpose(0, 2, 1)
    # u_i^2 = r_i^T C_ii^-1 r_i where no eigenvalue of C_ii is below 1e-12 (all of them
    # but near-singular blocks, found by a bound): a small solve, not an eigendecomposition.
    u = np.empty(n)
    regular = _smallest_eigenvalue_above(cov, 1e-12)
    solved = solve_near_identity(cov[regular], residuals_mm[regular])
    u[regular] = np.sqrt(np.maximum(np.sum(residuals_mm[regular] * solved, axis=1), 0.0))
    if not regular.all():
        values, vectors = np.linalg.eigh(cov[~regular])
        coords = np.einsum("nji,nj->ni", vectors, residuals_mm[~regular])
        u[~regular] = np.linalg.norm(coords / np.sqrt(np.maximum(values, 1e-12)), axis=1)
    return u, cov


def _leverage(jac: NDArray[np.float64], cov: NDArray[np.float64], weighted: bool) -> NDArray[np.float64]:
    """The largest eigenvalue of each pose's block of the unweighted hat matrix: I - C_ii for
    a fit without weights, else from J's own factor."""
    rows = cov.shape[1]
    hat = np.eye(rows) - cov if not weighted else hat_blocks(jac, r_factor(jac), rows=rows)
    return np.asarray(np.linalg.eigvalsh(hat)[:, -1], dtype=np.float64)


def _judged_distances(
    jac: NDArray[np.float64], residuals_mm: NDArray[np.float64], weights: NDArray[np.float64],
    factor: NDArray[np.float64] | None, scaled_singular_values: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`standardized_distances` for :func:`robust_fit`, whose leverages only decide which
    poses are judged (at most ``MAX_LEVERAGE``): where every pose's upper bound
    (:func:`identification.linalg.leverage_bounds`, from the singular values of the column-
    scaled J) is at most that, the bounds (the same poses judged), else the leverages: only
    ``<= MAX_LEVERAGE`` may be asked of them, never their values."""
    u, cov = _distances(jac, residuals_mm, weights, factor)
    bounds = leverage_bounds(jac, column_scales(jac), scaled_singular_values, residuals_mm.shape[1])
    if np.all(bounds <= MAX_LEVERAGE):
        return u, bounds
    return u, _leverage(jac, cov, True)


def _smallest_eigenvalue_above(blocks: NDArray[np.float64], tol: float) -> NDArray[np.bool_]:
    """(N,) whether each symmetric block's smallest eigenvalue exceeds ``tol``.

    With D = I - block, lambda_min = 1 - lambda_max(D) >= 1 - ||D||_F (Weyl): the bound
    settles almost every block; the rest get their eigenvalues.
    """
    size = blocks.shape[-1]
    out = np.linalg.norm((np.eye(size) - blocks).reshape(len(blocks), size * size), axis=1) < 1.0 - tol
    unsure = np.flatnonzero(~out)
    if unsure.size:
        out[unsure] = np.linalg.eigvalsh(blocks[unsure])[:, 0] > tol
    return out


@dataclass(frozen=True, eq=False)
class Candidates:
    """The rows a robust fit puts beyond the outlier threshold, with the threshold and what it was made of."""

    rows: NDArray[np.intp]
    """Indices of the rows beyond the threshold."""
    sigma_hat_mm: float
    threshold_mm: float
    factor: float
    """K_N."""
    fence_mm: float


@functools.lru_cache(maxsize=32)
def _chi_quantile(p: float, k: int) -> float:
    """x with P(chi_k <= x) = p, by bisection."""
    lo, hi = 0.0, float(k) + 10.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if 1.0 - chi_sf(mid, k) < p else (lo, mid)
    return 0.5 * (lo + hi)


def fence_factor(threshold: float, dof: int = 3) -> float:
    """c_K of the fence Q3 + c_K IQR (module docstring, 3): FENCE_IQR at the default
    threshold, scaled with the threshold's distance above chi_dof's upper quartile q3, so
    that for normal data the fence sits near K sigma; never below 0 (the fence at Q3)."""
    q3 = _chi_quantile(0.75, dof)
    return max(FENCE_IQR * (threshold - q3) / (DEFAULT_THRESHOLD - q3), 0.0)


def outlier_candidates(
    u: NDArray[np.float64], leverage: NDArray[np.float64], n_parameters: int,
    threshold: float = DEFAULT_THRESHOLD, dof: int = 3,
) -> Candidates:
    """Rows whose standardised distance exceeds max(K_N sigma_hat, Q3 + c_K IQR) (c_K:
    :func:`fence_factor`); ``dof`` is the rows per pose (chi_dof for clean normal data)."""
    judged = leverage <= MAX_LEVERAGE
    pool = u[judged] if judged.any() else u
    sigma_hat = max(float(median(pool)) / chi_median(dof), _NOISE_FLOOR_MM)
    n_effective = max((dof * len(u) - n_parameters) / dof, 1.0)
    factor = small_sample_factor(threshold, n_effective, dof)
    q1, q3 = quantiles(pool, [0.25, 0.75])
    fence = float(q3 + fence_factor(threshold, dof) * (q3 - q1))
    limit = max(factor * sigma_hat, fence)
    rows = np.flatnonzero((u > limit) & judged)
    return Candidates(rows, sigma_hat, float(limit), factor, fence)


def press(jac: NDArray[np.float64], residuals_mm: NDArray[np.float64], fitted: NDArray[np.bool_],
          factor: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Squared leave-one-out prediction errors (N,) of a linear fit on the rows ``fitted``.

    The linear model residual = J delta is fitted on the poses where ``fitted`` is
    True; a fitted pose's leave-one-out error is (I - H_ii)^-1 e_i (exact for linear
    least squares), a pose outside the fit's is its plain prediction error e_i. A pose
    whose own leverage is 1 cannot be predicted from the others: inf.

    ``factor``, if given, is the triangular factor of [J r] over the fitted rows
    (:func:`identification.linalg.r_factor`), computed here otherwise.
    """
    n, m = residuals_mm.shape
    p = jac.shape[1]
    if factor is None:
        factor = r_factor(jac, residuals_mm.ravel(), row_weights=np.repeat(fitted, m).astype(float))
    delta = lstsq_from_factor(factor, m * int(fitted.sum()))
    e = residuals_mm - (jac @ delta).reshape(n, m)
    inside = np.flatnonzero(fitted)
    every = len(inside) == n  # then no copy of the rows inside (the candidates' trial: 100,000 poses)
    hat = hat_blocks(jac, factor[:p, :p], rows=m)
    rest = np.subtract(np.eye(m), hat if every else hat[inside], out=hat if every else None)
    out = np.sum(e**2, axis=1)
    ok = _smallest_eigenvalue_above(rest, 1e-9)
    if ok.all():
        out[inside] = np.sum(solve_near_identity(rest, e if every else e[inside]) ** 2, axis=1)
        return out
    loo = solve_near_identity(rest[ok], e[inside[ok]])
    out[inside] = np.inf
    out[inside[ok]] = np.sum(loo**2, axis=1)
    return out


@dataclass(frozen=True)
class RobustCalibration:
    """The final fit, which rows were left out and why, or why none were."""

    result: CalibrationResult
    outliers: tuple[int, ...]
    """Indices (0-based) of the poses left out."""
    outlier_distances_mm: tuple[float, ...]
    """Their distance to the robust fit's prediction."""
    sigma_hat_mm: float
    threshold_mm: float
    kept_candidates: tuple[int, ...] = ()
    """Poses beyond the threshold that were kept (see ``decision``)."""
    decision: str = ""
    """Why the candidates were left out or kept, with the cross-validated errors."""
    press_rms_mm: tuple[float, float] | None = None
    """Capped leave-one-out RMS prediction error keeping every row, and leaving out
    the candidates (None when there were no candidates)."""


def _cauchy_irls(
    jac: NDArray[np.float64], residuals_mm: NDArray[np.float64], rounds: int = 20
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Residuals (N, m) and weights (N,) of the Cauchy-reweighted linear fit residual = J delta."""
    e, weights, _ = _cauchy_irls_factored(jac, residuals_mm, rounds)
    return e, weights


def _cauchy_irls_factored(
    jac: NDArray[np.float64], residuals_mm: NDArray[np.float64], rounds: int = 20
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """:func:`_cauchy_irls`, and the triangular factor of W^(1/2) J for the weights returned
    (None if no round was needed: all weights 1), for :func:`standardized_distances`."""
    n, m = residuals_mm.shape
    e = residuals_mm
    weights = np.ones(n)
    factor = None
    for _ in range(rounds):
        d = np.linalg.norm(e, axis=1)
        scale = _CAUCHY_C * max(float(median(d)) / chi_median(m), _NOISE_FLOOR_MM)
        new_weights = 1.0 / (1.0 + (d / scale) ** 2)
        if np.max(np.abs(new_weights - weights)) < 1e-3:
            break
        weights = new_weights
        root = np.repeat(np.sqrt(weights), m)
        augmented = r_factor(jac, residuals_mm.ravel(), row_weights=root)
        delta = lstsq_from_factor(augmented, len(root))
        e = residuals_mm - (jac @ delta).reshape(n, m)
        factor = augmented[:-1, :-1]  # R of [W^(1/2) J  W^(1/2) r]: its first p columns are J's
    return e, weights, factor


SIGNIFICANCE = 2.0
"""Candidates are left out only if the capped PRESS drops by this many standard errors."""


def _prefixes(k: int) -> list[int]:
    """1, 2, 4, ... up to k, and k: how many of the worst candidates to try leaving out."""
    out = [1]
    while out[-1] * 2 < k:
        out.append(out[-1] * 2)
    return sorted(set(out + [k]))


@single_blas_thread
def calibrate_robust(
    em: ErrorModel,
    q_rad: ArrayLike,
    measured_mm: ArrayLike,
    identifiable: IdentifiableSet | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> RobustCalibration:
    """Calibrate point data (N, 3) with gross outliers detected and excluded (module docstring)."""
    return robust_fit(em, _point_set(em, q_rad, measured_mm), "point", identifiable, threshold)


WARM_START_DAMPING = 1e-10
"""The solver's first lambda from a start already at the minimum."""


def first_damping(start: CalibrationResult | Start | None) -> float | None:
    """The solver's first lambda from ``start``: small from a fit (already at its minimum),
    the solver's own from the nominal arm or an estimate."""
    return WARM_START_DAMPING if isinstance(start, CalibrationResult) else None


def whitened_residuals(fit: CalibrationResult, data: MeasurementSet) -> NDArray[np.float64]:
    """The fit's residuals in the measurement's whitened units (N, m): mm for a point."""
    w = fit.measurement.whitening(data)
    return fit.residuals if w is None else np.einsum("nij,nj->ni", w, fit.residuals)


@single_blas_thread
def robust_fit(
    em: ErrorModel,
    data: MeasurementSet,
    measurement: MeasurementModel | str | None = None,
    identifiable: IdentifiableSet | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    start: CalibrationResult | Start | None = None,
    nominal: NominalLinearization | None = None,
    fitted: tuple[CalibrationResult, NDArray[np.float64]] | None = None,
) -> RobustCalibration:
    """Calibrate ``data`` through ``measurement`` with blunders detected and excluded.

    Distances and thresholds are in the measurement's whitened units: mm for a point.
    ``start``: a fit of all rows with the same identifiable set to start from (the model
    selection's), so the first fit takes an iteration or two; or an estimate to start
    from (:class:`~identification.estimation.Start`). ``nominal``: the rows' linearisation
    at the registered nominal arm, for the first fit from nominal (:func:`fit_data`).
    ``fitted``: that first fit and its whitened Jacobian, if the caller has made it (the
    on-axis test's): it is not made again.
    """
    model = measurement_for(em, data, measurement)
    identifiable = identifiable or analytical_elimination(em, model)
    fit, jac = fitted or fit_data(em, data, model, identifiable, start=start, damping=first_damping(start),
                                  nominal=nominal)
    residuals = whitened_residuals(fit, data)
    log.info("outliers: reweighting %d poses (Cauchy, on the linearisation)", len(data))
    robust, weights, irls_factor = _cauchy_irls_factored(jac, residuals)
    u, leverage_or_bound = _judged_distances(jac, robust, weights, irls_factor, fit.singular_values)
    found = outlier_candidates(u, leverage_or_bound, jac.shape[1], threshold, model.rows)
    if len(found.rows) == 0:
        return RobustCalibration(fit, (), (), found.sigma_hat_mm, found.threshold_mm,
                                 decision="no row beyond the threshold")
    order = found.rows[np.argsort(-u[found.rows])]
    trial = _leave_out_trial(jac, residuals, found, order, leverage_or_bound <= MAX_LEVERAGE)
    unit = model.distance_unit
    if trial.size == 0:
        reason = trial.reason or (
            f"leaving them out does not lower the leave-one-out prediction error "
            f"significantly ({trial.press_rms[0]:.4g} {unit} with every row): they look "
            "like the data's own tail, not blunders")
        return RobustCalibration(fit, (), (), found.sigma_hat_mm, found.threshold_mm,
                                 kept_candidates=tuple(int(i) for i in found.rows),
                                 decision=f"kept: {reason}", press_rms_mm=trial.press_rms)
    dropped = np.sort(order[:trial.size])
    keep = np.ones(len(data), bool)
    keep[dropped] = False
    log.info("outliers: leaving out %d rows, refitting", len(dropped))
    final, _ = fit_data(em, data.subset(keep), model, identifiable, start=fit)
    distances = np.linalg.norm(robust, axis=1)
    return RobustCalibration(
        result=final,
        outliers=tuple(int(i) for i in dropped),
        outlier_distances_mm=tuple(float(distances[i]) for i in dropped),
        sigma_hat_mm=found.sigma_hat_mm,
        threshold_mm=found.threshold_mm,
        kept_candidates=tuple(int(i) for i in np.sort(order[trial.size:])),
        decision=(f"left out: the leave-one-out prediction error drops from {trial.press_rms[0]:.4g} to "
                  f"{trial.press_rms[1]:.4g} {unit} without them, and the remaining poses determine every "
                  "parameter"),
        press_rms_mm=trial.press_rms,
    )


class _Trial(NamedTuple):
    """What leaving out the first candidates gains (:func:`_leave_out_trial`)."""

    size: int
    """How many of the candidates, in order, to leave out (0: none)."""
    press_rms: tuple[float, float]
    """Leave-one-out prediction RMS with every row, and without those."""
    reason: str | None
    """Why the candidates cannot be left out (:func:`_why_keep_all`), or None."""


def _leave_out_trial(jac: NDArray[np.float64], residuals: NDArray[np.float64], found: Candidates,
                     order: NDArray[np.intp], judged: NDArray[np.bool_]) -> _Trial:
    """The number of candidates (in ``order``, the farthest first) whose leaving out lowers
    the PRESS of the ``judged`` rows (capped at ``PRESS_CAP`` thresholds) the most, and
    significantly; the prefixes tried are :func:`_prefixes`."""
    (n, m), n_unknowns = residuals.shape, jac.shape[1]
    cap = PRESS_CAP * found.threshold_mm
    # Every subset tried keeps all rows but some candidates: factor the rest once, and
    # each subset's [J r] is that factor continued with its candidates' rows.
    candidate = np.zeros(n, bool)
    candidate[found.rows] = True
    candidate_rows = np.repeat(candidate, m)
    y = residuals.ravel()
    base = r_factor(jac, y, row_weights=(~candidate_rows).astype(float))

    def factor(keep: NDArray[np.bool_]) -> NDArray[np.float64]:
        rows = np.repeat(keep & candidate, m)
        return r_factor(jac[rows], y[rows], start=base)

    log.info("outliers: %d candidates beyond %.3g; cross-validating", len(found.rows), found.threshold_mm)
    all_rows = np.ones(n, bool)
    every = np.minimum(press(jac, residuals, all_rows, factor(all_rows)), cap**2)[judged]
    best, best_loss, reason = 0, float(every.mean()), None
    for size in _prefixes(len(order)):
        keep = np.ones(n, bool)
        keep[order[:size]] = False
        subset = factor(keep)
        reason = _why_keep_all(subset[:-1, :-1], keep, n_unknowns, m)
        if reason is not None:
            break
        loss = np.minimum(press(jac, residuals, keep, subset), cap**2)[judged]
        gain = every - loss
        significant = gain.mean() > SIGNIFICANCE * gain.std(ddof=1) / np.sqrt(len(gain))
        if significant and loss.mean() < best_loss:
            best, best_loss = size, float(loss.mean())
    return _Trial(best, (float(np.sqrt(every.mean())), float(np.sqrt(best_loss))), reason)


def _why_keep_all(jac_factor: NDArray[np.float64], keep: NDArray[np.bool_], n_parameters: int,
                  rows: int = 3) -> str | None:
    """Why the candidates cannot be left out (too few poses, or a parameter lost), or None.

    ``jac_factor`` is the triangular factor of J over the rows kept: its columns are
    dependent exactly when those of J are.
    """
    n_left = int(keep.sum())
    if rows * n_left <= n_parameters:
        return (f"the {n_left} remaining poses would give {rows * n_left} equations for "
                f"{n_parameters} parameters")
    if len(dependent_columns(jac_factor)):
        return "without them the remaining poses would not determine every parameter"
    return None
