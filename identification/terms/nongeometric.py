"""The generalized error model with joint-angle corrections: compliance and transmission.

Non-geometric terms are corrections of the joint angles, linear in their parameters
theta: the arm at measured angles q moves as the geometric model at

    q' = q + B(q, payload) theta,

with B the (n, m) basis of each term (:mod:`.compliance`: gravity torques on the
diagonal; :mod:`.harmonics`: sin(k q_i), cos(k q_i)). The parameter vector is the
6(n+1) generalized errors, then theta, in one layout
(:mod:`identification.parameters`: ``joint2.compliance`` in rad/Nm, ``joint1.sin1`` in
rad), so one fit identifies them all, with one covariance. Every term implements the
contract of :mod:`.term` (its basis, what it acts on, its JSON) and is read from
model.json by the kind it registered.

Jacobian: d(tool)/d(theta) = J_q(x, q') B(q), J_q the tool's derivative with respect
to the joints on the augmented model, from the same ``computeFrameJacobian`` call that
gives the generalized errors' columns; B does not depend on theta or x, so the
Jacobian is exact (tests check it by finite differences).

:class:`NonGeometricModel` is an :class:`~identification.kinematic_errors.ErrorModel` with a
longer parameter vector, so the estimator, the robust fit and the record take it as
they are; :meth:`perturbed_model` and the calibrated URDF carry the geometric part.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import InputShapeError, NonFiniteError, ParameterError
from ta40_pin.kinematics import check_configurations
from ta40_pin.robot import Robot

from ..kinematic_errors import ErrorModel
from ..parameters import ParameterLayout, geometric_layout
from ..redundancy import IdentifiableSet, dependent_columns
from .compliance import GravityCompliance, Payload
from .couplings import JointCouplings
from .generalized import GeneralizedCompliance
from .harmonics import JointHarmonics
from .term import JointTerm, TermBasis, term_class

__all__ = ["MODELS", "NonGeometricModel", "error_model_for", "model_terms", "nongeometric_elimination",
           "terms_from_json", "terms_to_json", "DEPENDENCE_RTOL"]

Array = NDArray[np.float64]


MODELS = ("geometric", "compliance", "harmonic1", "harmonic", "full", "coupled")
"""The candidate models, smallest first: geometric errors only; + one compliance per
joint; + first harmonics; + first and second harmonics; + compliance and both; coupled:
both harmonics and the couplings of joints 2-3 and 5-6 (:mod:`.couplings`, a cable
differential's)."""
OTHER_MODELS = ("generalized",)
"""Models that can be asked for but are no candidate of ``auto``: Meggiolaro's
generalized compliance (:mod:`.generalized`), 36 parameters a joint, for comparison."""


def model_terms(name: str, payload: Payload | None = None, masses: str = "auto",
                lumped_masses_kg: tuple[float, ...] | None = None) -> tuple[JointTerm, ...]:
    """The joint terms of the model ``name`` (one of :data:`MODELS`)."""
    compliance = GravityCompliance(masses, lumped_masses_kg, payload or Payload())
    terms: dict[str, tuple[JointTerm, ...]] = {
        "geometric": (),
        "compliance": (compliance,),
        "harmonic1": (JointHarmonics(1),),
        "harmonic": (JointHarmonics(2),),
        "full": (compliance, JointHarmonics(2)),
        "coupled": (JointHarmonics(2), JointCouplings()),
        "generalized": (GeneralizedCompliance(masses, lumped_masses_kg, payload or Payload()),),
    }
    if name not in terms:
        raise ParameterError(f"no model {name!r}; the models are {', '.join(MODELS + OTHER_MODELS)} "
                             "(or auto)")
    return terms[name]


def terms_to_json(terms: tuple[JointTerm, ...]) -> list[dict[str, Any]]:
    """The terms as JSON values (model.json, report.json): each its kind, then its settings
    (:meth:`~.term.JointTerm.to_json`)."""
    return [{"kind": t.kind, **t.to_json()} for t in terms]


def terms_from_json(values: Any, where: str) -> tuple[JointTerm, ...]:
    """The terms of :func:`terms_to_json`, each read by the class registered for its kind
    (:func:`~.term.register_term`); a :class:`ParameterError` names ``where`` and the entry
    that is wrong."""
    if not isinstance(values, list):
        raise ParameterError(f"{where}: 'terms' must be a list")
    out: list[JointTerm] = []
    for i, v in enumerate(values):
        try:
            out.append(term_class(v["kind"]).from_json(v))
        except (KeyError, TypeError, ValueError, ParameterError) as err:
            raise ParameterError(f"{where}: terms[{i}] is not a joint term ({err.__class__.__name__}: "
                                 f"{err})") from err
    return tuple(out)


def error_model_for(robot: Robot, name: str = "geometric", payload: Payload | None = None,
                    masses: str = "auto", lumped_masses_kg: tuple[float, ...] | None = None) -> ErrorModel:
    """The error model ``name`` (:data:`MODELS`) of ``robot``: a plain
    :class:`~identification.kinematic_errors.ErrorModel` for ``geometric``."""
    terms = model_terms(name, payload, masses, lumped_masses_kg)
    return NonGeometricModel(robot, terms) if terms else ErrorModel(robot)


@dataclass(frozen=True, eq=False)
class NonGeometricModel(ErrorModel):
    """Generalized errors and joint-angle terms on the chain of ``robot`` (module docstring)."""

    terms: tuple[JointTerm, ...] = ()
    has_joint_terms: ClassVar[bool] = True

    @cached_property
    def geometric(self) -> ErrorModel:
        """The same chain with its generalized errors only."""
        return ErrorModel(self.robot)

    @cached_property
    def resolved_terms(self) -> tuple[JointTerm, ...]:
        """The terms with every choice made for this chain (masses), as model.json has them."""
        return tuple(t.resolved(self) for t in self.terms)

    @cached_property
    def _bases(self) -> tuple[TermBasis, ...]:
        return tuple(t.bind(self) for t in self.terms)

    @property
    def n_geometric(self) -> int:
        return 6 * self.n_frames

    @property
    def n_parameters(self) -> int:
        return len(self.layout)

    @cached_property
    def layout(self) -> ParameterLayout:
        extra = tuple(p for b in self._bases for p in b.parameters)
        return ParameterLayout(geometric_layout(self.n_frames).parameters + extra)

    def check_parameters(self, x: ArrayLike) -> Array:
        x = np.asarray(x, float)
        if x.shape != (self.n_parameters,):
            raise InputShapeError(f"the parameter vector ({self.n_geometric} generalized errors, then "
                                  f"{self.n_parameters - self.n_geometric} joint terms)",
                                  f"({self.n_parameters},)", x.shape)
        if not np.all(np.isfinite(x)):
            bad = int(np.argmin(np.isfinite(x)))
            raise NonFiniteError(f"parameter {self.names[bad]}", (bad,))
        return x

    @cached_property
    def has_frame_terms(self) -> bool:
        """Whether a term changes the frames' errors with the pose (a generalized compliance)."""
        return any(b.acts_on == "frames" for b in self._bases)

    def basis(self, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> Array:
        """B(q, payload): (N, n_joints, m), the joint corrections per unit of each term
        (zero columns for a term on the frames)."""
        q, _ = check_configurations(q_rad, self.n_joints)
        payload = _payload(payload_kg, len(q))
        parts = [b.basis(q, payload) for b in self._bases]
        return np.concatenate(parts, axis=2) if parts else np.zeros((len(q), self.n_joints, 0))

    def frame_basis(self, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> Array:
        """G(q, payload): (N, 6(n+1), m), the generalized errors per unit of each term (zero
        columns for a joint term)."""
        q, _ = check_configurations(q_rad, self.n_joints)
        payload = _payload(payload_kg, len(q))
        return np.concatenate([b.frame_basis(q, payload) for b in self._bases], axis=2)

    def joint_corrections(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None
                          ) -> Array:
        """dq = B(q, payload) theta: (N, n_joints), rad (m for a prismatic joint)."""
        x = self.check_parameters(x)
        fixed = self._fixed_bases(q_rad, payload_kg)
        basis = fixed[0] if fixed is not None else self.basis(q_rad, payload_kg)
        return np.einsum("njm,m->nj", basis, x[self.n_geometric:])

    def frame_errors(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> Array:
        """The generalized errors at each pose, (N, 6(n+1)): x's own, plus G(q) theta."""
        x = self.check_parameters(x)
        q, _ = check_configurations(q_rad, self.n_joints)
        if not self.has_frame_terms:
            return np.tile(x[: self.n_geometric], (len(q), 1))
        fixed = self._fixed_bases(q_rad, payload_kg)
        frame_basis = fixed[1] if fixed is not None else None  # made with the terms on the frames
        if frame_basis is None:
            frame_basis = self.frame_basis(q, payload_kg)
        return x[: self.n_geometric] + np.einsum("npm,m->np", frame_basis, x[self.n_geometric:])

    @property
    def basis_bytes_per_pose(self) -> int:
        """Memory of the bases :meth:`at_poses` keeps for one pose: B's n x m and, with terms on
        the frames, G's 6(n+1) x m doubles (m terms)."""
        m = self.n_parameters - self.n_geometric
        return 8 * m * (self.n_joints + (self.n_geometric if self.has_frame_terms else 0))

    def at_poses(self, q_rad: Array, payload_kg: Array | None) -> NonGeometricModel:
        """A copy of this model (what it has computed shared) whose evaluations at exactly these
        arrays (the same objects, unchanged: :meth:`evaluate`, :meth:`placements`,
        :meth:`joint_corrections`, :meth:`frame_errors`) take the terms' bases B(q) and G(q)
        computed here once, not at each call: a fit evaluates each block of its rows at every
        step, and the bases (a gravity torque per pose from Pinocchio, sines of the joints) do
        not change (the same numbers: the same calls on the same poses)."""
        q, _ = check_configurations(q_rad, self.n_joints)
        bases = (self.basis(q, payload_kg), self.frame_basis(q, payload_kg) if self.has_frame_terms else None)
        _ = self.geometric  # computed before the copy, which shares it (its chain, its Pinocchio model)
        bound = copy.copy(self)
        bound.__dict__["_poses_bases"] = (q_rad, payload_kg, bases)
        return bound

    def _fixed_bases(self, q_rad: ArrayLike,
                     payload_kg: ArrayLike | None) -> tuple[Array, Array | None] | None:
        """B(q) and G(q) (None without terms on the frames) as :meth:`at_poses` made them, if
        ``q_rad`` and ``payload_kg`` are its arrays; None otherwise."""
        fixed = self.__dict__.get("_poses_bases")
        if fixed is not None and fixed[0] is q_rad and fixed[1] is payload_kg:
            return fixed[2]  # type: ignore[no-any-return]
        return None

    def _bases_of(self, q_rad: ArrayLike, q: Array,
                  payload_kg: ArrayLike | None) -> tuple[Array, Array | None]:
        """B(q) and (with terms on the frames) G(q): those :meth:`at_poses` made, for its arrays."""
        fixed = self._fixed_bases(q_rad, payload_kg)
        if fixed is not None:
            return fixed
        return self.basis(q, payload_kg), self.frame_basis(q, payload_kg) if self.has_frame_terms else None

    def evaluate(self, x: ArrayLike, q_rad: ArrayLike, rows: int = 3, columns: ArrayLike | None = None,
                 payload_kg: ArrayLike | None = None) -> tuple[Array, Array]:
        """Tool positions (N, 3) mm and J (N, rows, p): the generalized errors' columns at
        q' = q + dq, then J_q(q') B(q) for the joint terms (module docstring), and
        J_e G(q) for terms on the frames' errors."""
        x = self.check_parameters(x)
        q, _ = check_configurations(q_rad, self.n_joints)
        basis, frame_basis = self._bases_of(q_rad, q, payload_kg)
        theta = x[self.n_geometric:]
        q_bent = q + np.einsum("njm,m->nj", basis, theta)
        if frame_basis is not None:
            errors = x[: self.n_geometric] + np.einsum("npm,m->np", frame_basis, theta)
            positions, jac = self.geometric._evaluate_per_pose(errors, q_bent, rows, with_joints=True)
        else:
            positions, jac = self.geometric._evaluate_geometric(x[: self.n_geometric], q_bent, rows,
                                                                with_joints=True)
        geometric, joints = jac[..., : self.n_geometric], jac[..., self.n_geometric:]
        terms = np.einsum("nrj,njm->nrm", joints, basis)
        if frame_basis is not None:
            terms += np.einsum("nrp,npm->nrm", geometric, frame_basis)
        full = np.concatenate([geometric, terms], axis=2)
        if columns is not None:
            full = full[:, :, np.asarray(columns, dtype=int)]
        return positions, full

    def placements(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> Array:
        q_bent = self._bent(x, q_rad, payload_kg)
        if not self.has_frame_terms:
            return self.geometric.placements(np.asarray(x, float)[: self.n_geometric], q_bent)
        return self.geometric.placements_per_pose(self.frame_errors(x, q_rad, payload_kg), q_bent)

    def positions_mm(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> Array:
        if self.has_frame_terms:
            return self.evaluate(x, q_rad, payload_kg=payload_kg)[0]
        return self.placements(x, q_rad, payload_kg)[:, :3, 3]

    def error_frames(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None) -> Array:
        q_bent = self._bent(x, q_rad, payload_kg)
        if not self.has_frame_terms:
            return self.geometric.error_frames(np.asarray(x, float)[: self.n_geometric], q_bent)
        errors = self.frame_errors(x, q_rad, payload_kg)
        return np.concatenate([self.geometric.error_frames(e, qi[None]) for e, qi in zip(errors, q_bent)])

    def perturbed_model(self, x: ArrayLike) -> pin.Model:
        """The geometric part folded into the placements (a URDF cannot carry the rest)."""
        return self.geometric.perturbed_model(self.check_parameters(x)[: self.n_geometric])

    def _bent(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None) -> Array:
        q, _ = check_configurations(q_rad, self.n_joints)
        return q + self.joint_corrections(x, q_rad, payload_kg)


def _payload(payload_kg: ArrayLike | None, n: int) -> Array | None:
    if payload_kg is None:
        return None
    payload = np.asarray(payload_kg, float)
    if payload.shape != (n,):
        raise InputShapeError("payload_kg", f"({n},)", payload.shape)
    if not np.all(np.isfinite(payload)):
        raise NonFiniteError("payload_kg", (int(np.argmin(np.isfinite(payload))),))
    return payload


DEPENDENCE_RTOL = 1e-3
"""A joint term whose unit-norm column has less than this outside the span of the kept
columns is eliminated: its value would be known 1000 times worse than alone."""


NOT_SEPARABLE = "joint term not separable from the geometric errors (or zero) at these poses: numerical rank"
"""Why :func:`nongeometric_elimination` eliminates a term, unless told otherwise."""


def nongeometric_elimination(em: NonGeometricModel, identifiable: IdentifiableSet, design: Array,
                             rtol: float = DEPENDENCE_RTOL, rule: str = NOT_SEPARABLE) -> IdentifiableSet:
    """``identifiable`` without the joint terms the poses cannot separate from the rest.

    ``design`` is the (rows N, p) Jacobian at zero errors of every parameter of ``em`` at
    the data's poses, or its triangular factor R (the same test: J = Q R). QR of the
    unit-norm columns in order, the identifiable geometric errors first, then the joint
    terms (:func:`identification.redundancy.dependent_columns`):
    a term dependent on the geometric errors (or on earlier terms) is eliminated, never a
    geometric error in favour of a term. A term with a zero column (a joint whose axis
    is vertical carries no gravity torque) is eliminated the same way, for ``rule``.
    """
    geometric = [i for i in identifiable.indices if i < em.n_geometric]
    terms = [i for i in identifiable.indices if i >= em.n_geometric]
    if not terms:
        return identifiable
    order = geometric + terms
    dependent = dependent_columns(design[:, order], rtol)
    drop = [em.names[order[j]] for j in dependent if order[j] >= em.n_geometric]
    return identifiable.without(drop, rule) if drop else identifiable
