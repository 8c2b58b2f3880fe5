"""Joint couplings: one joint's angle error proportional to another joint's angle.

dq_i = k_ij q_j, rad per rad, for each pair (i, j) of the term: a cable differential
whose transmission ratios are slightly off turns joint i when joint j moves. On the
Barrett WAM the differentials drive joints 2-3 and 5-6 (:data:`DIFFERENTIAL_PAIRS`:
2 from 3, 3 from 2, 5 from 6, 6 from 5). Linear in k, like the harmonics
(:mod:`.harmonics`); a pair with a joint that is not revolute or not in the chain
gets no parameter.

The constant part of k_ij q_j (q_j's mean over the data) trades with joint i's offset,
a geometric error: the rank test of the fit decides
(:func:`identification.terms.nongeometric.nongeometric_elimination`).

Measured on a Panda twin with the WAM's couplings (``benchmarks/bench_couplings.py``):
with couplings of 3 mrad/rad the term halves the held-out error of harmonics and of the
residual GP; without couplings it costs a little (four parameters fitted to noise), and
cross-validation keeps it out.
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

__all__ = ["DIFFERENTIAL_PAIRS", "JointCouplings", "CouplingBasis"]

Array = NDArray[np.float64]

DIFFERENTIAL_PAIRS = ((1, 2), (2, 1), (4, 5), (5, 4))
"""(corrected joint i, driving joint j), 0-based chain indices: joints 2-3 and 5-6."""


@register_term
@dataclass(frozen=True)
class JointCouplings(JointTerm):
    """dq_i = k_ij q_j for each (i, j) of ``pairs`` (0-based chain joints)."""

    pairs: tuple[tuple[int, int], ...] = DIFFERENTIAL_PAIRS

    def __post_init__(self) -> None:
        if not self.pairs or any(len(p) != 2 or p[0] == p[1] or min(p) < 0 for p in self.pairs):
            raise ParameterError(f"couplings are pairs (i, j) of two different joints (0-based), got "
                                 f"{self.pairs!r}")

    kind: ClassVar[str] = "couplings"

    def bind(self, em: ErrorModel) -> CouplingBasis:
        return CouplingBasis(self, em)

    def to_json(self) -> dict[str, Any]:
        return {"pairs": [list(p) for p in self.pairs]}

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> JointCouplings:
        return cls(tuple((int(i), int(j)) for i, j in value["pairs"]))


@dataclass(frozen=True, eq=False)
class CouplingBasis(TermBasis):
    spec: JointCouplings
    em: ErrorModel

    @cached_property
    def _pairs(self) -> tuple[tuple[int, int], ...]:
        """The pairs of two revolute joints of this chain."""
        revolute = {i for i, t in enumerate(self.em.joint_types) if t == "revolute"}
        return tuple((i, j) for i, j in self.spec.pairs if i in revolute and j in revolute)

    @cached_property
    def parameters(self) -> tuple[Parameter, ...]:
        return tuple(Parameter(f"joint{i + 1}", f"coupling{j + 1}", "", "rad/rad") for i, j in self._pairs)

    def basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """(N, n, m): column m is q_j in joint i's row."""
        out = np.zeros((len(q_rad), self.em.n_joints, len(self._pairs)))
        for m, (i, j) in enumerate(self._pairs):
            out[:, i, m] = q_rad[:, j]
        return out
