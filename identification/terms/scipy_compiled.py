"""scipy's compiled modules that the residual GP calls, loaded without their packages.

``import scipy.linalg`` and ``import scipy.optimize`` cost about 0.5 s of CPU together (their
``__init__`` load every routine and decorate them), a fifth of a default 1,000-pose
calibration, whose GP needs three compiled routines: L-BFGS-B and LAPACK's Cholesky
factor and solve (issue 22). For the scipy versions in :data:`DIRECT_VERSIONS`,
:func:`compiled` loads such a module (``scipy/optimize/_lbfgsb``, ``scipy/linalg/_flapack``)
from its file alone; the callers (:mod:`.lbfgsb`, :mod:`.residual_gp`) call it as scipy's
Python functions do, so with the same arguments the same compiled code gives the same bits
(tested against scipy's functions). Another version, or a file that is not there, gives
None: the callers then use scipy's functions. A module loaded is entered in
``sys.modules`` under its own name: a later ``import scipy.linalg`` takes it from there, and
:func:`identification.threads.single_blas_thread` sees that modules were loaded and limits
the BLAS library it brings.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

__all__ = ["compiled", "cholesky", "cho_solve", "DIRECT_VERSIONS"]

Array = NDArray[np.float64]

DIRECT_VERSIONS = ((1, 17),)
"""scipy (major, minor) versions whose Python wrappers the callers' calls copy."""

_loaded: dict[str, ModuleType | None] = {}


def compiled(package: str, name: str) -> ModuleType | None:
    """scipy's compiled module ``scipy.<package>.<name>``, or None (module docstring); from
    ``sys.modules`` when scipy's package is imported already."""
    full = f"scipy.{package}.{name}"
    if full not in _loaded:
        _loaded[full] = _load(package, name)
    return _loaded[full]


def _load(package: str, name: str) -> ModuleType | None:
    import scipy

    version = tuple(int(part) for part in scipy.__version__.split(".")[:2] if part.isdigit())
    if version not in DIRECT_VERSIONS:
        return None
    full = f"scipy.{package}.{name}"
    if f"scipy.{package}" in sys.modules or full in sys.modules:
        return importlib.import_module(full)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = Path(scipy.__file__).parent / package / f"{name}{suffix}"
        if path.is_file():
            loader = importlib.machinery.ExtensionFileLoader(full, str(path))
            spec = importlib.util.spec_from_file_location(full, path, loader=loader)
            if spec is None:
                return None
            module = importlib.util.module_from_spec(spec)
            loader.exec_module(module)
            sys.modules[full] = module
            return module
    return None


def cholesky(a: Array, lower: bool) -> Array:
    """``scipy.linalg.cholesky(a, lower, check_finite=False)`` of a float64 square ``a``:
    LAPACK's dpotrf called as scipy calls it."""
    flapack = compiled("linalg", "_flapack")
    if flapack is None:
        import scipy.linalg

        return np.asarray(scipy.linalg.cholesky(a, lower=lower, check_finite=False))
    a1 = np.asarray(a)
    c, info = flapack.dpotrf(a1, lower=lower, overwrite_a=_copied(a1, a), clean=True)
    if info > 0:
        raise np.linalg.LinAlgError(f"{info}-th leading minor of the array is not positive definite")
    if info < 0:
        raise ValueError(f'LAPACK reported an illegal value in {-info}-th argument on entry to "POTRF".')
    return np.asarray(c)


def cho_solve(c: Array, b: Array, lower: bool, check_finite: bool = True) -> Array:
    """``scipy.linalg.cho_solve((c, lower), b, check_finite=check_finite)`` for float64 arrays:
    LAPACK's dpotrs called as scipy calls it."""
    flapack = compiled("linalg", "_flapack")
    if flapack is None:
        import scipy.linalg

        return np.asarray(scipy.linalg.cho_solve((c, lower), b, check_finite=check_finite))
    as_array = np.asarray_chkfinite if check_finite else np.asarray
    b1, c1 = as_array(b), as_array(c)
    if c1.ndim != 2 or c1.shape[0] != c1.shape[1] or c1.shape[1] != b1.shape[0]:
        raise ValueError(f"incompatible dimensions ({c1.shape} and {b1.shape})")
    x, info = flapack.dpotrs(c1, b1, lower=lower, overwrite_b=_copied(b1, b))
    if info != 0:
        raise ValueError(f"illegal value in {-info}th argument of internal potrs")
    return np.asarray(x)


def _copied(array: Array, original: Array) -> bool:
    """scipy's ``_datacopied``: whether ``array = asarray(original)`` is a copy of its own."""
    if array is original:
        return False
    if not isinstance(original, np.ndarray) and hasattr(original, "__array__"):
        return False
    return array.base is None
