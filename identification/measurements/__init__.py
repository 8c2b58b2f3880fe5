"""Deprecated: ``identification.measurements`` is ``identification.instruments`` (renamed so that "model"
means one thing); this alias and its submodules go in the next release."""

import importlib
import pkgutil
import sys
import warnings

from .. import instruments as _new

warnings.warn("identification.measurements is now identification.instruments; "
              "the old name goes in the next release", DeprecationWarning, stacklevel=2)
for _module in pkgutil.iter_modules(_new.__path__):
    sys.modules[f"{__name__}.{_module.name}"] = importlib.import_module(
        f"{_new.__name__}.{_module.name}")
sys.modules[__name__] = _new
