"""Levenberg-Marquardt for small dense least-squares problems, in numpy only.

Why not scipy.optimize.least_squares: importing scipy.optimize costs about 0.6-0.8 s
here, more than a whole 1,000-pose calibration, and the problem is small (a few dozen
parameters). This is Moré's (1978) form:

    minimise ||r(x + dx)||^2 by  (J^T J + lambda D^2) dx = -J^T r,

with D the running maximum of the column norms of J (scale invariance: rotation columns
in mm/rad and translation columns in mm/mm are treated alike). Each new Jacobian is
reduced once, by a QR factorisation of [J r] (no Q is stored: R and Q^T r are all the
steps need), so trying another lambda costs a (2p x p) solve, whatever the number of
rows. lambda follows Nielsen's (1999) rule: after an accepted step with gain ratio rho
it is multiplied by max(1/3, 1 - (2 rho - 1)^3), after a rejected one by 2, 4, 8 ...

Converged means one of MINPACK's tests holds (Moré, Garbow & Hillstrom 1980):

* ``ftol``: the actual and the predicted relative reduction of the cost are both at
  most ftol (further steps cannot change the fit in any digit that matters);
* ``xtol``: the last step, accepted or not, is negligible, ||D dx|| <= xtol (xtol + ||D x||)
  (a trial step that small and still rejected is round-off: smaller ones cannot move x);
* ``gtol``: the residual is orthogonal to every column of J (cosine at most gtol);
* or no step lowers the cost any more and the gradient cosine is at round-off level.

The evaluation budget is adaptive: by default 100 (p + 1) evaluations, MINPACK's own
default. An ill-conditioned problem (a joint that hardly moves, parallel axes, a
redundant parameter left in) makes damped steps short, not wrong: the ftol test stops
it once the cost no longer changes. Tests compare the solution with scipy's MINPACK
and with scipy's trust-region solver.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .linalg import r_factor

__all__ = ["Solution", "levenberg_marquardt", "triangular_factor"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Solution:
    """Where Levenberg-Marquardt stopped: the parameters, residual and Jacobian there, and how."""

    x: NDArray[np.float64]
    residual: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    cost: float
    """Sum of squared residuals."""
    iterations: int
    """Accepted steps."""
    evaluations: int
    converged: bool
    message: str


def triangular_factor(jac: NDArray[np.float64], r: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                      NDArray[np.float64]]:
    """(R, Q^T r) of J = Q R, from one QR factorisation of [J r] (Q never formed).

    Block after block of rows (:func:`identification.linalg.r_factor`): no copy of J is
    made, and 600,000 rows take a tenth of one LAPACK call on the whole.
    """
    p = jac.shape[1]
    r_aug = r_factor(jac, r)
    return r_aug[:p, :p], r_aug[:p, p]


def levenberg_marquardt(
    fun: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]],
    x0: NDArray[np.float64],
    max_evaluations: int | None = None,
    xtol: float = 1e-10,
    ftol: float = 1e-10,
    gtol: float = 1e-10,
    damping: float = 1e-3,
    first: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> Solution:
    """Minimise ||r(x)||^2; ``fun(x)`` returns (r, J) with J = dr/dx.

    ``max_evaluations`` defaults to 100 (p + 1) for p parameters. ``damping`` is the first
    lambda, relative to the squared column norms: a start already at the linearised
    minimum (a warm start) takes a small one, so that ill-conditioned directions are not
    damped for the dozen iterations lambda takes to shrink (a factor of at most 3 each).
    ``first`` is ``fun(x0)`` when the caller already has it (counted as an evaluation).
    """
    x = np.asarray(x0, float).copy()
    n = len(x)
    budget = 100 * (n + 1) if max_evaluations is None else max_evaluations
    r, jac = fun(x) if first is None else first
    cost = float(r @ r)
    tri, qtr = triangular_factor(jac, r)
    scale = np.linalg.norm(tri, axis=0)
    scale[scale == 0] = 1.0
    lam, nu, evaluations, iterations = damping, 2.0, 1, 0
    zeros = np.zeros(n)
    while evaluations < budget:
        if cost == 0.0 or _gradient_cosine(tri, qtr, cost) <= gtol:
            return Solution(x, r, jac, cost, iterations, evaluations, True, "gradient below gtol")
        a = np.vstack([tri, np.diag(np.sqrt(lam) * scale)])
        step = np.linalg.lstsq(a, np.concatenate([-qtr, zeros]), rcond=None)[0]
        linear = qtr + tri @ step
        predicted = float(qtr @ qtr - linear @ linear)  # cost - ||r + J dx||^2
        r_new, jac_new = fun(x + step)
        evaluations += 1
        cost_new = float(r_new @ r_new)
        small_step = np.linalg.norm(scale * step) <= xtol * (xtol + np.linalg.norm(scale * x))
        if not np.isfinite(cost_new) or cost_new >= cost:
            if small_step and np.isfinite(cost_new):
                # MINPACK's xtol test holds for every trial step: one this small that no
                # longer lowers the cost is round-off, and smaller ones cannot move x.
                return Solution(x, r, jac, cost, iterations, evaluations, True, "step below xtol")
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                # At a minimum up to round-off, no step can lower the cost.
                at_minimum = _gradient_cosine(tri, qtr, cost) <= 1e-6
                return Solution(x, r, jac, cost, iterations, evaluations, at_minimum,
                                "no step lowers the cost any more")
            continue
        actual = cost - cost_new
        small_gain = actual <= ftol * cost and predicted <= ftol * cost
        rho = actual / predicted if predicted > 0 else 1.0
        x, r, jac, cost = x + step, r_new, jac_new, cost_new
        iterations += 1
        log.debug("step %d (%d evaluations): sum of squared residuals %.6g", iterations, evaluations, cost)
        tri, qtr = triangular_factor(jac, r)
        scale = np.maximum(scale, np.linalg.norm(tri, axis=0))
        lam, nu = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-15), 2.0
        if small_step or small_gain or cost == 0.0:
            reason = "step below xtol" if small_step else "cost change below ftol"
            return Solution(x, r, jac, cost, iterations, evaluations, True, reason)
    return Solution(x, r, jac, cost, iterations, evaluations, False,
                    f"stopped after {evaluations} evaluations without converging")


def _gradient_cosine(tri: NDArray[np.float64], qtr: NDArray[np.float64], cost: float) -> float:
    """max_j |J_j . r| / (||J_j|| ||r||): 0 at a stationary point (J^T r = R^T Q^T r)."""
    if cost <= 0.0:
        return 0.0
    norms = np.linalg.norm(tri, axis=0)
    norms[norms == 0] = 1.0
    return float(np.max(np.abs(tri.T @ qtr) / norms) / np.sqrt(cost))
