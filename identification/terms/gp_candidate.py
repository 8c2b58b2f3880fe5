"""The residual GP (:mod:`.residual_gp`) as a candidate of ``auto``: ``<physical>+gp``.

The physical candidates are chosen first (:func:`identification.terms.selection._choose`);
the GP then models the chosen one's residual, and is cross-validated on the same folds:
in each fold the physical model is the Gauss-Newton step of the training rows (as for
its own CV), the GP is fitted (hyperparameters included) to those rows' residuals, and
the held-out error is the physical model's held-out residual less the GP's prediction.
The GP is taken only when its CV RMS is below its base's by more than its own standard
error (the one-standard-error rule, the GP counted as the larger model): on an arm
whose residual is noise, it never pays.

Tool points only (a ``point`` measurement): the GP models a position. The kernel is the
same for x, y and z, so the GP is the same in any rotated frame; CV works in the
instrument's, the final GP in the base frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

from .nongeometric import MODELS
from .residual_gp import ResidualGP, fit_residual_gp

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..estimation import CalibrationResult
    from ..instruments import MeasurementModel
    from .selection import Candidate

__all__ = ["GP_SUFFIX", "GP_MODELS", "physical_model", "gp_candidate", "final_residual_gp"]

Array = NDArray[np.float64]

GP_SUFFIX = "+gp"
GP_MODELS = tuple(m + GP_SUFFIX for m in MODELS)
"""The physical candidates with the residual GP: ``geometric+gp`` ... ``full+gp``."""


def physical_model(name: str) -> str:
    """The physical model of ``name``: ``harmonic`` for ``harmonic+gp``, ``name`` itself otherwise."""
    return name[: -len(GP_SUFFIX)] if name.endswith(GP_SUFFIX) else name


def gp_candidate(base: Candidate, result: CalibrationResult, jac: Array, data: MeasurementSet,
                 measurement: MeasurementModel, folds: list[np.ndarray], seed: int) -> Candidate:
    """The cross-validation of ``<base>+gp`` (module docstring); ``result`` and ``jac`` are the
    base's fit of all rows and its whitened Jacobian there."""
    from .selection import Candidate, _scaled_lstsq

    name = base.name + GP_SUFFIX
    n_hyper = data.n_joints + 2  # length scales, signal, noise
    if measurement.kind != "point":
        return Candidate(name, base.n_parameters + n_hyper, float("nan"), float("nan"), (),
                         f"the residual GP models tool points, not {measurement.kind} readings")
    whitening = measurement.whitening(data)
    residual = -result.residuals  # predicted - measured
    if whitening is not None:
        residual = np.einsum("nij,nj->ni", whitening, residual)
    squared = np.empty(len(data))
    fold_rms = []
    for test in folds:
        train = np.ones(len(data), bool)
        train[test] = False
        rows = np.repeat(train, 3)
        step = _scaled_lstsq(jac[rows], -residual.ravel()[rows])
        predicted = (residual.ravel() + jac @ step).reshape(-1, 3)
        if whitening is not None:
            predicted = np.asarray(np.linalg.solve(whitening, predicted[..., None])[..., 0], float)
        gp = fit_residual_gp(data.q_rad[train], -predicted[train], seed)
        squared[test] = np.sum((predicted[test] + gp.mean_mm(data.q_rad[test])) ** 2, axis=1)
        fold_rms.append(float(np.sqrt(squared[test].mean())))
    se = float(np.std(fold_rms, ddof=1) / np.sqrt(len(folds)))
    return Candidate(name, base.n_parameters + n_hyper, float(np.sqrt(squared.mean())), se, tuple(fold_rms))


def gp_pays(base: Candidate, gp: Candidate) -> bool:
    """Whether the GP beats its base by more than its standard error (module docstring)."""
    return not gp.skipped and gp.cv_rms < base.cv_rms - gp.cv_se


def final_residual_gp(name: str, result: CalibrationResult, rows: MeasurementSet) -> ResidualGP | None:
    """For a ``+gp`` model ``name``, the GP over ``result``'s residual at its fitted ``rows``
    (base frame); None for a physical model."""
    if not name.endswith(GP_SUFFIX):
        return None
    if result.measurement.kind != "point":
        raise ParameterError(f"the model {name!r} models tool points: measure x,y,z or choose "
                             f"{physical_model(name)!r}")
    residual_mm = rows.positions_mm - result.predict_mm(rows.q_rad, rows.payload_kg)
    return fit_residual_gp(rows.q_rad, residual_mm @ result.registration.rotation)
