"""Least squares on tall Jacobians (3N x p, N up to a million poses) in blocks of rows.

Everything the estimator needs from a tall J, other than per-pose quantities, depends on
J^T J only: singular values and right singular vectors, least-squares solutions, column
norms, rank tests. All of them come from the triangular factor R of J = Q R (Q never
formed), computed block after block of rows (a flat TSQR: R = qr([R_previous; next
block])), which is backward stable like one Householder QR of the whole J and, with
1024-row blocks that stay in cache, about 10x faster than it at 600,000 rows (and no
copy of J is made). Per-pose quantities (hat-matrix blocks) come from the per-pose rows
of J and the SVD of R, in blocks of poses.

* ``r_factor(J, rhs, row_weights)``: R of diag(w) [J rhs], optionally continued from an
  earlier R (rows appended to a factored problem). Where the column-scaled matrix is well
  conditioned (condition number at most ``GRAM_MAX_CONDITION``), R is the Cholesky factor
  of its Gram matrix, one matrix product over the rows, 5x faster than the TSQR: the
  normal equations lose cond^2 eps = 1e-10 relative at that bound, the same R^T R as the
  QR's within that, and the QR's R up to the signs of its rows, which nothing here depends
  on (a solution, a singular value, a hat block); a worse-conditioned matrix gets the TSQR;
* ``lstsq_from_factor(R, n_rows)``: the minimum-norm least-squares solution that
  ``numpy.linalg.lstsq`` gives for the tall problem, from R of [J rhs];
* ``hat_blocks(J, R)``: the 3x3 diagonal blocks of J J^+ (the orthogonal projector onto
  J's column space), without the (3N, p) factor U of an SVD of J.

numpy only.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import InputShapeError

__all__ = ["BLOCK_ROWS", "POSE_BLOCK", "r_factor", "blocked_qr_factor", "lstsq_from_factor", "hat_blocks",
           "leverage_bounds", "pose_blocks", "solve_near_identity"]

BLOCK_ROWS = 1024
"""Rows per QR block: small enough to stay in cache (measured fastest at 512-1024)."""

GRAM_BLOCK_ROWS = 8192
"""Rows per block of a Gram matrix's product (a weighted copy of this many rows at a time)."""

GRAM_MAX_CONDITION = 1e3
"""The largest condition number of the column-scaled matrix whose R :func:`r_factor` takes from
its Gram matrix (relative round-off about cond^2 eps = 1e-10 there); beyond it, a QR."""

POSE_BLOCK = 4096
"""Poses per block of per-pose work (3 x 4096 rows of J at a time)."""


def pose_blocks(n: int, size: int = POSE_BLOCK) -> Iterator[slice]:
    """Slices of ``range(n)`` of at most ``size`` items, in order."""
    for start in range(0, n, size):
        yield slice(start, min(start + size, n))


def r_factor(
    a: NDArray[np.float64],
    rhs: NDArray[np.float64] | None = None,
    row_weights: NDArray[np.float64] | None = None,
    start: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Upper-triangular R (k x k) of B = diag(row_weights) [a rhs] = Q R, k = p (+1 with rhs).

    R^T R = B^T B; with ``rhs``, R[:p, :p] is the factor of the weighted ``a`` alone and
    R[:p, p] is Q^T times the weighted ``rhs``. A zero weight leaves a row out. ``start``
    (k x k) continues an earlier factor: the result is R of [rows of ``start``'s problem;
    B]. Fewer rows than columns give zero rows at the bottom (the same R^T R).

    From the Gram matrix where that is well conditioned (module docstring), else
    :func:`blocked_qr_factor`.
    """
    a = np.asarray(a, float)
    k = a.shape[1] + (rhs is not None)
    r = np.zeros((0, k)) if start is None else np.asarray(start, float)
    if r.shape[1] != k:
        raise InputShapeError("start", f"(rows, {k})", r.shape)
    if len(a) + len(r) > k:
        from_gram = _gram_factor(_gram(a, rhs, row_weights, r))
        if from_gram is not None:
            return from_gram
    return blocked_qr_factor(a, rhs, row_weights, r)


def blocked_qr_factor(a: NDArray[np.float64], rhs: NDArray[np.float64] | None,
                      row_weights: NDArray[np.float64] | None,
                      start: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`r_factor` by Householder QR, block after block of rows (a flat TSQR), continuing
    ``start`` ((rows, k); (0, k) for none): backward stable at any condition."""
    n, p = a.shape
    k = start.shape[1]
    r = start
    block = np.empty((min(BLOCK_ROWS, max(n, 1)) + k, k))
    for first in range(0, n, BLOCK_ROWS):
        last = min(first + BLOCK_ROWS, n)
        top, m = len(r), last - first
        block[:top] = r
        rows = block[top: top + m]
        rows[:, :p] = a[first:last]
        if rhs is not None:
            rows[:, p] = rhs[first:last]
        if row_weights is not None:
            rows *= row_weights[first:last, None]
        r = np.linalg.qr(block[: top + m], mode="r")  # type: ignore[assignment]  # stubs: a QRResult
    if len(r) < k:
        r = np.vstack([r, np.zeros((k - len(r), k))])
    return r[:k]


def _gram(a: NDArray[np.float64], rhs: NDArray[np.float64] | None, row_weights: NDArray[np.float64] | None,
          start: NDArray[np.float64]) -> NDArray[np.float64]:
    """B^T B of B = [start; diag(row_weights) [a rhs]], a block of rows at a time (no copy of a
    unless a right-hand side or weights are to be joined to it)."""
    n, p = a.shape
    k = start.shape[1]
    gram = start.T @ start
    for first in range(0, n, GRAM_BLOCK_ROWS):
        last = min(first + GRAM_BLOCK_ROWS, n)
        if rhs is None and row_weights is None:
            rows = a[first:last]
        else:
            rows = np.empty((last - first, k))
            rows[:, :p] = a[first:last]
            if rhs is not None:
                rows[:, p] = rhs[first:last]
            if row_weights is not None:
                rows *= row_weights[first:last, None]
        gram += rows.T @ rows
    return np.asarray(gram, dtype=np.float64)


def _gram_factor(gram: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Upper-triangular R with R^T R = ``gram``, by Cholesky of the unit-diagonal (column-
    scaled) Gram matrix, or None where that matrix is not well conditioned (module docstring:
    ``GRAM_MAX_CONDITION``) or has a zero or non-finite column."""
    d = np.sqrt(np.diag(gram))
    if not (np.all(np.isfinite(gram)) and np.all(d > 0.0)):
        return None
    scaled = gram / np.outer(d, d)
    eigenvalues = np.linalg.eigvalsh(scaled)
    if not eigenvalues[0] * GRAM_MAX_CONDITION**2 >= eigenvalues[-1]:
        return None
    return np.asarray(np.linalg.cholesky(scaled).T * d, dtype=np.float64)


def lstsq_from_factor(r_aug: NDArray[np.float64], n_rows: int) -> NDArray[np.float64]:
    """argmin ||J x - y|| of minimum norm, from R of [J y] ((p+1) x (p+1)) and J's row count.

    Singular values below eps * max(n_rows, p) of the largest count as zero, as in
    ``numpy.linalg.lstsq(J, y, rcond=None)``: the same solution up to round-off, also for
    a rank-deficient J.
    """
    p = r_aug.shape[1] - 1
    rcond = np.finfo(float).eps * max(n_rows, p)
    return np.asarray(np.linalg.lstsq(r_aug[:p, :p], r_aug[:p, p], rcond=rcond)[0], dtype=np.float64)


def hat_blocks(a: NDArray[np.float64], r: NDArray[np.float64], rows: int = 3,
               rtol: float = 1e-12) -> NDArray[np.float64]:
    """Diagonal blocks (N, rows, rows) of the projector U U^T onto the column space of ``a``.

    ``r`` is the factor of ``a`` (:func:`r_factor`); U's columns are those of the SVD of
    ``a`` with a singular value above ``rtol`` of the largest. Block i is B_i B_i^T with
    B_i = a_i V / s (a_i the pose's rows): U = Q U_R = a V S^-1.
    """
    _, s, vt = np.linalg.svd(r)
    keep = s > rtol * s[0]
    basis = vt[keep].T / s[keep]
    n = len(a) // rows
    out = np.empty((n, rows, rows))
    for block in pose_blocks(n):
        b = (a[block.start * rows: block.stop * rows] @ basis).reshape(-1, rows, basis.shape[1])
        for i in range(rows):  # B_i B_i^T entry by entry: twice as fast as a stacked product
            for j in range(i, rows):
                out[block, i, j] = out[block, j, i] = np.einsum("nr,nr->n", b[:, i], b[:, j])
    return out


def solve_near_identity(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """x (N, m) with a_i x_i = b_i, for blocks a (N, m, m) most of which are near the identity
    (I - H_ii, a residual's covariance). A 3 x 3 block with ||I - a_i||_F < 1/2 (eigenvalues
    within 1/2 of 1, condition below 3) by Cramer's rule, the same numbers as LU within a few
    eps at a fifth of ``np.linalg.solve``'s time on 100,000 blocks (issue 22); the other
    blocks, and other sizes, by ``np.linalg.solve``."""
    n, m = b.shape
    if m != 3:
        return np.asarray(np.linalg.solve(a, b[..., None])[..., 0], dtype=np.float64)
    with np.errstate(all="ignore"):  # a block far from I may be singular: solved below
        x = _cramer(a, b)
    off = (a - np.eye(3)).reshape(n, 9)
    far = np.flatnonzero(np.einsum("ni,ni->n", off, off) >= 0.25)
    if far.size:
        x[far] = np.linalg.solve(a[far], b[far][..., None])[..., 0]
    return x


def _cramer(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a_i^-1 b_i for 3 x 3 blocks: the adjugate's rows (cofactors) times b, over the determinant."""
    def cofactor(i: int, j: int) -> NDArray[np.float64]:
        r, s = (i + 1) % 3, (i + 2) % 3
        u, v = (j + 1) % 3, (j + 2) % 3
        return np.asarray(a[:, r, u] * a[:, s, v] - a[:, r, v] * a[:, s, u], dtype=np.float64)

    c = [[cofactor(i, j) for j in range(3)] for i in range(3)]
    det = a[:, 0, 0] * c[0][0] + a[:, 0, 1] * c[0][1] + a[:, 0, 2] * c[0][2]
    x = np.empty(b.shape)
    for j in range(3):  # x_j = sum_i C_ij b_i / det (adj = C^T)
        x[:, j] = (c[0][j] * b[:, 0] + c[1][j] * b[:, 1] + c[2][j] * b[:, 2]) / det
    return x


def leverage_bounds(a: NDArray[np.float64], scales: NDArray[np.float64],
                    scaled_singular_values: NDArray[np.float64], rows: int = 3) -> NDArray[np.float64]:
    """Upper bounds (N,) of the largest eigenvalue of each pose's block of :func:`hat_blocks`,
    without the blocks.

    With S = diag(1 / ``scales``) (``a``'s column norms) and s the singular values of a S
    (``scaled_singular_values``), lambda_max(H_ii) <= trace(H_ii) = ||a_i S (a S)^+ ||_F^2
    <= ||a_i S||_F^2 / s_min^2 (H does not change with the columns' scales); a relative
    margin of 1e-6 covers round-off. inf for every pose where that would not bound the
    blocks :func:`hat_blocks` computes: a condition of ``a`` that may drop a direction
    there (rtol 1e-12), or of a S beyond 1e8 (round-off beyond the margin).
    """
    s = scaled_singular_values
    n = len(a) // rows
    if not (s[-1] > 1e-8 * s[0] and np.isfinite(scales).all()
            and s[0] / s[-1] * (scales.max() / scales.min()) < 1e11):
        return np.full(n, np.inf)
    out = np.empty(n)
    for block in pose_blocks(n):
        part = a[rows * block.start: rows * block.stop] / scales
        out[block] = np.sum(part**2, axis=1).reshape(-1, rows).sum(axis=1)
    return np.asarray(out / s[-1] ** 2 * (1.0 + 1e-6) + 1e-12, dtype=np.float64)
