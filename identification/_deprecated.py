"""Old module names that import their renamed module for one more release (issue 20's renames:
measurements -> instruments, models -> terms, error_model -> kinematic_errors, model ->
calibrated_model), each with a DeprecationWarning."""

from __future__ import annotations

import importlib
import pkgutil
import sys
import warnings
from types import ModuleType


def alias(old: str, new: ModuleType) -> None:
    """Make the module named ``old`` be ``new`` (and, for a package, each of its submodules
    ``old.X`` be ``new.X``), warning its importer."""
    warnings.warn(f"{old} is now {new.__name__}; the old name goes in the next release", DeprecationWarning,
                  stacklevel=3)
    for module in pkgutil.iter_modules(getattr(new, "__path__", [])):
        sys.modules[f"{old}.{module.name}"] = importlib.import_module(f"{new.__name__}.{module.name}")
    sys.modules[old] = new
