"""Joint transmission errors: harmonics of each joint's own angle.

dq_i = sum_k (a_ik sin(k q_i) + b_ik cos(k q_i)), k = 1 .. order, rad, for every revolute
joint of the chain: an eccentric gear or pulley (first order), an oval one or a
harmonic drive's two-per-turn error (second order); significant on cable and harmonic
drives. A prismatic joint has no angle and gets none.

A constant term is the joint's offset, already a geometric error (frame rot_z); whether
a harmonic can be told apart from the geometric errors depends on the joint's range in
the data and on the chain, so it is left to the rank test of the fit
(:func:`identification.terms.nongeometric.nongeometric_elimination`), like every
parameter.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

from ..parameters import Parameter
from .term import JointTerm, TermBasis, register_term

if TYPE_CHECKING:
    from ..kinematic_errors import ErrorModel

__all__ = ["JointHarmonics", "HarmonicBasis"]

Array = NDArray[np.float64]


@register_term
@dataclass(frozen=True)
class JointHarmonics(JointTerm):
    """Harmonics 1 .. ``order`` of every revolute joint's angle."""

    order: int = 2

    def __post_init__(self) -> None:
        if self.order not in (1, 2, 3):
            raise ParameterError(f"the harmonic order must be 1, 2 or 3, got {self.order}")

    kind: ClassVar[str] = "harmonics"

    def bind(self, em: ErrorModel) -> HarmonicBasis:
        return HarmonicBasis(self, em)

    def to_json(self) -> dict[str, Any]:
        return {"order": self.order}

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> JointHarmonics:
        return cls(int(value["order"]))


@dataclass(frozen=True, eq=False)
class HarmonicBasis(TermBasis):
    spec: JointHarmonics
    em: ErrorModel

    @cached_property
    def _terms(self) -> tuple[tuple[int, int, str], ...]:
        """(joint, order k, 'sin' or 'cos') of each parameter, joint by joint."""
        return tuple((i, k, f) for i, t in enumerate(self.em.joint_types) if t == "revolute"
                     for k in range(1, self.spec.order + 1) for f in ("sin", "cos"))

    @cached_property
    def parameters(self) -> tuple[Parameter, ...]:
        return tuple(Parameter(f"joint{i + 1}", f"{f}{k}", "", "rad") for i, k, f in self._terms)

    def basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """(N, n, m): column m is sin(k q_i) or cos(k q_i) in joint i's row."""
        out = np.zeros((len(q_rad), self.em.n_joints, len(self._terms)))
        for m, (i, k, f) in enumerate(self._terms):
            out[:, i, m] = np.sin(k * q_rad[:, i]) if f == "sin" else np.cos(k * q_rad[:, i])
        return out
