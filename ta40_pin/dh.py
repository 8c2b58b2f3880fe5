"""Standard Denavit-Hartenberg tables, kept as data.

Convention (standard DH, Denavit & Hartenberg 1955): the transform from frame i-1 to
frame i is

    A_i = Rz(theta_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)

and joint i turns about z_{i-1}. Lengths are in millimetres, as printed in the
source document; angles in radians. Conversion to metres happens once, where a URDF
is written (:mod:`ta40_pin.urdf_gen`).

The TA-40 table
---------------
Appendix A prints only the lengths a1 = 115, a2 = 753, a3 = 188, d4 = 747, d6 = 360 mm.
The twists were recovered from the printed forward kinematics X, Y, Z:

* ``Z`` contains ``a2*s2``: the x axis of frame 2 has a vertical component sin(theta2),
  so z1 is horizontal: alpha1 = +90 deg (the sign fixes the sign of ``a2*s2``).
* The a3 term is ``a3*c1*c23``: frames 2 and 3 turn about parallel axes, alpha2 = 0.
* The d4 term is ``d4*(c1*s23, s1*s23, -c23)`` = z3 only if alpha3 = +90 deg.
* The d6 term is ``d6*(s5*x4 + c5*z3)`` = z5 only if alpha4 = -90 deg and
  alpha5 = +90 deg.
* alpha6 moves no point on the z5 axis (the tool point is the origin of frame 6), so
  the appendix cannot fix it; it is set to 0.
* The printed expressions use plain theta_i, so every joint offset is 0.

:func:`ta40_pin.appendix_a.recover_twist_angles` repeats this derivation numerically:
it tries every alpha in {0, +-90, 180} deg for joints 1-5 and reports the tables whose
forward kinematics equal the printed X, Y, Z; exactly one does.

Joint limits are not printed. The defaults below are assumptions (a hydraulic subsea
arm of this size: wide base and wrist rolls, narrower shoulder, elbow and pitch); pass
your own with :meth:`DHTable.with_limits`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputShapeError, ParameterError

__all__ = ["DHJoint", "DHTable", "TA40_DH", "dh_transforms"]


@dataclass(frozen=True)
class DHJoint:
    """One row of a standard DH table (lengths in mm, angles in rad)."""

    name: str
    a_mm: float
    alpha_rad: float
    d_mm: float
    theta_offset_rad: float = 0.0
    lower_rad: float = -math.pi
    upper_rad: float = math.pi

    def __post_init__(self) -> None:
        if not self.lower_rad < self.upper_rad:
            raise ParameterError(
                f"joint {self.name}: lower limit {self.lower_rad} rad is not below "
                f"upper limit {self.upper_rad} rad"
            )


@dataclass(frozen=True)
class DHTable:
    """A serial arm of revolute joints described by standard DH rows."""

    name: str
    joints: tuple[DHJoint, ...]

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def lower_rad(self) -> NDArray[np.float64]:
        return np.array([j.lower_rad for j in self.joints])

    @property
    def upper_rad(self) -> NDArray[np.float64]:
        return np.array([j.upper_rad for j in self.joints])

    def with_limits(self, lower_rad: ArrayLike, upper_rad: ArrayLike) -> DHTable:
        """A copy of this table with other joint limits (arrays of n_joints, rad)."""
        lower, upper = np.asarray(lower_rad, float), np.asarray(upper_rad, float)
        for arr, label in ((lower, "lower_rad"), (upper, "upper_rad")):
            if arr.shape != (self.n_joints,):
                raise InputShapeError(label, f"({self.n_joints},)", arr.shape)
        joints = tuple(
            replace(j, lower_rad=float(lo), upper_rad=float(up))
            for j, lo, up in zip(self.joints, lower, upper)
        )
        return replace(self, joints=joints)

    def with_offsets(
        self, dtheta_rad: ArrayLike | None = None, dd_mm: ArrayLike | None = None,
        da_mm: ArrayLike | None = None, dalpha_rad: ArrayLike | None = None
    ) -> DHTable:
        """A new table whose rows are this one's plus DH offsets (arrays of n_joints)."""
        n = self.n_joints
        deltas = []
        for value, label in (
            (dtheta_rad, "dtheta_rad"),
            (dd_mm, "dd_mm"),
            (da_mm, "da_mm"),
            (dalpha_rad, "dalpha_rad"),
        ):
            arr = np.zeros(n) if value is None else np.asarray(value, float)
            if arr.shape != (n,):
                raise InputShapeError(label, f"({n},)", arr.shape)
            deltas.append(arr)
        dtheta, dd, da, dalpha = deltas
        joints = tuple(
            replace(
                j,
                theta_offset_rad=j.theta_offset_rad + float(dtheta[i]),
                d_mm=j.d_mm + float(dd[i]),
                a_mm=j.a_mm + float(da[i]),
                alpha_rad=j.alpha_rad + float(dalpha[i]),
            )
            for i, j in enumerate(self.joints)
        )
        return replace(self, joints=joints)


_DEG = math.pi / 180.0

TA40_DH = DHTable(
    name="ta40",
    joints=(
        DHJoint("joint1", a_mm=115.0, alpha_rad=+math.pi / 2, d_mm=0.0,
                lower_rad=-170 * _DEG, upper_rad=170 * _DEG),
        DHJoint("joint2", a_mm=753.0, alpha_rad=0.0, d_mm=0.0,
                lower_rad=-120 * _DEG, upper_rad=120 * _DEG),
        DHJoint("joint3", a_mm=188.0, alpha_rad=+math.pi / 2, d_mm=0.0,
                lower_rad=-150 * _DEG, upper_rad=150 * _DEG),
        DHJoint("joint4", a_mm=0.0, alpha_rad=-math.pi / 2, d_mm=747.0,
                lower_rad=-180 * _DEG, upper_rad=180 * _DEG),
        DHJoint("joint5", a_mm=0.0, alpha_rad=+math.pi / 2, d_mm=0.0,
                lower_rad=-120 * _DEG, upper_rad=120 * _DEG),
        DHJoint("joint6", a_mm=0.0, alpha_rad=0.0, d_mm=360.0,
                lower_rad=-180 * _DEG, upper_rad=180 * _DEG),
    ),
)
"""The TA-40 as recovered from Appendix A (see the module docstring)."""


def dh_transforms(table: DHTable, q_rad: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous transforms of frames 0..n in frame 0, in mm, straight from the table.

    A second formulation of forward kinematics, independent of Pinocchio and of the
    URDF: plain products of the DH matrices. ``q_rad`` has shape (N, n); the result has
    shape (N, n + 1, 4, 4), entry [k, i] being frame i at configuration k.
    """
    q = np.atleast_2d(np.asarray(q_rad, float))
    if q.ndim != 2 or q.shape[1] != table.n_joints:
        raise InputShapeError("q_rad", f"(N, {table.n_joints})", np.shape(q_rad))
    n_conf = q.shape[0]
    out = np.empty((n_conf, table.n_joints + 1, 4, 4))
    out[:, 0] = np.eye(4)
    for i, joint in enumerate(table.joints):
        theta = q[:, i] + joint.theta_offset_rad
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = math.cos(joint.alpha_rad), math.sin(joint.alpha_rad)
        a_i = np.zeros((n_conf, 4, 4))
        a_i[:, 0] = np.stack([ct, -st * ca, st * sa, joint.a_mm * ct], axis=1)
        a_i[:, 1] = np.stack([st, ct * ca, -ct * sa, joint.a_mm * st], axis=1)
        a_i[:, 2, 1:] = [sa, ca, joint.d_mm]
        a_i[:, 3, 3] = 1.0
        out[:, i + 1] = out[:, i] @ a_i
    return out
