"""Deprecated: ``identification.error_model`` is ``identification.kinematic_errors`` (renamed so that "model"
means one thing); this alias goes in the next release."""

from . import kinematic_errors as _new
from ._deprecated import alias

alias(__name__, _new)
