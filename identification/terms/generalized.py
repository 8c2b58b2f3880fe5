"""Meggiolaro's generalized compliance: each frame's 6 errors linear in the wrench it carries.

Meggiolaro, Jaffe & Dubowsky (1999) model a large arm's deflection in the generalized
errors themselves: the errors of error frame k are e_k = e_k,0 + C_k w_k(q, payload),
w_k the wrench (force in N, moment in N m) that the chain beyond frame k exerts on it,
expressed in frame k at its origin, and C_k a 6 x 6 compliance matrix. It holds link
bending (a tilt across the joint axis under a moment), which a joint compliance cannot;
the joint compliance is one of its entries (``frame{k}.rot_z_per_mz``: rotation about
the axis per moment about it).

The wrenches are Pinocchio's RNEA at zero velocity and acceleration (``pin.rnea``,
``data.f``: the force each joint transmits to its subtree, in its frame), moved into
error frame k (joint k+1's placement, z on its axis), with the masses of
:mod:`.compliance` (URDF inertias or lumped point masses) and the payload on the tool.
A chain of n joints has 36 n parameters: most of them the poses cannot tell from the
geometric errors or from each other, and the rank test of the fit keeps the rest
(:func:`identification.terms.nongeometric_elimination`).

The frame errors change with the pose, so the model is evaluated pose by pose
(:meth:`identification.kinematic_errors.ErrorModel._evaluate_per_pose`): exact, and slower than
the joint terms (a few tens of microseconds a pose more).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.generalized_errors import ERROR_NAMES

from ..parameters import Parameter
from .compliance import (
    ComplianceBasis,
    GravityCompliance,
    Payload,
    mass_settings_from_json,
    mass_settings_json,
)
from .term import JointTerm, TermBasis, register_term

if TYPE_CHECKING:
    from ..kinematic_errors import ErrorModel

__all__ = ["WRENCH_NAMES", "GeneralizedCompliance", "GeneralizedBasis"]

Array = NDArray[np.float64]

WRENCH_NAMES = ("fx", "fy", "fz", "mx", "my", "mz")
"""The wrench's components: force (N), then moment (N m), in the error frame's axes."""


@register_term
@dataclass(frozen=True)
class GeneralizedCompliance(JointTerm):
    """Frame errors linear in the transmitted wrench, frames 0 .. n-1 (module docstring)."""

    masses: str = "auto"
    lumped_masses_kg: tuple[float, ...] | None = None
    payload: Payload = field(default_factory=Payload)

    kind: ClassVar[str] = "generalized"

    def resolved(self, em: ErrorModel) -> GeneralizedCompliance:
        masses = GravityCompliance(self.masses, self.lumped_masses_kg, self.payload).resolved(em)
        return GeneralizedCompliance(masses.masses, masses.lumped_masses_kg, masses.payload)

    def bind(self, em: ErrorModel) -> GeneralizedBasis:
        return GeneralizedBasis(self.resolved(em), em)

    def to_json(self) -> dict[str, Any]:
        return mass_settings_json(self.masses, self.lumped_masses_kg, self.payload)

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> GeneralizedCompliance:
        return cls(*mass_settings_from_json(value))


def _unit(error: str, wrench: str) -> str:
    length = "mm" if error.startswith("trans") else "rad"
    return f"{length}/N" if wrench.startswith("f") else f"{length}/(N m)"


@dataclass(frozen=True, eq=False)
class GeneralizedBasis(TermBasis):
    """The term bound to a chain: its 36 n parameters and, per pose, the frame errors per
    unit of each (``frame_basis``)."""

    spec: GeneralizedCompliance
    em: ErrorModel

    acts_on: ClassVar[str] = "frames"

    @cached_property
    def parameters(self) -> tuple[Parameter, ...]:
        return tuple(Parameter(f"frame{k}", f"{e}_per", w, _unit(e, w))
                     for k in range(self.em.n_joints) for e in ERROR_NAMES for w in WRENCH_NAMES)

    @cached_property
    def _models(self) -> tuple[pin.Model, pin.Model]:
        spec = GravityCompliance(self.spec.masses, self.spec.lumped_masses_kg, self.spec.payload)
        return ComplianceBasis(spec, self.em)._models

    def wrenches(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """(N, n, 6): the wrench each error frame 0 .. n-1 carries, in its own axes (N, N m)."""
        em = self.em
        arm, unit = self._models
        mass = self.spec.payload.mass_kg if payload_kg is None else np.asarray(payload_kg, float)
        masses = np.broadcast_to(mass, (len(q_rad),))
        frames = [em.robot.model.jointPlacements[j] * em.alignments[k] for k, j in enumerate(em.chain)]
        zero = np.zeros(arm.nv)
        out = np.empty((len(q_rad), em.n_joints, 6))
        data_arm, data_unit = arm.createData(), unit.createData()
        full = pin.neutral(arm)
        for i, qi in enumerate(q_rad):
            full[em.q_indices] = qi
            pin.rnea(arm, data_arm, full, zero, zero)
            if masses[i] != 0:
                pin.rnea(unit, data_unit, full, zero, zero)
            for k, j in enumerate(em.chain):
                force = data_arm.f[j]
                if masses[i] != 0:
                    force = force + data_unit.f[j] * float(masses[i])
                in_frame = frames[k].actInv(data_arm.liMi[j].act(force))
                out[i, k, :3], out[i, k, 3:] = in_frame.linear, in_frame.angular
        return out

    def frame_basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """(N, 6(n+1), m): the generalized errors per unit of each parameter."""
        w = self.wrenches(q_rad, payload_kg)
        n = self.em.n_joints
        out = np.zeros((len(q_rad), 6 * (n + 1), len(self.parameters)))
        for k in range(n):
            for a in range(6):
                out[:, 6 * k + a, 36 * k + 6 * a: 36 * k + 6 * a + 6] = w[:, k]
        return out

    def basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """No joint corrections: (N, n, m) zeros."""
        return np.zeros((len(q_rad), self.em.n_joints, len(self.parameters)))
