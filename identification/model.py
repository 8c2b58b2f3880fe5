"""Deprecated: ``identification.model`` is ``identification.calibrated_model`` (renamed so that "model"
means one thing); this alias goes in the next release."""

from . import calibrated_model as _new
from ._deprecated import alias

alias(__name__, _new)
