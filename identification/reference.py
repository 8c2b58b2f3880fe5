"""A plain complete least-squares fit: the independent reference for the default pipeline.

What a user would otherwise run: every row kept, the complete redundant error model
(all 6(n+1) generalized errors, no elimination), the instrument frame registered on the
nominal model (Kabsch), and an off-the-shelf solver, scipy's trust-region reflective
``least_squares`` with Jacobian scaling (``x_scale="jac"``) and its default tolerances.
Redundant directions are simply left where the solver's damped steps put them; the
predictions do not depend on them. Columns that are zero up to round-off (the tool
frame's rotations, for a point measurement) are left out: with ``x_scale="jac"`` scipy
would scale them by 1 / 1e-13 and stop at once on its ``xtol`` test.

Benchmarks and tests compare ``calibrate``'s held-out accuracy with this fit's on the
same rows (:mod:`benchmarks.bench_hard_cases`). Given an ``identifiable`` set, the same
plain fit runs on those parameters only: the same predictions where the set is complete
(the rules), in a few evaluations instead of the thousand the redundant directions cost
on 500 poses (tests use it so). scipy is imported here only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .estimation import Registration, register_points
from .kinematic_errors import ErrorModel
from .redundancy import IdentifiableSet, column_scales

__all__ = ["ReferenceFit", "plain_fit"]


@dataclass(frozen=True, eq=False)
class ReferenceFit:
    error_model: ErrorModel
    registration: Registration
    x: NDArray[np.float64]
    """All 6(n+1) errors, mm and rad."""
    converged: bool
    evaluations: int

    def predict_mm(self, q_rad: ArrayLike) -> NDArray[np.float64]:
        return self.registration.apply(self.error_model.positions_mm(self.x, q_rad))


def plain_fit(
    em: ErrorModel, q_rad: ArrayLike, measured_mm: ArrayLike, identifiable: IdentifiableSet | None = None
) -> ReferenceFit:
    """scipy ``least_squares(..., x_scale="jac")`` on the complete model (or the
    ``identifiable`` parameters) and every row."""
    from scipy.optimize import least_squares

    q, measured = np.asarray(q_rad, float), np.asarray(measured_mm, float)
    registration = register_points(em.positions_mm(np.zeros(em.n_parameters), q), measured)

    free = np.isfinite(column_scales(em.jacobian(np.zeros(em.n_parameters), q).reshape(-1, em.n_parameters)))
    if identifiable is not None:
        free = np.isin(np.arange(em.n_parameters), identifiable.indices)

    def full(y: NDArray[np.float64]) -> NDArray[np.float64]:
        x = np.zeros(em.n_parameters)
        x[free] = y
        return x

    def residual(y: NDArray[np.float64]) -> NDArray[np.float64]:
        return (registration.apply(em.positions_mm(full(y), q)) - measured).ravel()

    def jacobian(y: NDArray[np.float64]) -> NDArray[np.float64]:
        jac = em.jacobian(full(y), q)[:, :, free]
        return np.einsum("ij,njp->nip", registration.rotation, jac).reshape(len(q) * 3, -1)

    solution = least_squares(residual, np.zeros(int(free.sum())), jac=jacobian, x_scale="jac")
    return ReferenceFit(em, registration, full(solution.x), bool(solution.success), int(solution.nfev))
