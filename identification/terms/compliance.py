"""Joint compliance driven by gravity: dq_i = c_i tau_i(q, payload) (Meggiolaro et al. 1999).

A large arm bends under its own weight and its payload. The simplest model of it that
a calibration can identify is one compliance per joint: the joint turns by c_i (rad/Nm,
or m/N for a prismatic joint) times the gravity torque tau_i it holds,
tau = g(q) from Pinocchio's ``computeGeneralizedGravity`` (gravity 9.81 m/s^2 along -z
of the root frame, :mod:`ta40_pin.dynamics`).

Masses: the URDF's own inertias (``masses="urdf"``; ``"auto"`` picks it when the chain's
links weigh at least :data:`URDF_MASS_MIN_KG` in all), else lumped point masses at the
origins of the chain's links, 1 kg each unless given (``"lumped"``): calibration URDFs
rarely carry real inertias, and since the deflection is c_i tau_i, each c_i absorbs the
scale of the torques on joint i (what it cannot absorb is a wrong *distribution* of the masses along the arm).

Payload: a point mass on the tool, ``mass_kg`` at ``com_m`` in the tool frame (m); the
per-pose ``payload_kg`` column of a measurement file overrides the mass pose by pose.
Its torque is mass times the torque of 1 kg at the centre of mass, so one more gravity
call per pose.

The torques come from the nominal arm: the geometric errors change them by a fraction
of a per cent, far below what a compliance of a few per cent of the deflection holds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.dynamics import gravity_torques, lumped_mass_model
from ta40_pin.errors import ParameterError

from ..parameters import Parameter
from .term import JointTerm, TermBasis, register_term

if TYPE_CHECKING:
    from ..kinematic_errors import ErrorModel

__all__ = ["MASS_SOURCES", "GravityCompliance", "Payload", "ComplianceBasis", "chain_mass_kg",
           "mass_settings_json", "mass_settings_from_json"]

Array = NDArray[np.float64]

MASS_SOURCES = ("auto", "urdf", "lumped")

URDF_MASS_MIN_KG = 1.0
"""``auto`` takes the URDF's inertias when the chain's links weigh at least this much in
total: a real arm weighs kilograms, while placeholder inertias (1 g a link, as the
bundled TA-40 URDF has, so that simulators load it) carry no information."""


@dataclass(frozen=True)
class Payload:
    """A point mass on the tool: ``mass_kg`` at ``com_m`` (x, y, z in the tool frame, m)."""

    mass_kg: float = 0.0
    com_m: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass_kg) and self.mass_kg >= 0):
            raise ParameterError(f"the payload mass must be a finite number of kg >= 0, got {self.mass_kg}")
        com = tuple(float(c) for c in self.com_m)
        if len(com) != 3 or not np.all(np.isfinite(com)):
            raise ParameterError(f"the payload centre of mass must be 3 finite numbers (m), got {self.com_m}")
        object.__setattr__(self, "com_m", com)


def mass_settings_json(masses: str, lumped_masses_kg: tuple[float, ...] | None,
                       payload: Payload) -> dict[str, Any]:
    """The masses and payload of a compliance term as JSON values (model.json)."""
    lumped = None if lumped_masses_kg is None else list(lumped_masses_kg)
    return {"masses": masses, "lumped_masses_kg": lumped,
            "payload": {"mass_kg": payload.mass_kg, "com_m": list(payload.com_m)}}


def mass_settings_from_json(value: Mapping[str, Any]) -> tuple[str, tuple[float, ...] | None, Payload]:
    """(masses, lumped_masses_kg, payload) of :func:`mass_settings_json`'s values."""
    lumped = value["lumped_masses_kg"]
    payload = Payload(float(value["payload"]["mass_kg"]), tuple(map(float, value["payload"]["com_m"])))
    return value["masses"], None if lumped is None else tuple(lumped), payload


@register_term
@dataclass(frozen=True)
class GravityCompliance(JointTerm):
    """One compliance per chain joint against its gravity torque (module docstring)."""

    masses: str = "auto"
    """``urdf``, ``lumped`` or ``auto`` (the URDF's inertias when the chain has mass)."""
    lumped_masses_kg: tuple[float, ...] | None = None
    """One point mass per chain joint, at its link's origin; 1 kg each if None."""
    payload: Payload = field(default_factory=Payload)

    def __post_init__(self) -> None:
        if self.masses not in MASS_SOURCES:
            raise ParameterError(f"masses must be one of {', '.join(MASS_SOURCES)}, not {self.masses!r}")
        if self.lumped_masses_kg is not None:
            masses = tuple(float(m) for m in self.lumped_masses_kg)
            if not all(np.isfinite(m) and m >= 0 for m in masses):
                raise ParameterError(f"lumped masses must be finite numbers of kg >= 0, got {masses}")
            object.__setattr__(self, "lumped_masses_kg", masses)

    kind: ClassVar[str] = "compliance"

    def resolved(self, em: ErrorModel) -> GravityCompliance:
        """The same term with ``masses`` decided (``auto`` -> ``urdf`` or ``lumped``) and the
        lumped masses spelled out: what model.json records."""
        masses = self.masses
        if masses == "auto":
            masses = "urdf" if chain_mass_kg(em) >= URDF_MASS_MIN_KG else "lumped"
        lumped = None
        if masses == "lumped":
            lumped = self.lumped_masses_kg or (1.0,) * em.n_joints
            if len(lumped) != em.n_joints:
                raise ParameterError(f"{len(lumped)} lumped masses for a chain of {em.n_joints} joints")
        return GravityCompliance(masses, lumped, self.payload)

    def bind(self, em: ErrorModel) -> ComplianceBasis:
        return ComplianceBasis(self.resolved(em), em)

    def to_json(self) -> dict[str, Any]:
        return mass_settings_json(self.masses, self.lumped_masses_kg, self.payload)

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> GravityCompliance:
        return cls(*mass_settings_from_json(value))


def chain_mass_kg(em: ErrorModel) -> float:
    """Total mass of the URDF inertias of the chain's links (0 for most calibration URDFs)."""
    return float(sum(em.robot.model.inertias[j].mass for j in em.chain))


@dataclass(frozen=True, eq=False)
class ComplianceBasis(TermBasis):
    """The compliance term bound to one chain: its parameters and its basis."""

    spec: GravityCompliance
    em: ErrorModel

    @cached_property
    def parameters(self) -> tuple[Parameter, ...]:
        units = {"revolute": "rad/Nm", "prismatic": "m/N"}
        return tuple(Parameter(f"joint{i + 1}", "compliance", "", units[t])
                     for i, t in enumerate(self.em.joint_types))

    @cached_property
    def _models(self) -> tuple[pin.Model, pin.Model]:
        """(the arm's mass model, a model holding only 1 kg at the payload's centre of mass)."""
        em, robot = self.em, self.em.robot
        if self.spec.masses == "urdf":
            arm = pin.Model(robot.model)
        else:
            arm = lumped_mass_model(robot, em.chain, self.spec.lumped_masses_kg)
        unit = lumped_mass_model(robot, [])
        tool = robot.model.frames[robot.tool_frame_id]
        com = tool.placement.act(np.asarray(self.spec.payload.com_m, float))
        unit.inertias[tool.parentJoint] = pin.Inertia(1.0, com, np.zeros((3, 3)))
        return arm, unit

    def torques(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """Gravity torques on the chain's joints, (N, n): N m (revolute), N (prismatic)."""
        arm, unit = self._models
        full = np.tile(pin.neutral(arm), (len(q_rad), 1))
        full[:, self.em.q_indices] = q_rad
        v = [arm.joints[j].idx_v for j in self.em.chain]
        tau = gravity_torques(arm, full)[:, v]
        mass = self.spec.payload.mass_kg if payload_kg is None else np.asarray(payload_kg, float)
        if np.any(mass != 0):
            tau = tau + np.reshape(mass, (-1, 1)) * gravity_torques(unit, full)[:, v]
        return tau

    def basis(self, q_rad: Array, payload_kg: Array | None = None) -> Array:
        """(N, n, n): dq = basis @ c, the torques on the diagonal."""
        tau = self.torques(q_rad, payload_kg)
        out = np.zeros((len(q_rad), self.em.n_joints, self.em.n_joints))
        idx = np.arange(self.em.n_joints)
        out[:, idx, idx] = tau
        return out
