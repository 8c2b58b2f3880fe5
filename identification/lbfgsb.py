"""L-BFGS-B on scipy's own routine, without importing ``scipy.optimize`` (issue 22).

``scipy.optimize``'s ``__init__`` loads every solver it has (linear programming, sparse
linear algebra, FFTs, special functions): 0.15-0.2 s of CPU, a default calibration's
largest import, for the one routine the residual GP's marginal-likelihood search calls.
:func:`minimize_lbfgsb` drives that routine, ``scipy.optimize._lbfgsb.setulb`` (the
compiled L-BFGS-B 3.0 of SciPy 1.15 and later), loaded from its file alone, with the
loop of ``scipy.optimize.minimize(method="L-BFGS-B", jac=True)``: the same start (clipped
to the bounds), default options, the objective called at the same points, so the same
iterates to the last bit (tested against ``minimize``). Where the routine cannot be
loaded so (another SciPy), ``minimize`` itself is called.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["load_lbfgsb", "minimize_lbfgsb"]

Array = NDArray[np.float64]
Objective = Callable[[Array], tuple[Any, Array]]

MAX_CORRECTIONS = 10
"""``minimize``'s defaults for L-BFGS-B: ``maxcor``, ``ftol``, ``gtol``, ``maxfun``, ``maxls``."""
FTOL = 2.2204460492503131e-09
GTOL = 1e-5
MAX_EVALUATIONS = 15000
MAX_LINE_SEARCH = 20
_NEW_X, _FG = 1, 3
"""setulb's task codes: a new iterate; evaluate f and g at x."""
_STOP, _MAX_ITERATIONS, _MAX_EVALUATIONS = 5, 504, 502


def minimize_lbfgsb(objective: Objective, x0: Array, bounds: Array,
                    max_iterations: int) -> tuple[Array, float]:
    """(x, f(x)) of ``scipy.optimize.minimize(objective, x0, method="L-BFGS-B", jac=True,
    bounds=bounds, options={"maxiter": max_iterations})``: ``objective`` returns (f, gradient);
    ``bounds`` is (n, 2), lower and upper (finite or infinite)."""
    setulb = _setulb()
    if setulb is None:
        from scipy.optimize import minimize

        found = minimize(objective, x0, method="L-BFGS-B", jac=True, bounds=bounds,
                         options={"maxiter": max_iterations})
        return found.x, float(found.fun)
    lower, upper = (np.asarray(b, float) for b in np.asarray(bounds, float).T)
    x = np.array(np.clip(np.asarray(x0, float).ravel(), lower, upper), dtype=np.float64)
    return _iterate(setulb, objective, x, lower, upper, max_iterations)


def load_lbfgsb() -> None:
    """Load the routine now (before a BLAS thread limit, say: it links scipy's BLAS)."""
    _setulb()


def _iterate(setulb: Callable[..., None], objective: Objective, x: Array, lower: Array, upper: Array,
             max_iterations: int) -> tuple[Array, float]:
    """scipy's ``_minimize_lbfgsb`` loop from ``x``: the objective evaluated at the start (as
    its ScalarFunction does), then wherever setulb asks for a point not yet evaluated."""
    n, m = len(x), MAX_CORRECTIONS
    low_bnd = np.where(np.isinf(lower), 0.0, lower)
    upper_bnd = np.where(np.isinf(upper), 0.0, upper)
    nbd = np.array([{(False, False): 0, (True, False): 1, (True, True): 2, (False, True): 3}[
        (bool(np.isfinite(lo)), bool(np.isfinite(up)))] for lo, up in zip(lower, upper)], np.int32)
    evaluated_x = x.copy()
    value, gradient = _evaluated(objective, evaluated_x)
    evaluations, iterations = 1, 0
    f: Any = np.array(0.0, dtype=np.float64)
    g = np.zeros(n, dtype=np.float64)
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
    iwa, task, ln_task = np.zeros(3 * n, np.int32), np.zeros(2, np.int32), np.zeros(2, np.int32)
    lsave, isave, dsave = np.zeros(4, np.int32), np.zeros(44, np.int32), np.zeros(29, np.float64)
    factr = FTOL / np.finfo(float).eps
    while True:
        g = g.astype(np.float64)
        setulb(m, x, low_bnd, upper_bnd, nbd, f, g, factr, GTOL, wa, iwa, task, lsave, isave, dsave,
               MAX_LINE_SEARCH, ln_task)
        if task[0] == _FG:
            if not np.array_equal(x, evaluated_x):
                evaluated_x = x.copy()
                value, gradient = _evaluated(objective, evaluated_x)
                evaluations += 1
            f, g = value, gradient
        elif task[0] == _NEW_X:
            iterations += 1
            if iterations >= max_iterations:
                task[0], task[1] = _STOP, _MAX_ITERATIONS
            elif evaluations > MAX_EVALUATIONS:
                task[0], task[1] = _STOP, _MAX_EVALUATIONS
        else:
            return x, float(f)


def _evaluated(objective: Objective, x: Array) -> tuple[Any, Array]:
    """(f, gradient) at a copy of ``x``, as ``minimize`` hands them to setulb."""
    value, gradient = objective(np.copy(x))
    if not np.isscalar(value):
        value = np.asarray(value).item()
    return value, np.atleast_1d(gradient)


@functools.cache
def _setulb() -> Callable[..., None] | None:
    """scipy's compiled L-BFGS-B step, loaded without ``scipy.optimize``'s package (None: a
    SciPy before 1.15, whose routine takes other arguments, or one without that file)."""
    loaded = sys.modules.get("scipy.optimize._lbfgsb")
    if loaded is not None:
        return getattr(loaded, "setulb", None)
    import scipy

    version = tuple(int(p) for p in scipy.__version__.split(".")[:2] if p.isdigit())
    if version < (1, 15):
        return None
    folder = Path(scipy.__path__[0]) / "optimize"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"_lbfgsb{suffix}"
        if path.is_file():
            loader = importlib.machinery.ExtensionFileLoader("scipy.optimize._lbfgsb", str(path))
            spec = importlib.util.spec_from_file_location("scipy.optimize._lbfgsb", path, loader=loader)
            if spec is None:
                return None
            return getattr(importlib.util.module_from_spec(spec), "setulb", None)
    return None
