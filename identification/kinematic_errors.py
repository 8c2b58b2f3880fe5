"""The generalized error model of a serial chain (Meggiolaro & Dubowsky 2000).

Frames. For a chain of n joints from the model's root to the tool frame, error frame k
(k = 0 .. n-1) is the frame in which joint k+1 moves, just before its motion (its URDF
``origin``), turned about the shortest arc so that its z axis is the joint axis; error
frame n is the tool frame. For the bundled TA-40 these are exactly the DH frames 0..6.
Every error frame carries the 6 errors of :mod:`ta40_pin.generalized_errors`:
``frame{k}.trans_x|y|z`` in mm and ``frame{k}.rot_x|y|z`` in rad, so
``frame{k}.rot_z`` is always a rotation about joint k+1's axis.

The real chain is nominal placements with E(e_k) appended on the right of each error
frame. This module computes it with an *augmented* Pinocchio model: a free-flyer joint
is inserted at every error frame, whose configuration is E(e_k). One call of
``pinocchio.computeFrameJacobian`` on that model gives, per pose, the tool placement
(exact, at any error values) and the derivatives with respect to all 6(n+1) errors
(the free-flyer columns: body twists of the error frames), from which the derivative
with respect to the parameters (t, r) follows by the chain rule
d/dt = J_v R(r)^T and d/dr = J_w Jexp3(r). That is the reference, pose by pose
(:meth:`ErrorModel._evaluate_per_pose`, :meth:`ErrorModel.placements_per_pose`); the
same numbers for many poses at once, within round-off, come from array products over
blocks of poses (:mod:`identification.chain_kinematics`), 1.8-2.3x faster than a bare
Pinocchio Jacobian call per pose (``benchmarks/bench_speed.py``, section a).

Units: parameters in mm and rad, positions in mm, Jacobians in mm/mm and mm/rad (the
angular rows of a full-pose Jacobian in rad/mm and rad/rad).
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import InputShapeError, NonFiniteError, ParameterError, URDFError
from ta40_pin.generalized_errors import error_transform
from ta40_pin.kinematics import check_configurations
from ta40_pin.robot import Robot

from .chain_kinematics import Chain
from .linalg import pose_blocks
from .parameters import ParameterLayout, geometric_layout

__all__ = ["ErrorModel", "parameter_names", "MAX_TRANSLATION_MM", "MAX_ROTATION_RAD"]

_MM = 1e-3
MAX_TRANSLATION_MM = 1e9
"""A translation error beyond 1000 km (100 times any instrument's range) is a glitch."""
MAX_ROTATION_RAD = 1e4
"""A rotation error beyond 1e4 rad (as a joint's travel, identification.checks.MAX_JOINT_RAD)
is a glitch: beyond about 1e154 its square overflows and the transforms give NaN."""

_REACH_MM: weakref.WeakKeyDictionary[Robot, float] = weakref.WeakKeyDictionary()
""":attr:`ErrorModel.reach_mm` by robot (a Robot is immutable, and every ErrorModel of it
has the same reach): each calibration builds its error models anew, a rehearsal 100 times."""


_AUGMENTED: weakref.WeakKeyDictionary[Robot, tuple[Any, threading.local]] = weakref.WeakKeyDictionary()
""":attr:`ErrorModel._augmented` and its per-thread Pinocchio data by robot: every ErrorModel of a
robot has the same augmented model (a function of the robot alone), and a data of it costs 4 ms.
Only the per-pose (frame-term) evaluations build one: a geometric model's frames and Jacobians
come from :class:`~identification.chain_kinematics.Chain`."""


def parameter_names(n_frames: int) -> list[str]:
    """``frame0.trans_x`` ... ``frame{n_frames-1}.rot_z``, frame by frame."""
    return list(geometric_layout(n_frames).names)


def _axis_alignment(axis: NDArray[np.float64]) -> pin.SE3:
    """Rotation taking z onto ``axis`` by the shortest arc (identity when axis = z; pi about x
    when axis = -z)."""
    z = np.array([0.0, 0.0, 1.0])
    rotation = pin.Quaternion.FromTwoVectors(z, axis / np.linalg.norm(axis)).toRotationMatrix()
    return pin.SE3(rotation, np.zeros(3))


def _joint_motion(joint: pin.JointModel) -> NDArray[np.float64]:
    """Motion subspace (linear; angular) of a one-dof joint, in its own frame."""
    data = joint.createData()
    joint.calc(data, np.zeros(joint.nq))
    return np.asarray(data.S).reshape(6)


def _joint_axis(joint: pin.JointModel) -> NDArray[np.float64]:
    """Axis of a one-dof joint in its own frame."""
    s = _joint_motion(joint)
    return s[3:] if np.linalg.norm(s[3:]) > 0.5 else s[:3]


@dataclass(frozen=True, eq=False)
class ErrorModel:
    """Generalized errors on the chain of ``robot`` from its root to its tool frame."""

    robot: Robot
    has_joint_terms: ClassVar[bool] = False
    """Joint terms beyond the geometric errors: an :class:`identification.terms.NonGeometricModel`
    says True (asked of the model, so that a geometric calibration imports no terms)."""

    # ---- structure ---------------------------------------------------------------
    @cached_property
    def chain(self) -> tuple[int, ...]:
        """Pinocchio joint indices from the root to the tool's parent joint."""
        model = self.robot.model
        joint = model.frames[self.robot.tool_frame_id].parentJoint
        chain = []
        while joint > 0:
            chain.append(joint)
            joint = model.parents[joint]
        chain.reverse()
        for j in chain:
            if model.joints[j].nv != 1 or model.joints[j].nq != 1:
                raise URDFError(
                    self.robot.source,
                    f"joint {model.names[j]!r} is not revolute or prismatic "
                    f"({model.joints[j].shortname()})",
                )
        if not chain:
            raise URDFError(self.robot.source, "the tool frame is not moved by any joint")
        return tuple(chain)

    @property
    def n_joints(self) -> int:
        return len(self.chain)

    @property
    def n_frames(self) -> int:
        return self.n_joints + 1

    @property
    def n_parameters(self) -> int:
        return 6 * self.n_frames

    @cached_property
    def layout(self) -> ParameterLayout:
        """The 6(n+1) generalized errors, frame by frame (:mod:`identification.parameters`)."""
        return geometric_layout(self.n_frames)

    @cached_property
    def names(self) -> list[str]:
        return list(self.layout.names)

    @cached_property
    def joint_types(self) -> tuple[str, ...]:
        """'revolute' or 'prismatic' for each joint of the chain."""
        out = []
        for j in self.chain:
            s = _joint_motion(self.robot.model.joints[j])
            out.append("revolute" if np.linalg.norm(s[3:]) > 0.5 else "prismatic")
        return tuple(out)

    @cached_property
    def alignments(self) -> tuple[pin.SE3, ...]:
        """For each joint of the chain, the rotation from its frame to error frame z = axis."""
        return tuple(
            _axis_alignment(_joint_axis(self.robot.model.joints[j])) for j in self.chain
        )

    @property
    def joint_names(self) -> list[str]:
        """Names of the chain's joints, root to tool: the order of every ``q_rad`` here."""
        return [self.robot.model.names[j] for j in self.chain]

    @property
    def q_indices(self) -> NDArray[np.intp]:
        """Where each chain joint sits in the full model's configuration vector."""
        return np.array([self.robot.model.joints[j].idx_q for j in self.chain])

    @property
    def lower_rad(self) -> NDArray[np.float64]:
        return self.robot.lower_rad[self.q_indices]

    @property
    def upper_rad(self) -> NDArray[np.float64]:
        return self.robot.upper_rad[self.q_indices]

    @cached_property
    def reach_mm(self) -> float:
        """Largest distance of the nominal tool from error frame 0 over 2000 random poses, mm
        (computed once per robot)."""
        reach = _REACH_MM.get(self.robot)
        if reach is None:
            q = self.random_configurations(2000, seed=0)
            zero = np.zeros(self.n_parameters)
            origin = self.error_frames(zero, q[:1])[0, 0, :3, 3]
            reach = _REACH_MM[self.robot] = float(np.linalg.norm(self.positions_mm(zero, q) - origin,
                                                                 axis=1).max())
        return reach

    def random_configurations(self, n: int, seed: int = 0) -> NDArray[np.float64]:
        """``n`` chain configurations uniform over the joint limits: (n, n_joints), rad."""
        rng = np.random.default_rng(seed)
        return rng.uniform(self.lower_rad, self.upper_rad, size=(n, self.n_joints))

    def check_parameters(self, x: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(x, float)
        if x.shape != (self.n_parameters,):
            raise InputShapeError(f"the parameter vector ({self.n_parameters} entries: 6 per frame, "
                                  f"frames 0..{self.n_joints})",
                                  f"({self.n_parameters},)", x.shape)
        if not np.all(np.isfinite(x)):
            raise NonFiniteError(f"parameter {self.names[int(np.argmin(np.isfinite(x)))]}",
                                 (int(np.argmin(np.isfinite(x))),))
        bound = np.where(np.asarray(self.layout.units) == "mm", MAX_TRANSLATION_MM, MAX_ROTATION_RAD)
        beyond = np.flatnonzero(np.abs(x) > bound)
        if beyond.size:
            i, unit = int(beyond[0]), self.layout[int(beyond[0])].unit
            raise ParameterError(f"parameter {self.names[i]} is {x[i]:.6g} {unit}: beyond any arm's or "
                                 f"instrument's error (|value| <= {bound[i]:g} {unit}): a glitch")
        return x

    # ---- the augmented model -----------------------------------------------------
    @property  # not cached here: a pickled copy's robot is another, whose own it takes (_shared)
    def _augmented(self) -> tuple[pin.Model, int, NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """(model, tool frame id, q index of each chain joint, q and v index of each error), shared
        by the error models of one robot (:data:`_AUGMENTED`)."""
        return self._shared[0]

    @cached_property
    def _shared(self) -> tuple[Any, threading.local]:
        """:attr:`_augmented` and :attr:`_thread_data`, as every error model of this robot has them."""
        shared = _AUGMENTED.get(self.robot)
        if shared is None:
            shared = _AUGMENTED[self.robot] = (self._augmented_model(), threading.local())
        return shared

    def _augmented_model(self) -> tuple[pin.Model, int, NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        src = self.robot.model
        aug = pin.Model()
        aug.name = src.name + "_with_errors"
        new_index = {0: 0}
        joint_q, err_q, err_v = [], [], []
        for k, j in enumerate(self.chain):
            align = self.alignments[k]
            parent = new_index[src.parents[j]]
            err = aug.addJoint(parent, pin.JointModelFreeFlyer(), src.jointPlacements[j] * align,
                               f"error_frame{k}")
            jid = aug.addJoint(err, src.joints[j], align.inverse(), src.names[j])
            new_index[j] = jid
            err_q.append(aug.joints[err].idx_q)
            err_v.append(aug.joints[err].idx_v)
            joint_q.append(aug.joints[jid].idx_q)
        tool = src.frames[self.robot.tool_frame_id]
        last = new_index[self.chain[-1]]
        err = aug.addJoint(last, pin.JointModelFreeFlyer(), tool.placement, f"error_frame{self.n_joints}")
        err_q.append(aug.joints[err].idx_q)
        err_v.append(aug.joints[err].idx_v)
        fid = aug.addFrame(pin.Frame("tool", err, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        return aug, fid, np.array(joint_q), np.array(err_q), np.array(err_v)

    @property
    def _thread_data(self) -> threading.local:
        return self._shared[1]

    def __getstate__(self) -> dict[str, Any]:
        """The model as pickled and deep-copied: without its robot's per-thread data (a
        thread-local cannot be pickled; a copy's robot is another, which makes its own)."""
        state = dict(self.__dict__)
        state.pop("_shared", None)
        return state

    def _augmented_data(self) -> pin.Data:
        """A Pinocchio data of the augmented model, made once per robot and thread (issue 22:
        making one costs 4 ms, its second-order tensors being nv^3, and an error model is
        evaluated dozens of times a calibration, its robot's other error models too). Every
        algorithm here writes what it reads, as from pose to pose within one call, so the
        numbers are those of a new one."""
        local = self._thread_data
        if not hasattr(local, "data"):
            local.data = self._augmented[0].createData()
        return local.data

    @cached_property
    def _joint_v(self) -> NDArray[np.int64]:
        """Velocity index of each chain joint in the augmented model."""
        aug = self._augmented[0]
        return np.array([aug.joints[aug.getJointId(self.robot.model.names[j])].idx_v for j in self.chain])

    def _augmented_q(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        aug, _, _, err_q, _ = self._augmented
        q = pin.neutral(aug)
        for k in range(self.n_frames):
            q[err_q[k]: err_q[k] + 7] = pin.SE3ToXYZQUAT(error_transform(x[6 * k: 6 * k + 6]))
        return q

    def _parameter_blocks(
        self, x: NDArray[np.float64]
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """Per frame, (d(body translation)/d(t) in m/mm, d(body rotation)/d(r)).

        For E = SE3(exp3(r), t): a change dt is the body translation exp3(r)^T dt and a
        change dr the body rotation Jexp3(r) dr.
        """
        blocks = []
        for k in range(self.n_frames):
            r = x[6 * k + 3: 6 * k + 6]
            blocks.append((pin.exp3(r).T * _MM, pin.Jexp3(r)))
        return blocks

    # ---- predictions and Jacobians ----------------------------------------------
    def evaluate(self, x: ArrayLike, q_rad: ArrayLike, rows: int = 3, columns: ArrayLike | None = None,
                 payload_kg: ArrayLike | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tool positions and the parameter Jacobian for the arm with errors ``x``.

        ``q_rad`` holds the chain's joints in chain order, (N, n_joints).
        Returns ``(positions_mm, J)``: positions (N, 3) in the root frame, and J
        (N, rows, 6(n+1)) in LOCAL_WORLD_ALIGNED (rows 3: position; 6: and orientation);
        with ``columns`` (parameter indices), only those columns of J, in that order.
        ``payload_kg`` (N,) is ignored: a geometric arm does not bend under its payload
        (:class:`identification.terms.NonGeometricModel` does).
        """
        x = self.check_parameters(x)
        q, _ = check_configurations(q_rad, self.n_joints)
        return self._evaluate_geometric(x, q, rows, with_joints=False, columns=columns)

    def _evaluate_geometric(self, x: np.ndarray, q: np.ndarray, rows: int, with_joints: bool,
                            columns: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) mm and J (N, rows, 6(n+1) [+ n]): the generalized errors' columns,
        then, ``with_joints``, d(tool)/d(q_i) of each chain joint (mm/rad or mm/m); with
        ``columns``, only those columns of J, in that order.

        A block of poses (:data:`identification.linalg.POSE_BLOCK`) at a time, by array
        products over the block (:mod:`identification.chain_kinematics`): the numbers of one
        ``computeFrameJacobian`` per pose on the augmented model (:meth:`_evaluate_per_pose`)
        within round-off, a pose's independent of the poses evaluated with it.
        """
        chain = self._chain_kinematics
        picked = None if columns is None else np.asarray(columns, dtype=np.intp)
        n_columns = 6 * self.n_frames + (self.n_joints if with_joints else 0)
        positions_mm = np.empty((len(q), 3))
        jac = np.empty((len(q), rows, n_columns if picked is None else len(picked)))
        for block in pose_blocks(len(q)):
            point, _ = chain.jacobian(x, q[block], rows, with_joints, picked, out=jac[block])
            positions_mm[block] = point / _MM
        jac[:, :3] /= _MM
        return positions_mm, jac

    @property
    def basis_bytes_per_pose(self) -> int:
        """Memory of what :meth:`at_poses` keeps for one pose: none for a geometric model."""
        return 0

    def at_poses(self, q_rad: NDArray[np.float64], payload_kg: NDArray[np.float64] | None) -> ErrorModel:
        """This model, for evaluations at the poses ``q_rad`` (and ``payload_kg``) again and again
        (a fit's block of rows, at each of its steps), passed as these same arrays: a model whose
        prediction has parts that depend on the poses alone computes them once
        (:meth:`identification.terms.NonGeometricModel.at_poses`). A geometric model: itself."""
        return self

    @cached_property
    def _chain_kinematics(self) -> Chain:
        """The chain's constant placements and joint axes, for :meth:`_evaluate_geometric`."""
        model = self.robot.model
        return Chain.of([model.jointPlacements[j] for j in self.chain], list(self.alignments),
                        [_joint_motion(model.joints[j]) for j in self.chain],
                        model.frames[self.robot.tool_frame_id].placement)

    def _to_parameters(self, x: np.ndarray, with_joints: bool) -> np.ndarray:
        """(nv, 6(n+1) [+ n]): the augmented model's velocity columns mapped to d/d(parameters)
        (the chain rule of the module docstring) and, ``with_joints``, to d/dq; the chain
        joints' own columns map to 0 unless asked for."""
        aug, _, _, _, err_v = self._augmented
        n_geometric = 6 * self.n_frames
        to_parameters = np.zeros((aug.nv, n_geometric + (self.n_joints if with_joints else 0)))
        for k, (d_trans, d_rot) in enumerate(self._parameter_blocks(x)):
            v = err_v[k]
            to_parameters[v: v + 3, 6 * k: 6 * k + 3] = d_trans
            to_parameters[v + 3: v + 6, 6 * k + 3: 6 * k + 6] = d_rot
        if with_joints:
            to_parameters[self._joint_v, n_geometric + np.arange(self.n_joints)] = 1.0
        return to_parameters

    def _evaluate_per_pose(self, x_poses: np.ndarray, q: np.ndarray, rows: int,
                           with_joints: bool) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_evaluate_geometric` with errors of their own at every pose, ``x_poses``
        (N, 6(n+1)): frame errors that change with the pose (a generalized compliance,
        :mod:`identification.terms.generalized`). Exact, one Pinocchio call per pose as
        there, but the error transforms and their derivatives are made pose by pose."""
        aug, fid, joint_q, _, err_v = self._augmented
        data = self._augmented_data()
        n_columns = 6 * self.n_frames + (self.n_joints if with_joints else 0)
        base = self.robot.model.jointPlacements[self.chain[0]] * self.alignments[0]
        v0 = err_v[0]
        positions_mm = np.empty((len(q), 3))
        jac = np.empty((len(q), rows, n_columns))
        for i, (xi, qi) in enumerate(zip(x_poses, q)):
            qa = self._augmented_q(xi)
            qa[joint_q] = qi
            full = pin.computeFrameJacobian(aug, data, qa, fid, pin.LOCAL_WORLD_ALIGNED)
            to_parameters = self._to_parameters(xi, with_joints)
            o0 = (base * error_transform(xi[:6])).translation
            w, c = full[3:, v0 + 3: v0 + 6], full[:3, v0 + 3: v0 + 6]
            positions_mm[i] = (o0 - 0.5 * np.cross(w, c, axis=0).sum(axis=1)) / _MM
            jac[i] = full[:rows] @ to_parameters
        jac[:, :3] /= _MM
        return positions_mm, jac

    def error_frames(self, x: ArrayLike, q_rad: ArrayLike) -> NDArray[np.float64]:
        """World placements of error frames 0..n, each with its own error applied.

        Shape (N, n+1, 4, 4), translations in mm; at zero errors these are the nominal
        error frames (for the TA-40, the DH frames 0..6). A block of poses at a time by array
        products (:meth:`Chain.frames`): the placements of Pinocchio's ``forwardKinematics``
        on the augmented model within round-off (tests/test_error_model.py), without its data.
        """
        x = self.check_parameters(x)
        q, _ = check_configurations(q_rad, self.n_joints)
        out = np.zeros((len(q), self.n_frames, 4, 4))
        out[..., 3, 3] = 1.0
        for block in pose_blocks(len(q)):
            for k, (axes, origin) in enumerate(self._chain_kinematics.frames(x, q[block]).frames):
                out[block, k, :3, :3] = axes.transpose(2, 1, 0)
                out[block, k, :3, 3] = origin.T / _MM
        return out

    def placements(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None
                   ) -> NDArray[np.float64]:
        """Tool placements (N, 4, 4) in the root frame, translations in mm (``payload_kg``
        ignored, as in :meth:`evaluate`)."""
        x = self.check_parameters(x)
        q, _ = check_configurations(q_rad, self.n_joints)
        return self._placements(x, q)

    def _placements(self, x: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Tool placements (N, 4, 4), mm, a block of poses at a time by array products
        (:mod:`identification.chain_kinematics`; Pinocchio's pose by pose:
        :meth:`placements_per_pose`)."""
        out = np.zeros((len(q), 4, 4))
        out[:, 3, 3] = 1.0
        for block in pose_blocks(len(q)):
            out[block, :3, :3], point = self._chain_kinematics.placements(x, q[block])
            out[block, :3, 3] = point / _MM
        return out

    def placements_per_pose(self, x_poses: NDArray[np.float64], q: NDArray[np.float64]
                            ) -> NDArray[np.float64]:
        """:meth:`placements` with errors of their own at every pose, ``x_poses`` (N, 6(n+1))
        (a generalized compliance), on one Pinocchio data: (N, 4, 4), translations in mm."""
        aug, fid, joint_q, _, _ = self._augmented
        data = self._augmented_data()
        out = np.empty((len(q), 4, 4))
        for i, (xi, qi) in enumerate(zip(x_poses, q)):
            qa = self._augmented_q(xi)
            qa[joint_q] = qi
            pin.forwardKinematics(aug, data, qa)
            out[i] = pin.updateFramePlacement(aug, data, fid).homogeneous
        out[:, :3, 3] /= _MM
        return out

    def positions_mm(self, x: ArrayLike, q_rad: ArrayLike, payload_kg: ArrayLike | None = None
                     ) -> NDArray[np.float64]:
        """Tool positions (N, 3) in mm in the root frame, for the arm with errors ``x``
        (``payload_kg`` is ignored, as in :meth:`evaluate`)."""
        return self.placements(x, q_rad)[:, :3, 3]

    def jacobian(self, x: ArrayLike, q_rad: ArrayLike, rows: int = 3, columns: ArrayLike | None = None,
                 payload_kg: ArrayLike | None = None) -> NDArray[np.float64]:
        """d(tool position[, orientation])/d(parameters): (N, rows, 6(n+1)), or the ``columns``."""
        return self.evaluate(x, q_rad, rows=rows, columns=columns, payload_kg=payload_kg)[1]

    # ---- the perturbed model as a plain Pinocchio model --------------------------
    def perturbed_model(self, x: ArrayLike) -> pin.Model:
        """A new Pinocchio model of the arm with errors ``x`` folded into its placements.

        Joint k+1's placement becomes placement * A E(e_k) A^-1 (A: axis alignment) and the
        tool frame's placement * E(e_n). The robot's own model is not touched.
        """
        x = self.check_parameters(x)
        model = pin.Model(self.robot.model)
        for k, j in enumerate(self.chain):
            model.jointPlacements[j] = model.jointPlacements[j] * self.error_in_joint_frame(x, k)
        fid = self.robot.tool_frame_id
        model.frames[fid].placement = model.frames[fid].placement * error_transform(x[6 * self.n_joints:])
        return model

    def error_in_joint_frame(self, x: ArrayLike, k: int) -> pin.SE3:
        """E(e_k) expressed in joint k+1's own (URDF origin) frame: A E A^-1, metres."""
        align = self.alignments[k]
        return align * error_transform(np.asarray(x, float)[6 * k: 6 * k + 6]) * align.inverse()
