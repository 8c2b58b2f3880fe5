"""Deprecated: ``identification.measurements`` is ``identification.instruments`` (renamed so that "model"
means one thing); this alias and its submodules go in the next release."""

from .. import instruments as _new
from .._deprecated import alias

alias(__name__, _new)
