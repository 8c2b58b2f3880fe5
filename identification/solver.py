"""Levenberg-Marquardt for small dense least-squares problems, in numpy only.

Why not scipy.optimize.least_squares: importing scipy.optimize costs about 0.6-0.8 s
here, more than a whole 1,000-pose calibration, and the problem is small (a few dozen
parameters). This is Moré's (1978) form:

    minimise ||r(x + dx)||^2 by  (J^T J + lambda D^2) dx = -J^T r,

solved as the least-squares problem [J; sqrt(lambda) D] dx = [-r; 0] (no normal
equations), with D the running maximum of the column norms of J (scale invariance:
rotation columns in mm/rad and translation columns in mm/mm are treated alike).
lambda shrinks after a step that lowers the cost and grows after one that does not.

Converged means the residual is orthogonal to every column of J (the cosine of the
angle between r and each column is at most ``gtol``: MINPACK's test), or the last
accepted step is negligible, ||D dx|| <= xtol (1 + ||D x||), or the cost no longer
decreases (relative change <= ftol). A test compares the
solution with scipy's MINPACK on the same problems.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["Solution", "levenberg_marquardt"]


@dataclass(frozen=True)
class Solution:
    x: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray
    cost: float
    """Sum of squared residuals."""
    iterations: int
    """Accepted steps."""
    evaluations: int
    converged: bool
    message: str


def levenberg_marquardt(
    fun: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    max_evaluations: int = 200,
    xtol: float = 1e-12,
    ftol: float = 1e-15,
    gtol: float = 1e-10,
) -> Solution:
    """Minimise ||r(x)||^2; ``fun(x)`` returns (r, J) with J = dr/dx."""
    x = np.asarray(x0, float).copy()
    r, jac = fun(x)
    cost = float(r @ r)
    scale = np.linalg.norm(jac, axis=0)
    scale[scale == 0] = 1.0
    lam, evaluations, iterations = 1e-3, 1, 0
    zeros = np.zeros(len(x))
    while evaluations < max_evaluations:
        if _gradient_cosine(r, jac) <= gtol:
            return Solution(x, r, jac, cost, iterations, evaluations, True, "gradient below gtol")
        a = np.vstack([jac, np.diag(np.sqrt(lam) * scale)])
        step = np.linalg.lstsq(a, np.concatenate([-r, zeros]), rcond=None)[0]
        r_new, jac_new = fun(x + step)
        evaluations += 1
        cost_new = float(r_new @ r_new)
        if not np.isfinite(cost_new) or cost_new >= cost:
            lam *= 10.0
            if lam > 1e16:
                # At a minimum up to round-off, no step can lower the cost.
                at_minimum = _gradient_cosine(r, jac) <= 1e-6
                return Solution(x, r, jac, cost, iterations, evaluations, at_minimum,
                                "no step lowers the cost any more")
            continue
        small_step = np.linalg.norm(scale * step) <= xtol * (1.0 + np.linalg.norm(scale * x))
        small_gain = cost - cost_new <= ftol * cost
        x, r, jac, cost = x + step, r_new, jac_new, cost_new
        iterations += 1
        scale = np.maximum(scale, np.linalg.norm(jac, axis=0))
        lam = max(lam / 10.0, 1e-12)
        if small_step or small_gain or cost == 0.0:
            reason = "step below xtol" if small_step else "cost change below ftol"
            return Solution(x, r, jac, cost, iterations, evaluations, True, reason)
    return Solution(x, r, jac, cost, iterations, evaluations, False,
                    f"stopped after {evaluations} evaluations without converging")


def _gradient_cosine(r: np.ndarray, jac: np.ndarray) -> float:
    """max_j |J_j . r| / (||J_j|| ||r||): 0 at a stationary point."""
    norm_r = np.linalg.norm(r)
    if norm_r == 0.0:
        return 0.0
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0] = 1.0
    return float(np.max(np.abs(jac.T @ r) / norms) / norm_r)
