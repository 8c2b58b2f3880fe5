"""The contract of a joint term, and the registry of the kinds that model.json names.

A joint term corrects the geometric model linearly in its parameters theta: the arm at
measured joints q moves as the geometric model at q' = q + B(q, payload) theta, with
generalized errors e + G(q, payload) theta (:mod:`.nongeometric`). It has two halves:

- :class:`JointTerm`, the specification: frozen, chain-independent, equal by value,
  what model.json records. Its ``kind`` is the JSON key (``{"kind": ..., **to_json()}``);
  ``from_json`` reads ``to_json``'s settings back; ``resolved(em)`` makes every choice
  that depends on the chain (the compliance's masses) and ``bind(em)`` gives the basis.
- :class:`TermBasis`, the term bound to one chain: its ``parameters`` (names and units,
  in the parameter layout after the generalized errors) and ``basis(q, payload)``
  (N, n_joints, m); a term whose ``acts_on`` is ``"frames"`` moves the generalized errors
  instead, through ``frame_basis(q, payload)`` (N, 6(n+1), m).

A new term is one module: a :class:`JointTerm` subclass decorated with
:func:`register_term`, and its :class:`TermBasis`. ``tests/test_term_contract.py``
defines one in the test file and runs it through a fit, model.json and predictions.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

if TYPE_CHECKING:
    from ..kinematic_errors import ErrorModel
    from ..parameters import Parameter

__all__ = ["JointTerm", "TermBasis", "TERMS", "register_term", "term_class"]

Array = NDArray[np.float64]


class JointTerm(ABC):
    """A joint term's specification (module docstring)."""

    kind: ClassVar[str]
    """The term's key in model.json and report.json (``"compliance"``, ``"harmonics"``...)."""

    def resolved(self, em: ErrorModel) -> JointTerm:
        """The same term with every choice made for the chain of ``em``: what model.json
        records (the term itself when it has no choice to make)."""
        return self

    @abstractmethod
    def bind(self, em: ErrorModel) -> TermBasis:
        """The term on the chain of ``em``."""

    @abstractmethod
    def to_json(self) -> dict[str, Any]:
        """The term's settings as JSON values, without its ``kind``."""

    @classmethod
    @abstractmethod
    def from_json(cls, value: Mapping[str, Any]) -> JointTerm:
        """The term of ``to_json``'s settings; KeyError, TypeError, ValueError or a
        :class:`ParameterError` when they are wrong."""


class TermBasis(ABC):
    """A joint term bound to one chain (module docstring)."""

    acts_on: ClassVar[str] = "joints"
    """``"joints"``: the term corrects the joint angles (``basis``); ``"frames"``: it moves
    the generalized errors (``frame_basis``)."""
    em: ErrorModel

    @property
    @abstractmethod
    def parameters(self) -> tuple[Parameter, ...]:
        """The term's parameters on this chain, in their order in the layout."""

    @abstractmethod
    def basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """B(q, payload): (N, n_joints, m), the joint corrections per unit of each parameter."""

    def frame_basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """G(q, payload): (N, 6(n+1), m), the generalized errors per unit of each parameter
        (zeros for a term on the joints)."""
        return np.zeros((len(q_rad), 6 * (self.em.n_joints + 1), len(self.parameters)))


TERMS: dict[str, type[JointTerm]] = {}
"""Every registered kind of joint term, by its ``kind``."""

T = TypeVar("T", bound=type[JointTerm])


def register_term(cls: T) -> T:
    """Register the joint term ``cls`` under its ``kind`` (a class decorator); model.json's
    terms of that kind are read with ``cls.from_json``."""
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind:
        raise ParameterError(f"the joint term {cls.__name__} needs a kind (a class attribute, its JSON key)")
    if TERMS.get(kind, cls) is not cls:
        raise ParameterError(f"the joint term kind {kind!r} is {TERMS[kind].__name__}'s already")
    TERMS[kind] = cls
    return cls


def term_class(kind: Any) -> type[JointTerm]:
    """The registered term of ``kind``; a :class:`ParameterError` for any other."""
    if not isinstance(kind, str) or kind not in TERMS:
        raise ParameterError(f"unknown kind {kind!r}")
    return TERMS[kind]
