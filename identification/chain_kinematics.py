"""Tool placements and parameter Jacobians of an error model's chain for a block of poses at once.

The chain of :mod:`identification.kinematic_errors` is a product of constant placements and
one-dof joint motions: for error frame k < n, with P_k the placement of joint k+1, A_k its
axis alignment, E_k = E(e_k) its error and M_k(q) its motion,

    F_k = J_{k-1} P_k A_k E_k,   J_k = F_k A_k^-1 M_k(q_k),   F_n = J_{n-1} P_tool E_n,

J_{-1} the identity; the tool point p is F_n's origin. Pinocchio gives the constant
placements; their products over a block of poses are array products, one matrix product
per factor for the whole block, and a joint's rotation about its axis a is Rodrigues'
R M(q) = R + sin q (R K) + (1 - cos q) (R K^2), K = [a]x. The derivatives are those of
the augmented model's free flyers (:mod:`identification.kinematic_errors`) written out,
for error frame k with world rotation R_k and origin o_k:

    dp/dt_k = R_k exp3(r_k)^T,   dw/dr_k = R_k Jexp3(r_k),   dp/dr_k = w x (p - o_k),

and for joint k, of world axis w at origin o: dp/dq_k = w x (p - o), angular w (revolute),
or dp/dq_k = w (prismatic). The same numbers as one Pinocchio ``computeFrameJacobian`` per
pose within round-off (tests/test_error_model.py: 1e-12), 1.8-2.3x faster than that bare
Pinocchio call on the augmented model (``benchmarks/bench_speed.py``, section a: all columns /
a point's identifiable ones): a Python call per pose costs more than the arithmetic.

Layout: a block's arrays hold the B poses last, a rotation R as its columns (3, 3, B)
(``axes[j, i, b] = R_b[i, j]``), a vector as (3, B), so that every elementwise step runs
over the block in numpy's inner loop (with the poses first, the loops ran 3 numbers at a
time: a cross product of a block 5x slower) and a product with a constant matrix is one
(k x 3) @ (3 x 3B) BLAS product; J is written in its (B, rows, columns) layout once, by a
transposing copy per row.

Units: metres, as Pinocchio; the translation errors' columns per mm (times 1e-3), as the
augmented model's mapping (:meth:`ErrorModel._to_parameters`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

__all__ = ["Chain", "ChainFrames"]

Array = NDArray[np.float64]
_MM = 1e-3


@dataclass(frozen=True, eq=False)
class _Link:
    """One joint of the chain: the constant placements around its error frame, and its axis."""

    before_error: tuple[Array, Array]
    """P_k A_k: (rotation, translation in m)."""
    after_error: tuple[Array, Array]
    """A_k^-1."""
    axis: Array
    """The joint's axis in its own frame (unit)."""
    revolute: bool


@dataclass(frozen=True, eq=False)
class ChainFrames:
    """A block of B poses' error frames F_k and joint axes, and the tool placement (metres),
    in the block layout (module docstring): a rotation R as its columns ``axes`` (3, 3, B),
    ``axes[j, i, b] = R_b[i, j]``; a vector as (3, B)."""

    frames: list[tuple[Array, Array]]
    """(axes of R_k (3, 3, B), o_k (3, B)) of F_0 .. F_n."""
    joints: list[tuple[Array, Array]]
    """(world axis w (3, B), origin (3, B)) of each joint."""

    @property
    def point(self) -> Array:
        return self.frames[-1][1]


def _se3(placement: pin.SE3) -> tuple[Array, Array]:
    return np.array(placement.rotation), np.array(placement.translation)


def _columns(axes: Array, matrix: Array) -> Array:
    """The columns of R M for the rotations ``axes`` (3, 3, B) and a constant (3, k) M:
    (k, 3, B), one (k x 3) @ (3 x 3B) product."""
    return (matrix.T @ axes.reshape(3, -1)).reshape(len(matrix.T), 3, -1)


def _apply(axes: Array, vector: Array) -> Array:
    """R v for the rotations ``axes`` and a constant v (3,): (3, B)."""
    return (vector @ axes.reshape(3, -1)).reshape(3, -1)


def _compose(axes: Array, origin: Array, placement: tuple[Array, Array]) -> tuple[Array, Array]:
    """(R, o) followed by a constant placement, for every pose of the block."""
    return _columns(axes, placement[0]), origin + _apply(axes, placement[1])


def _cross(w: Array, d: Array) -> Array:
    """w_i x d for the vectors w_i (k, 3, B) and d (3, B): (k, 3, B)."""
    out = np.empty_like(w)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(w[:, j], d[k], out=out[:, i])
        out[:, i] -= w[:, k] * d[j]
    return out


@dataclass(frozen=True, eq=False)
class Chain:
    """The constant part of an error model's chain (:meth:`ErrorModel._chain_kinematics`)."""

    links: tuple[_Link, ...]
    tool: tuple[Array, Array]
    """P_tool: the tool frame's placement on the last joint."""

    @classmethod
    def of(cls, placements: list[pin.SE3], alignments: list[pin.SE3], motions: list[Array],
           tool: pin.SE3) -> Chain:
        """From each joint's placement, alignment and motion subspace (linear; angular)."""
        links = []
        for placement, align, motion in zip(placements, alignments, motions):
            revolute = bool(np.linalg.norm(motion[3:]) > 0.5)
            axis = motion[3:] if revolute else motion[:3]
            links.append(_Link(_se3(placement * align), _se3(align.inverse()),
                               np.asarray(axis, float) / np.linalg.norm(axis), revolute))
        return cls(tuple(links), _se3(tool))

    def frames(self, x: Array, q: Array) -> ChainFrames:
        """The error frames, joint axes and tool placement at errors ``x`` (6(n+1),) for the
        block of chain configurations ``q`` (B, n)."""
        axes, origin = _identity(len(q))
        frames, joints = [], []
        for k, link in enumerate(self.links):
            axes, origin = _compose(axes, origin, _product(link.before_error, _error(x, k)))
            frames.append((axes, origin))
            axes, origin = _compose(axes, origin, link.after_error)
            joints.append((_apply(axes, link.axis), origin))
            axes, origin = _move(axes, origin, link, q[:, k], joints[-1][0])
        axes, origin = _compose(axes, origin, _product(self.tool, _error(x, len(self.links))))
        frames.append((axes, origin))
        return ChainFrames(frames, joints)

    def placements(self, x: Array, q: Array) -> tuple[Array, Array]:
        """The tool's rotations (B, 3, 3) and points (B, 3) m: :meth:`frames` without the
        error frames (one product per joint: P_k A_k E_k A_k^-1 folded into one)."""
        axes, origin = _identity(len(q))
        for k, link in enumerate(self.links):
            folded = _product(_product(link.before_error, _error(x, k)), link.after_error)
            axes, origin = _compose(axes, origin, folded)
            axis = None if link.revolute else _apply(axes, link.axis)
            axes, origin = _move(axes, origin, link, q[:, k], axis)
        axes, origin = _compose(axes, origin, _product(self.tool, _error(x, len(self.links))))
        return axes.transpose(2, 1, 0), origin.T

    def jacobian(self, x: Array, q: Array, rows: int, with_joints: bool,
                 columns: NDArray[np.intp] | None = None, out: Array | None = None) -> tuple[Array, Array]:
        """Tool points (B, 3) m and J (B, rows, 6(n+1) [+ n]) in LOCAL_WORLD_ALIGNED, the
        columns as the augmented model's mapped to the parameters (module docstring); with
        ``columns``, only those, in that order (only they are computed); into ``out`` if given.

        The block's columns are made as (columns, rows, B) and written into J's layout by
        transposing copies."""
        found = self.frames(x, q)
        n_frames, p = len(found.frames), found.point
        n_all = 6 * n_frames + (len(self.links) if with_joints else 0)
        wanted = np.arange(n_all) if columns is None else np.asarray(columns, dtype=np.intp)
        block = np.empty((len(wanted), rows, len(q)))

        def put(where: slice | NDArray[np.intp], linear: Array, angular: Array | None) -> None:
            """Wanted columns of J (their linear (k, 3, B) and angular parts) at ``where``."""
            block[where, :3] = linear
            if rows == 6:
                block[where, 3:] = 0.0 if angular is None else angular

        for k, (axes, origin) in enumerate(found.frames):
            r = x[6 * k + 3: 6 * k + 6]
            if (pick := _pick(wanted, 6 * k, 3)) is not None:  # only the wanted columns made
                put(pick[0], _columns(axes, (pin.exp3(r).T * _MM)[:, pick[1]]), None)
            if (pick := _pick(wanted, 6 * k + 3, 3)) is not None:
                w = _columns(axes, pin.Jexp3(r)[:, pick[1]])
                put(pick[0], _cross(w, p - origin), w)
        for k, ((axis, origin), link) in enumerate(zip(found.joints, self.links) if with_joints else ()):
            if (pick := _pick(wanted, 6 * n_frames + k, 1)) is not None:
                w = axis[None]
                put(pick[0], _cross(w, p - origin) if link.revolute else w, w if link.revolute else None)
        jac = np.empty((len(q), rows, len(wanted))) if out is None else out
        for row in range(rows):  # a row at a time: 0.6 ms a block against 1.1 for one transposing copy
            jac[:, row] = block[:, row].T
        return p.T, jac


_Pick = tuple[slice | NDArray[np.intp], slice | NDArray[np.intp]]


def _pick(wanted: NDArray[np.intp], first: int, size: int) -> _Pick | None:
    """Where the full J's columns first .. first + size - 1 go among the ``wanted`` ones, and
    which of them: (places, indices among the size), slices where both are runs (a copy, not
    a gather and a scatter); None where none is wanted."""
    where = np.flatnonzero((wanted >= first) & (wanted < first + size))
    if not where.size:
        return None
    source = wanted[where] - first
    if np.all(np.diff(where) == 1) and np.all(np.diff(source) == 1):
        return slice(int(where[0]), int(where[-1]) + 1), slice(int(source[0]), int(source[-1]) + 1)
    return where, source


def _identity(n: int) -> tuple[Array, Array]:
    """The identity placement at each of ``n`` poses, in the block layout."""
    return np.repeat(np.eye(3)[:, :, None], n, axis=2), np.zeros((3, n))


def _product(first: tuple[Array, Array], second: tuple[Array, Array]) -> tuple[Array, Array]:
    """The constant placement ``first`` then ``second``."""
    return first[0] @ second[0], first[1] + first[0] @ second[1]


def _move(axes: Array, origin: Array, link: _Link, q: Array, axis: Array | None) -> tuple[Array, Array]:
    """(R, o) moved by the joint ``link`` by ``q`` (B,): R M(q) for a revolute joint (about a
    coordinate axis, two columns turned; else Rodrigues), o + q w for a prismatic one
    (``axis``: its world axis w, (3, B)). About a coordinate axis, ``axes`` is turned in
    place: the callers pass an array of their own, just made, that nothing else holds."""
    if not link.revolute:
        return axes, origin + axis * q  # type: ignore[operator]  # given for a prismatic joint
    s, c = np.sin(q), np.cos(q)
    along = np.flatnonzero(link.axis)
    if len(along) == 1:  # about +-e_i: columns j, k of R turned, R e_i kept
        i = int(along[0])
        j, k = (i + 1) % 3, (i + 2) % 3
        s = s * link.axis[i]
        turned = s * axes[j]
        axes[j] *= c
        axes[j] += s * axes[k]
        axes[k] *= c
        axes[k] -= turned
        return axes, origin
    k1 = pin.skew(link.axis)
    return axes + s * _columns(axes, k1) + (1.0 - c) * _columns(axes, k1 @ k1), origin


def _error(x: Array, k: int) -> tuple[Array, Array]:
    """E(e_k): (exp3(r), t in m)."""
    e = x[6 * k: 6 * k + 6]
    return np.asarray(pin.exp3(e[3:])), e[:3] * _MM
