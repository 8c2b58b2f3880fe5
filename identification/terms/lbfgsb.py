"""scipy's L-BFGS-B for the residual GP's likelihood search, without importing scipy.optimize.

``import scipy.optimize`` costs about 0.2 s of CPU on top of scipy.linalg (its ``__init__``
loads every solver), a tenth of a default 1,000-pose calibration, which needs only
L-BFGS-B (issue 22). For the scipy versions in :data:`DIRECT_VERSIONS`, :func:`minimize_bounded`
loads the solver's compiled module (``scipy/optimize/_lbfgsb``) by itself and runs the loop
of ``scipy.optimize.minimize(method="L-BFGS-B", jac=True)`` around it, statement for
statement (``_minimize_lbfgsb`` and its ``ScalarFunction``: the same calls to the same
compiled code, so the same iterates to the bit; tested against ``minimize``). Any other
version, or a compiled module that is not where it is expected, takes ``minimize`` itself.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

__all__ = ["minimize_bounded", "load_lbfgsb", "DIRECT_VERSIONS"]

Array = NDArray[np.float64]
Objective = Callable[[Array], tuple[float, Array]]

DIRECT_VERSIONS = ((1, 17),)
"""scipy (major, minor) versions whose ``_minimize_lbfgsb`` loop :func:`_direct` copies."""
MAX_CORRECTIONS = 10
FTOL = 2.2204460492503131e-09
GTOL = 1e-5
MAX_EVALUATIONS = 15000
MAX_LINE_SEARCH_STEPS = 20
"""``minimize``'s L-BFGS-B defaults: maxcor, ftol, gtol, maxfun, maxls."""

_module: list[ModuleType | None] = []


def load_lbfgsb() -> ModuleType | None:
    """scipy's compiled L-BFGS-B module, loaded once without its package, or None when this
    scipy is not one of :data:`DIRECT_VERSIONS` or the module is not found."""
    if not _module:
        _module.append(_load())
    return _module[0]


def _load() -> ModuleType | None:
    import scipy

    version = tuple(int(part) for part in scipy.__version__.split(".")[:2] if part.isdigit())
    if version not in DIRECT_VERSIONS:
        return None
    name = "scipy.optimize._lbfgsb"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = Path(scipy.__file__).parent / "optimize" / f"_lbfgsb{suffix}"
        if path.is_file():
            loader = importlib.machinery.ExtensionFileLoader(name, str(path))
            spec = importlib.util.spec_from_file_location(name, path, loader=loader)
            if spec is None:
                return None
            module = importlib.util.module_from_spec(spec)
            loader.exec_module(module)
            return module if hasattr(module, "setulb") else None
    return None


def minimize_bounded(objective: Objective, x0: Array, bounds: Array, max_iterations: int
                     ) -> tuple[Array, float]:
    """(x, f) of L-BFGS-B on ``objective`` (x -> (f, gradient)) from ``x0`` within ``bounds``
    ((n, 2) lower, upper, finite), at most ``max_iterations`` iterations: what
    ``scipy.optimize.minimize(objective, x0, method="L-BFGS-B", jac=True, bounds=bounds,
    options={"maxiter": max_iterations})`` returns as ``x`` and ``fun``."""
    lbfgsb = load_lbfgsb()
    if lbfgsb is None:
        from scipy.optimize import minimize

        found = minimize(objective, x0, method="L-BFGS-B", jac=True, bounds=bounds,
                         options={"maxiter": max_iterations})
        return found.x, float(found.fun)
    return _direct(lbfgsb, objective, x0, bounds, max_iterations)


def _direct(lbfgsb: ModuleType, objective: Objective, x0: Array, bounds: Array,
            max_iterations: int) -> tuple[Array, float]:
    """scipy 1.17's ``_minimize_lbfgsb`` loop for finite bounds and no callback; the objective
    is evaluated at x0 first and again only at an x unlike the last one (``ScalarFunction``)."""
    lower, upper = np.array(bounds[:, 0], np.float64), np.array(bounds[:, 1], np.float64)
    n, m = len(lower), MAX_CORRECTIONS
    x = np.array(np.clip(np.asarray(x0, np.float64).ravel(), lower, upper), dtype=np.float64)
    last = x.copy()
    value, gradient = objective(last.copy())
    evaluations = 1
    nbd = np.full(n, 2, np.int32)  # bounded below and above
    f: float | Array = np.array(0.0, dtype=np.float64)  # a float once evaluated, as scipy passes it
    g = np.zeros((n,), dtype=np.float64)
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
    iwa, task, ln_task = np.zeros(3 * n, np.int32), np.zeros(2, np.int32), np.zeros(2, np.int32)
    lsave, isave, dsave = np.zeros(4, np.int32), np.zeros(44, np.int32), np.zeros(29, np.float64)
    iterations = 0
    while True:
        g = g.astype(np.float64)
        lbfgsb.setulb(m, x, lower, upper, nbd, f, g, FTOL / np.finfo(float).eps, GTOL, wa, iwa, task,
                      lsave, isave, dsave, MAX_LINE_SEARCH_STEPS, ln_task)
        if task[0] == 3:  # f and g at x
            if not np.array_equal(x, last):
                last = x.copy()
                value, gradient = objective(last.copy())
                evaluations += 1
            f, g = value, np.atleast_1d(gradient)
        elif task[0] == 1:  # a new iterate
            iterations += 1
            if iterations >= max_iterations:
                task[0], task[1] = 5, 504
            elif evaluations > MAX_EVALUATIONS:
                task[0], task[1] = 5, 502
        else:
            break
    return x, float(f)
