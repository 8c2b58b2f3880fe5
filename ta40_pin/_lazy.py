"""Package exports loaded on first use (PEP 562), shared by ta40_pin and identification."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from typing import Any


def lazy_exports(
    package: str, exports: dict[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package`` whose ``exports`` map name -> submodule."""

    def __getattr__(name: str) -> Any:  # a lazily imported name: a function, class or constant
        if name in exports:
            return getattr(importlib.import_module(f".{exports[name]}", package), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:  # the names loaded already (its globals: submodules, constants) and the rest
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__


def instance_of_loaded(obj: object, module: str, name: str) -> bool:
    """``isinstance(obj, module.name)``, without importing ``module`` when it is not loaded: then
    no object of that class, nor of a subclass, can exist (issue 22: a check for an instrument
    that a calibration of points never uses)."""
    loaded = sys.modules.get(module)
    return loaded is not None and isinstance(obj, getattr(loaded, name))  # a renamed class: an error
