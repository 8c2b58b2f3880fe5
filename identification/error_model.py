"""Deprecated: ``identification.error_model`` is ``identification.kinematic_errors`` (renamed so that "model"
means one thing); this alias goes in the next release."""

import sys
import warnings

from . import kinematic_errors as _new

warnings.warn("identification.error_model is now identification.kinematic_errors; "
              "the old name goes in the next release", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _new
