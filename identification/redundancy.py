"""Which generalized errors can be identified: two independent answers that must agree.

*Analytical* (:func:`analytical_elimination`), from the chain's structure (Meggiolaro &
Dubowsky 2000; error frame k has z along joint k+1's axis, see
:mod:`identification.kinematic_errors`):

1. revolute joint k+1: frame k's ``trans_z`` and ``rot_z`` (along and about the axis)
   commute with the joint's rotation, so they move exactly into frame k+1;
2. prismatic joint k+1: frame k's ``trans_x``, ``trans_y``, ``trans_z`` and ``rot_z``
   commute with the joint's translation and move into frame k+1;
3. position-only measurement: the tool frame's three rotations do not move the point;
4. position-only measurement with the point on the last (revolute) joint's axis, at
   height h along it: tilting frame n-1 about its x (y) axis moves the point like a
   translation of -h along y (+h along x): ``rot_x`` and ``rot_y`` of frame n-1 combine
   with its ``trans_y`` and ``trans_x``. A point within ``axis_tolerance_mm`` of the axis
   counts as on it: with a lever that short the tilt is not identifiable at any
   realistic noise level. The rule repeats down the chain while the point stays on the
   axes: a point on the axes of joints n and n-1 (a wrist centre, for a tool frame at
   the intersection of the wrist axes) is moved by neither, and frame n-2's tilts
   combine with its translations as well. This rule is first order: see the note below.

*Numerical* (:func:`numerical_elimination`): rank and column-pivoted QR of the
column-scaled identification Jacobian stacked over random poses. An instrument with
parameters of its own (reflector offsets, planes) always estimates them: the rank is
that of the arm's columns once the instrument's columns are projected out.

Because the choice of which parameter of a redundant pair to keep is not unique, the two
are compared by rank and by the predictions they can make (tests), never as name lists.

Note on rule 4: rules 1-3 are exact for finite errors; rule 4 holds to first order.
With a tool point off the axis by millimetres of *error* and a tilt of tenths of a
degree, the reduced model misses micrometres to tenths of a millimetre (tilt x offset);
:mod:`identification.onaxis` tests the removed tilts against the data and restores them
when the data see them (``calibrate_measurements`` does).
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ta40_pin.generalized_errors import ERROR_NAMES
from ta40_pin.robot import Robot

from .elimination import Elimination, absorbed_by_next, error_frames_at_zero, tool_on_axes
from .instruments import MeasurementModel, measurement_model
from .kinematic_errors import ErrorModel
from .threads import single_blas_thread

__all__ = [
    "Elimination",
    "IdentifiableSet",
    "analytical_elimination",
    "numerical_elimination",
    "stacked_jacobian",
    "column_scales",
    "dependent_columns",
    "error_frames_at_zero",
    "rank_difference",
    "tool_on_axes",
    "without_instrument",
]

@dataclass(frozen=True)
class IdentifiableSet:
    """The parameters kept for a robot, measurement type and tool point."""

    names: tuple[str, ...]
    indices: tuple[int, ...]
    eliminated: tuple[Elimination, ...]
    measurement: str
    method: str

    @property
    def count(self) -> int:
        return len(self.names)

    def without(self, names: Iterable[str], rule: str) -> IdentifiableSet:
        """A new set with ``names`` moved to the eliminated ones, for ``rule``."""
        drop = set(names)
        keep = [(n, i) for n, i in zip(self.names, self.indices) if n not in drop]
        return IdentifiableSet(
            names=tuple(n for n, _ in keep),
            indices=tuple(i for _, i in keep),
            eliminated=self.eliminated + tuple(Elimination(n, rule) for n in names),
            measurement=self.measurement,
            method=self.method,
        )

    def restoring(self, em: ErrorModel, names: Iterable[str]) -> IdentifiableSet:
        """A new set with the eliminated ``names`` kept again (in the layout's order)."""
        back = set(names)
        kept = set(self.names) | back
        indices = tuple(i for i, name in enumerate(em.names) if name in kept)
        return IdentifiableSet(
            names=tuple(em.names[i] for i in indices),
            indices=indices,
            eliminated=tuple(e for e in self.eliminated if e.parameter not in back),
            measurement=self.measurement,
            method=self.method,
        )


_CHAIN_ELIMINATIONS: weakref.WeakKeyDictionary[Robot, dict[str, Elimination]] = weakref.WeakKeyDictionary()
"""Rules 1 and 2 by robot: they depend on the chain alone (a Robot is immutable), and each
calibration builds its error models anew, a rehearsal 100 times."""


def _chain_eliminations(em: ErrorModel) -> dict[str, Elimination]:
    """Rules 1 and 2: each joint's own motions, absorbed by the next frame (not to be changed:
    shared between the calls on one robot)."""
    cached = _CHAIN_ELIMINATIONS.get(em.robot)
    if cached is not None:
        return cached
    frames = error_frames_at_zero(em)
    out: dict[str, Elimination] = {}
    for k, (kind, joint) in enumerate(zip(em.joint_types, em.chain)):
        joint_name = em.robot.model.names[joint]
        moved: tuple[str, ...]
        if kind == "revolute":
            moved = ("trans_z", "rot_z")
        else:
            moved = ("trans_x", "trans_y", "trans_z", "rot_z")
        for err in moved:
            twist = np.zeros(6)
            twist[ERROR_NAMES.index(err)] = 1e-3 if err.startswith("trans") else 1.0
            absorbed = [(n, c * (1e3 if em.layout[n].is_translation else 1.0))
                        for n, c in absorbed_by_next(em, frames, k, twist)]
            motion = "translation along" if err.startswith("trans") else "rotation about"
            out[f"frame{k}.{err}"] = Elimination(
                f"frame{k}.{err}",
                f"{kind} joint {joint_name!r}: {motion} {err[-1]} commutes with the joint's "
                f"motion and moves into frame{k + 1}",
                tuple(absorbed),
            )
    _CHAIN_ELIMINATIONS[em.robot] = out
    return out


def analytical_elimination(
    em: ErrorModel, measurement: str | MeasurementModel = "point", axis_tolerance_mm: float = 1.0
) -> IdentifiableSet:
    """The identifiable parameters from the chain's rules (1, 2) and the measurement's (3, 4 for
    a point: :meth:`MeasurementModel.structural_eliminations`).

    Args:
        em: The error model of the chain.
        measurement: The instrument's model, or its kind (``point``, ``pose``...).
        axis_tolerance_mm: A tool point within this distance (mm) of the last joint's axis is
            taken as on it (rule 4).

    Returns:
        The parameters kept, and for each one left out the rule and what absorbs it.
    """
    model = measurement_model(measurement)
    out = dict(_chain_eliminations(em))
    for elimination in model.structural_eliminations(em, axis_tolerance_mm):
        out[elimination.parameter] = elimination
    kept = [i for i, name in enumerate(em.names) if name not in out]
    return IdentifiableSet(
        names=tuple(em.names[i] for i in kept),
        indices=tuple(kept),
        eliminated=tuple(out[name] for name in em.names if name in out),
        measurement=model.kind,
        method="analytical",
    )


def rank_difference(
    em: ErrorModel, rules: IdentifiableSet, numeric: IdentifiableSet, axis_tolerance_mm: float
) -> str | None:
    """Why the rules and the numerical rank differ, or None when they agree.

    The one known cause is rule 4's tolerance: a tool point a little off a joint axis is
    counted as on it, while the exact rank sees its (tiny) tilt lever.
    """
    if rules.count == numeric.count:
        return None
    frames = error_frames_at_zero(em)
    near = [(k, off) for k, _, off in tool_on_axes(em, frames, axis_tolerance_mm) if off > 0]
    if numeric.count == rules.count + 2 * len(near) and near:
        joints = ", ".join(f"{off:.3g} mm from joint {em.robot.model.names[em.chain[k]]!r}'s axis"
                           for k, off in near)
        return (f"the tool point is {joints}, within the {axis_tolerance_mm:g} mm on-axis tolerance: "
                "the rules count it as on the axis, because a tilt with that short a lever is not "
                "identifiable at any realistic noise level, while the exact rank counts the tilt "
                f"({numeric.count}); pass --axis-tolerance-mm 0 to keep it")
    return (f"no rule explains the difference ({rules.count} by the rules, {numeric.count} by rank): "
            "a redundancy the structure rules do not cover; calibrate keeps such parameters at "
            "nominal and names them")


def stacked_jacobian(
    em: ErrorModel, measurement: str | MeasurementModel = "point", n_poses: int = 200, seed: int = 0,
    q_rad: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """The identification Jacobian at zero errors stacked over poses: (rows * N, 6(n+1)).

    Poses are ``q_rad`` if given, else ``n_poses`` uniform over the joint limits; the rows
    are the measurement's (:meth:`MeasurementModel.design_jacobian`).

    Args:
        em: The error model of the chain.
        measurement: The instrument's model, or its kind.
        n_poses: Random poses when ``q_rad`` is None.
        seed: Seed of those poses.
        q_rad: Joint values (N, n_joints), rad; None: random poses.

    Returns:
        The Jacobian (rows * N, 6(n+1)): readings per parameter (mm per mm, mm per rad for a point).
    """
    q = em.random_configurations(n_poses, seed) if q_rad is None else np.asarray(q_rad, float)
    return measurement_model(measurement).design_jacobian(em, q).reshape(-1, em.n_parameters)


ZERO_COLUMN_RTOL = 1e-10
"""A column whose norm is below this times the largest column norm counts as zero."""


def column_scales(jac: NDArray[np.float64]) -> NDArray[np.float64]:
    """Column norms, to divide by before any rank test.

    A column that is zero up to round-off (rotation of the tool frame, for a point
    measurement) gets an infinite scale, so it is zero after scaling instead of being
    blown up to unit norm.
    """
    norms = np.linalg.norm(jac, axis=0)
    return np.where(norms > ZERO_COLUMN_RTOL * norms.max(), norms, np.inf)


def without_instrument(jac: NDArray[np.float64], instrument: NDArray[np.float64]) -> NDArray[np.float64]:
    """``jac`` (rows, p) less its part in the span of ``instrument`` (rows, k), the columns of
    the instrument's own parameters: those are always estimated, so only what they cannot
    explain determines the arm's (``jac`` itself when the instrument has no parameters)."""
    if not instrument.shape[1]:
        return jac
    basis, _ = np.linalg.qr(instrument / column_scales(instrument))
    return jac - basis @ (basis.T @ jac)


@single_blas_thread
def numerical_elimination(
    em: ErrorModel,
    measurement: str | MeasurementModel = "point",
    n_poses: int = 200,
    seed: int = 0,
    rtol: float = 1e-8,
    q_rad: ArrayLike | None = None,
) -> IdentifiableSet:
    """Identifiable parameters from the rank of the column-scaled stacked Jacobian.

    Column-pivoted QR orders the columns; the rank counts |R_ii| > rtol * |R_00|; the
    first ``rank`` pivots are kept. Each eliminated column is written, by least squares,
    as a combination of the kept ones (``absorbed_by``).

    Args:
        em: The error model of the chain.
        measurement: The instrument's model, or its kind.
        n_poses: Random poses when ``q_rad`` is None.
        seed: Seed of those poses.
        rtol: A pivot |R_ii| counts in the rank above rtol * |R_00|.
        q_rad: Joint values (N, n_joints), rad; None: random poses.

    Returns:
        The parameters kept, and for each one left out the kept ones that absorb it.
    """
    import scipy.linalg  # here, not at the top: scipy costs start-up time the CLI does not need

    model = measurement_model(measurement)
    q = em.random_configurations(n_poses, seed) if q_rad is None else np.asarray(q_rad, float)
    jac = model.design_jacobian(em, q).reshape(-1, em.n_parameters)
    jac = without_instrument(jac, model.design_instrument_jacobian(em, q).reshape(len(jac), -1))
    scaled = jac / column_scales(jac)
    _, r, piv = scipy.linalg.qr(scaled, mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    rank = int((diag > rtol * diag[0]).sum())
    kept = sorted(int(i) for i in piv[:rank])
    coeffs, *_ = np.linalg.lstsq(jac[:, kept], jac, rcond=None)
    eliminated = []
    for j in range(em.n_parameters):
        if j in kept:
            continue
        absorbed = tuple(
            (em.names[kept[i]], float(c)) for i, c in enumerate(coeffs[:, j]) if abs(c) > 1e-9
        )
        rule = "zero column: no effect on the measurement" if not absorbed else (
            "numerically dependent on the kept columns")
        eliminated.append(Elimination(em.names[j], rule, absorbed))
    return IdentifiableSet(
        names=tuple(em.names[i] for i in kept),
        indices=tuple(kept),
        eliminated=tuple(eliminated),
        measurement=model.kind,
        method="numerical",
    )


def dependent_columns(jac: NDArray[np.float64], rtol: float = 1e-4) -> NDArray[np.intp]:
    """Indices of the columns of ``jac`` (nearly) dependent on the columns before them.

    QR of the unit-norm columns in their given order: |R_jj| < ``rtol`` means the part of
    column j that the earlier columns do not explain is below rtol of its norm, so its
    parameter would be known 1/rtol times worse than alone. Plain numpy QR, so calibrate
    does not pay scipy's import time.
    """
    scaled = jac / column_scales(jac)
    if len(scaled) < scaled.shape[1]:
        scaled = np.vstack([scaled, np.zeros((scaled.shape[1] - len(scaled), scaled.shape[1]))])
    diag = np.abs(np.diag(np.linalg.qr(scaled, mode="r")))
    return np.flatnonzero(diag < rtol)
