"""A Gaussian process over the physical model's residual: what no joint term explains.

The residual r(q) = measured - predicted tool position (mm, robot base frame, x, y, z)
of a physical model's fit is taken as three independent draws of one zero-mean Gaussian
process on the joint angles q (rad), with an anisotropic Matern 5/2 kernel and white
noise (Rasmussen & Williams 2006, eq. 4.17 and 5.1):

    k(q, q') = s^2 (1 + sqrt(5) d + 5/3 d^2) exp(-sqrt(5) d),
    d^2 = sum_i ((q_i - q'_i) / l_i)^2,  observed with noise of variance n^2.

The length scales l_i (rad) say which joints carry the residual (a joint with l_i of
100 rad does not). s, n and l are chosen by maximum marginal likelihood (scikit-learn's
``GaussianProcessRegressor``'s fit in numpy and scipy, without importing it: 1 s;
L-BFGS-B from a fixed start, on a seeded sample of at
most :data:`ML_MAX_ROWS` rows: the optimisation is O(N^3) per step).

With K the kernel matrix of the N training poses Q and R their residuals (N, 3), the
prediction at q* is (R&W Algorithm 2.1)

    mean(q*) = k*^T alpha,             alpha = (K + n^2 I)^-1 R   (1/mm),
    var(q*)  = s^2 - k*^T (K + n^2 I)^-1 k*   (mm^2, each coordinate, the latent f).

:class:`ResidualGP` holds Q, l, s, n and alpha, which is what model.json stores: the
mean is evaluated with numpy, without scikit-learn and without refitting; the variance
refactors K + n^2 I once (Cholesky). The variance grows from the noise-limited value at
the training poses to s^2 far from them: the GP says where it has no data.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

from ..threads import single_blas_thread

__all__ = ["ResidualGP", "fit_residual_gp", "fit_in_blas_scope", "load_scipy", "matern52", "ML_MAX_ROWS",
           "GP_MAX_ROWS"]

Array = NDArray[np.float64]

ML_MAX_ROWS = 150
"""The marginal likelihood is maximised on a seeded sample of at most this many rows
(150 rows: about 0.2 s on one core). On the UR5's 500 poses, 100, 150 and 200 rows
give 0.0829, 0.0827 and 0.0821 mm held-out; the 1000-pose calibration takes 2.8 s
with 150 rows and 4.1 s with 200 (two busy cores)."""
GP_MAX_ROWS = 2000
"""The GP conditions on at most this many rows (seeded sample): K is N x N."""
KERNEL_BLOCK_ENTRIES = 65_536
"""Kernel entries per block of :func:`matern52` (rows of ``a`` times len(b)): 0.5 MB arrays."""
PREDICT_CHUNK_ROWS = 4096
"""Predictions are made this many poses at a time at most (:func:`_row_chunks`)."""
ML_MAX_ITERATIONS = 40
"""L-BFGS-B iterations of the marginal-likelihood search (60 gives the same UR5 fit)."""
JITTER_MM2 = 1e-10
"""Added to K's diagonal for the Cholesky factor (scikit-learn's ``alpha``), mm^2."""
LENGTH_BOUNDS_RAD = (1e-2, 1e2)
"""Length scales from 0.6 deg (finer than any transmission error) to 100 rad (no effect)."""


def matern52(a_rad: Array, b_rad: Array, length_scales_rad: Array, signal_std_mm: float) -> Array:
    """k(a_i, b_j) (len(a), len(b)), mm^2: the Matern 5/2 kernel of the module docstring.

    d^2 is summed joint by joint into one array: the same sum to the bit as
    ``np.sum(diff * diff, axis=2)`` (numpy adds fewer than 8 terms in order) at a quarter
    of the time and a sixth of the memory; 8 joints or more take numpy's pairwise sum. The
    rows of ``a`` are taken :data:`KERNEL_BLOCK_ENTRIES` kernel entries at a time, so that
    the block's arrays stay in cache (each entry's operations are those of the whole
    product, so the same bits; a quarter less time on 2,000 poses, issue 22)."""
    out = np.empty((len(a_rad), len(b_rad)))
    step = _rows_per_block(len(b_rad))
    for start in range(0, len(a_rad), step):
        rows = slice(start, start + step)
        _matern52_of_squared(_squared_distances(a_rad[rows], b_rad, length_scales_rad), signal_std_mm,
                             out[rows])
    return out


def _rows_per_block(n_columns: int) -> int:
    """Rows of a kernel block of :data:`KERNEL_BLOCK_ENTRIES` entries (at least one)."""
    return max(1, KERNEL_BLOCK_ENTRIES // max(n_columns, 1))


def _squared_distances(a_rad: Array, b_rad: Array, length_scales_rad: Array) -> Array:
    """d^2 (len(a), len(b)) of the module docstring (:func:`matern52`)."""
    if a_rad.shape[1] >= 8:
        diff = (a_rad[:, None, :] - b_rad[None, :, :]) / length_scales_rad
        return np.asarray(np.sum(diff * diff, axis=2))
    squared = np.zeros((len(a_rad), len(b_rad)))
    step = np.empty_like(squared)
    for k in range(a_rad.shape[1]):
        np.subtract(a_rad[:, k, None], b_rad[None, :, k], out=step)
        step /= length_scales_rad[k]
        squared += np.multiply(step, step, out=step)
    return squared


def symmetric_matern52(x_rad: Array, length_scales_rad: Array, signal_std_mm: float) -> Array:
    """``matern52(x_rad, x_rad, ...)`` to the bit at a little over half the work: k(a, b) is
    k(b, a) exactly (a - b is -(b - a) in floating point), so the kernel is computed up to the
    diagonal, rows of at most :data:`KERNEL_BLOCK_ENTRIES` entries at a time as in
    :func:`matern52` (each entry's operations are those of the whole product; tested), and
    mirrored. The GP's fold fits on 2,000 rows spent a quarter of the cross-validation's time
    here (issue 22)."""
    n = len(x_rad)
    out = np.empty((n, n))
    step = _rows_per_block(n)
    for start in range(0, n, step):
        stop = min(n, start + step)
        block = out[start:stop, :stop]
        _matern52_of_squared(_squared_distances(x_rad[start:stop], x_rad[:stop], length_scales_rad),
                             signal_std_mm, block)
        out[:start, start:stop] = block[:, :start].T
    return out


def _matern52_of_squared(squared: Array, signal_std_mm: float, out: Array) -> Array:
    """s^2 (1 + d + d^2 / 3) exp(-d), d = sqrt(5 squared), into ``out``, operation for
    operation (so to the bit), ``squared`` overwritten: three arrays instead of seven."""
    d = np.sqrt(np.multiply(squared, 5.0, out=squared), out=squared)
    np.add(d, 1.0, out=out)
    quadratic = np.multiply(d, d)
    quadratic /= 3.0
    out += quadratic
    out *= signal_std_mm**2
    out *= np.exp(np.negative(d, out=d), out=d)
    return out


@dataclass(frozen=True, eq=False)
class ResidualGP:
    """A fitted GP over a physical model's residual (module docstring); positions in the
    robot base frame, mm; joints in rad."""

    inputs_rad: Array
    """(N, n) the training poses' joint angles."""
    length_scales_rad: Array
    """(n,) one per joint."""
    signal_std_mm: float
    noise_std_mm: float
    """The white noise's standard deviation per coordinate: the scatter the GP leaves."""
    alpha_per_mm: Array
    """(N, 3) (K + n^2 I)^-1 R."""

    @property
    def n_joints(self) -> int:
        return int(self.inputs_rad.shape[1])

    @cached_property
    def _cholesky(self) -> Array:
        """The lower factor of K + n^2 I: LAPACK's, as numpy's ``cholesky`` (the same bits) without
        its copies (on 2,000 rows, a tenth of its time)."""
        from scipy.linalg import cholesky

        k = symmetric_matern52(self.inputs_rad, self.length_scales_rad, self.signal_std_mm)
        k[np.diag_indices_from(k)] += self.noise_std_mm**2 + JITTER_MM2
        return np.asarray(cholesky(k, lower=True, overwrite_a=True, check_finite=False), float)

    def mean_mm(self, q_rad: Array) -> Array:
        """(M, 3) the predicted residual (measured - physical model), mm, base frame."""
        q = np.asarray(q_rad, float)
        parts = [matern52(q[rows], self.inputs_rad, self.length_scales_rad, self.signal_std_mm)
                 @ self.alpha_per_mm for rows in _row_chunks(len(q))]
        return np.asarray(parts[0] if len(parts) == 1 else np.concatenate(parts))

    def variance_mm2(self, q_rad: Array) -> Array:
        """(M,) the latent residual's variance per coordinate, mm^2 (no white noise)."""
        from scipy.linalg import solve_triangular

        k_star = matern52(self.inputs_rad, np.asarray(q_rad, float), self.length_scales_rad,
                          self.signal_std_mm)
        v = solve_triangular(self._cholesky, k_star, lower=True)
        return np.asarray(np.maximum(self.signal_std_mm**2 - np.sum(v * v, axis=0), 0.0))

    def to_json(self) -> dict[str, Any]:
        """model.json's ``residual_gp`` (:mod:`identification.calibrated_model`)."""
        return {"kernel": "matern52", "frame": "base", "inputs_rad": self.inputs_rad.tolist(),
                "length_scales_rad": self.length_scales_rad.tolist(), "signal_std_mm": self.signal_std_mm,
                "noise_std_mm": self.noise_std_mm, "alpha_per_mm": self.alpha_per_mm.tolist()}

    @classmethod
    def from_json(cls, content: Any, n_joints: int) -> ResidualGP:
        """The GP of :meth:`to_json`; a :class:`ParameterError` says which entry is wrong."""
        kind = (content.get("kernel"), content.get("frame")) if isinstance(content, dict) else None
        if kind != ("matern52", "base"):
            raise ParameterError("must be {kernel: 'matern52', frame: 'base', inputs_rad, length_scales_rad, "
                                 "signal_std_mm, noise_std_mm, alpha_per_mm}")
        try:
            inputs = np.array(content["inputs_rad"], float).reshape(-1, n_joints)
            gp = cls(inputs, np.array(content["length_scales_rad"], float).reshape(n_joints),
                     float(content["signal_std_mm"]), float(content["noise_std_mm"]),
                     np.array(content["alpha_per_mm"], float).reshape(len(inputs), 3))
        except (KeyError, TypeError, ValueError) as err:
            raise ParameterError(f"inputs_rad must be N x {n_joints}, length_scales_rad {n_joints} numbers, "
                                 f"alpha_per_mm N x 3 ({err.__class__.__name__}: {err})") from err
        values = (gp.inputs_rad, gp.length_scales_rad, gp.alpha_per_mm, gp.signal_std_mm, gp.noise_std_mm)
        if not all(np.all(np.isfinite(v)) for v in values) or np.any(gp.length_scales_rad <= 0):
            raise ParameterError("holds a value that is not finite, or a length scale that is not positive")
        return gp


def _row_chunks(n: int) -> list[slice]:
    """Rows 0..n in near-equal chunks of at most :data:`PREDICT_CHUNK_ROWS` (one chunk up to
    there), for :meth:`ResidualGP.mean_mm`: the (chunk, N) kernel instead of (n, N), 16 GB
    for a million poses on 2,000. Every chunk has at least half that many rows: a product
    of one row is computed otherwise (not the same bits; chunks of 2 rows or more are, as
    tested). Not the variance: the triangular solve of a chunk is not the same bits."""
    count = max(1, -(-n // PREDICT_CHUNK_ROWS))
    edges = np.linspace(0, n, count + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def fit_residual_gp(q_rad: Array, residual_mm: Array, seed: int = 0,
                    noise_std_mm: float | None = None) -> ResidualGP:
    """The GP over ``residual_mm`` (N, 3), measured - predicted, at ``q_rad`` (N, n), rad.

    Hyperparameters by marginal likelihood on at most :data:`ML_MAX_ROWS` rows (seeded by
    ``seed``), started at a fifth of each joint's range in the data; ``noise_std_mm`` fixes
    the noise instead of fitting it. The GP then conditions on at most
    :data:`GP_MAX_ROWS` rows."""
    load_scipy()
    return _fit(np.asarray(q_rad, float), np.asarray(residual_mm, float), seed, noise_std_mm)


def load_scipy() -> None:
    """Import what a GP fit uses from scipy: before a BLAS limit begins, which holds only for
    the libraries loaded by then (a first import of scipy's may load more)."""
    import scipy.linalg  # noqa: F401
    import scipy.optimize  # noqa: F401


@single_blas_thread
def _fit(q: Array, r: Array, seed: int, noise_std_mm: float | None) -> ResidualGP:
    """:func:`fit_residual_gp` with one BLAS thread."""
    return fit_in_blas_scope(q, r, seed, noise_std_mm)


def fit_in_blas_scope(q: Array, r: Array, seed: int, noise_std_mm: float | None = None) -> ResidualGP:
    """:func:`fit_residual_gp` of float arrays for a caller that has loaded scipy
    (:func:`load_scipy`) and limited the BLAS threads itself: from worker threads, which must
    not each set and restore the process's limit."""
    from scipy.linalg import cho_solve

    rng = np.random.default_rng(seed)
    sample = _sample(len(q), ML_MAX_ROWS, rng)
    signal_var, length_scales, noise_var = _maximum_likelihood(q[sample], r[sample], q, r, noise_std_mm)
    rows = _sample(len(q), GP_MAX_ROWS, rng)
    gp = ResidualGP(q[rows], length_scales, float(np.sqrt(signal_var)), float(np.sqrt(noise_var)),
                    np.zeros((len(rows), 3)))
    alpha = cho_solve((gp._cholesky, True), r[rows])
    return ResidualGP(gp.inputs_rad, length_scales, gp.signal_std_mm, gp.noise_std_mm, alpha)


def _sample(n: int, most: int, rng: np.random.Generator) -> NDArray[np.intp]:
    return np.arange(n) if n <= most else np.sort(rng.choice(n, most, replace=False))


def _maximum_likelihood(x: Array, y: Array, q: Array, r: Array,
                        noise_std_mm: float | None) -> tuple[float, Array, float]:
    """(s^2 mm^2, l (n,) rad, n^2 mm^2) maximising the log marginal likelihood of the rows
    ``x``, ``y`` (R&W eq. 5.8 and 5.9), started and bounded from all rows ``q``, ``r``.

    This is scikit-learn's ``GaussianProcessRegressor(C * Matern(nu=2.5) + White)`` fit (the
    same theta = log hyperparameters, start, bounds and L-BFGS-B call; its likelihood and
    gradient to round-off, tested against it) without importing scikit-learn (about 1 s)."""
    variance = float(np.mean(r * r)) or 1e-6
    start = np.clip(np.ptp(q, axis=0) / 5.0, 0.05, 10.0)
    theta = [np.log(variance / 2), *np.log(start)]
    bounds = [(variance * 1e-4, variance * 1e2)] + [LENGTH_BOUNDS_RAD] * len(start)
    if noise_std_mm is None:
        theta.append(np.log(variance / 2))
        bounds.append((variance * 1e-6, variance * 10))
    fixed_noise = None if noise_std_mm is None else noise_std_mm**2
    found, _ = _lbfgs(_NegativeLogLikelihood(x, y, fixed_noise), np.array(theta), np.log(np.vstack(bounds)))
    params = np.exp(found)
    noise_var = params[-1] if fixed_noise is None else fixed_noise
    return float(params[0]), params[1:1 + x.shape[1]].astype(float), float(noise_var)


class _NegativeLogLikelihood:
    """theta -> minus the log marginal likelihood of the rows ``x`` (N, d), ``y`` (N, m) and its
    gradient (scikit-learn's ``log_marginal_likelihood(theta, eval_gradient=True)``, negated)
    for theta = log(s^2, l_1 .. l_d[, n^2]) of C * Matern(nu=2.5) + White.

    With K = s^2 M + n^2 I and alpha = K^-1 y, the gradient in theta_k is (R&W eq. 5.9)
    1/2 tr(W dK/dtheta_k), W = alpha alpha^T - m K^-1, one (N, N) matrix for every theta_k
    (scikit-learn forms (N, N, m) and (N, N, len(theta)) arrays and contracts them); and
    dK/dlog(l_i) = s^2 5/3 D_i (1 + r) exp(-r), D_i = (x_i - x'_i)^2 / l_i^2, r = sqrt(5 sum D_i),
    so the d length scales take one (d, N^2) product with the squared differences
    (x_i - x'_i)^2, which do not change with theta and are formed once."""

    def __init__(self, x: Array, y: Array, fixed_noise: float | None) -> None:
        n = len(x)
        diff = x[:, None, :] - x[None, :, :]
        self._squared_diff = np.ascontiguousarray((diff * diff).reshape(n * n, -1).T)  # (d, N^2)
        self._y, self._fixed_noise = y, fixed_noise
        self._eye = np.eye(n)

    def __call__(self, theta: Array) -> tuple[float, Array]:
        from scipy.linalg import cho_solve, cholesky

        (d, _), (n, m), y = self._squared_diff.shape, self._y.shape, self._y
        constant = np.exp(theta[0])
        inverse_scale2 = np.exp(-2.0 * theta[1:1 + d])  # 1 / l_i^2
        r = np.sqrt(5.0 * (inverse_scale2 @ self._squared_diff))
        decay = np.exp(-r)
        plus_one = r + 1.0
        matern = (plus_one + r * r / 3.0) * decay  # M, (N^2,)
        noise = np.exp(theta[-1]) if self._fixed_noise is None else self._fixed_noise
        k = (constant * matern).reshape(n, n)
        k[np.diag_indices_from(k)] += noise + JITTER_MM2
        try:
            lower = cholesky(k, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return np.inf, -np.zeros_like(theta)
        alpha = cho_solve((lower, True), y, check_finite=False)
        w = alpha @ alpha.T
        w -= m * cho_solve((lower, True), self._eye, check_finite=False)
        value = 0.5 * np.sum(y * alpha) + m * np.log(np.diag(lower)).sum() + m * n / 2 * np.log(2 * np.pi)
        gradient = np.empty(len(theta))
        w_flat = w.reshape(-1)
        gradient[0] = constant * (w_flat @ matern)
        by_length = self._squared_diff @ (w_flat * plus_one * decay)
        gradient[1:1 + d] = constant * 5.0 / 3.0 * inverse_scale2 * by_length
        if self._fixed_noise is None:
            gradient[-1] = noise * np.trace(w)
        return float(value), -0.5 * gradient


def _lbfgs(objective: Any, theta: Array, bounds: Array) -> tuple[Array, float]:
    """L-BFGS-B from ``theta`` within ``bounds``, at most :data:`ML_MAX_ITERATIONS` iterations."""
    from scipy.optimize import minimize

    found = minimize(objective, theta, method="L-BFGS-B", jac=True, bounds=bounds,
                     options={"maxiter": ML_MAX_ITERATIONS})
    return found.x, float(found.fun)
