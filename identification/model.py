"""Deprecated: ``identification.model`` is ``identification.calibrated_model`` (renamed so that "model"
means one thing); this alias goes in the next release."""

import sys
import warnings

from . import calibrated_model as _new

warnings.warn("identification.model is now identification.calibrated_model; "
              "the old name goes in the next release", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _new
