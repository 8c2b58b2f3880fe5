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

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

from ..threads import single_blas_thread
from .nongeometric import MODELS
from .residual_gp import GP_MAX_ROWS, ResidualGP, fit_in_blas_scope, fit_residual_gp, load_scipy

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
FOLD_THREADS = 2
"""Threads that cross-validate the GP's folds at once, when they are large (issue 22)."""
THREADED_TRAIN_ROWS = GP_MAX_ROWS
"""The folds run in threads when each trains on at least this many rows: then their GPs'
kernels and Cholesky factors (numpy and LAPACK, without the GIL) are most of their time
(the 5,000 poses cross-validated of 100,000: 1.45-1.7 s wall against 2.0-2.7 s in one
thread, load 2 on 2 cores). Smaller folds spend theirs in the likelihood search's small
steps, where two threads contend for the GIL (1,000 poses, load 5: 0.3 s more wall)."""


def physical_model(name: str) -> str:
    """The physical model of ``name``: ``harmonic`` for ``harmonic+gp``, ``name`` itself otherwise."""
    return name[: -len(GP_SUFFIX)] if name.endswith(GP_SUFFIX) else name


def gp_candidate(base: Candidate, result: CalibrationResult, jac: Array, data: MeasurementSet,
                 measurement: MeasurementModel, folds: list[np.ndarray], seed: int,
                 steps: list[Array] | None = None, alongside: Callable[[], None] | None = None) -> Candidate:
    """The cross-validation of ``<base>+gp`` (module docstring); ``result`` and ``jac`` are the
    base's fit of all rows and its whitened Jacobian there, ``steps`` the base's fold steps
    if the caller has them (its own cross-validation's: :func:`~.selection.fold_steps`).
    Large folds run in :data:`FOLD_THREADS` threads (:func:`_fold_errors`); ``alongside``, a
    caller's work that does not depend on the GP (the final fit of the physical model), runs
    in this thread meanwhile, once a thread is left without a fold (:func:`_fold_errors`), and
    not at all otherwise: the caller runs it after."""
    from .selection import Candidate, fold_steps, whitened_prediction

    name = base.name + GP_SUFFIX
    n_hyper = data.n_joints + 2  # length scales, signal, noise
    if measurement.kind != "point":
        return Candidate(name, base.n_parameters + n_hyper, float("nan"), float("nan"), (),
                         f"the residual GP models tool points, not {measurement.kind} readings")
    whitening = measurement.whitening(data)
    residual = whitened_prediction(result, whitening)
    steps = steps or fold_steps(result, jac, data, measurement, folds)
    load_scipy()  # before the BLAS limit of _fold_errors
    squared = np.empty(len(data))
    for test, errors in zip(folds, _fold_errors(residual, jac, whitening, data.q_rad, folds, steps, seed,
                                                alongside)):
        squared[test] = errors
    fold_rms = [float(np.sqrt(squared[test].mean())) for test in folds]
    se = float(np.std(fold_rms, ddof=1) / np.sqrt(len(folds)))
    return Candidate(name, base.n_parameters + n_hyper, float(np.sqrt(squared.mean())), se, tuple(fold_rms))


@single_blas_thread
def _fold_errors(residual: Array, jac: Array, whitening: Array | None, q_rad: Array,
                 folds: list[np.ndarray], steps: list[Array], seed: int,
                 alongside: Callable[[], None] | None = None) -> list[Array]:
    """Each fold's held-out squared distances (mm^2), in the folds' order: the physical model's
    Gauss-Newton step on the other folds' rows (``steps``), a GP fitted to their residuals,
    the held-out residual less its prediction. The folds are independent and each is computed as it would
    be alone (one BLAS thread, its own seeded sample), so the figures do not depend on which
    thread ran which fold or when; numpy and LAPACK release the GIL for most of a fold.

    ``alongside`` runs in this thread once fewer folds are left than threads: 5 folds on 2
    threads leave one idle through the last fold (0.4-0.5 s at 100,000 poses), the robust
    final fit fills it; started with all the folds, it made three busy threads on two cores
    and gained nothing. Small folds run here, without ``alongside``. A fold's error is raised
    as soon as the fold ends, not after ``alongside``."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    def errors(test: np.ndarray, step: Array) -> Array:
        train = np.ones(len(q_rad), bool)
        train[test] = False
        predicted = (residual.ravel() + jac @ step).reshape(-1, 3)
        if whitening is not None:
            predicted = np.asarray(np.linalg.solve(whitening, predicted[..., None])[..., 0], float)
        gp = fit_in_blas_scope(q_rad[train], -predicted[train], seed)
        return np.asarray(np.sum((predicted[test] + gp.mean_mm(q_rad[test])) ** 2, axis=1))

    if len(q_rad) - max(len(test) for test in folds) < THREADED_TRAIN_ROWS:
        return [errors(test, step) for test, step in zip(folds, steps)]
    pool = ThreadPoolExecutor(max_workers=FOLD_THREADS)
    try:
        futures = [pool.submit(errors, test, step) for test, step in zip(folds, steps)]
        pending = set(futures)
        while alongside is not None and len(pending) >= FOLD_THREADS:  # until a thread has no fold
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                future.result()  # a failed fold's error now
        if alongside is not None:
            alongside()
        return [f.result() for f in futures]
    finally:  # an interrupt: the folds not started are dropped, not run
        pool.shutdown(wait=True, cancel_futures=True)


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
