"""A calibrated DH table, for controllers that take DH parameters.

Convention (standard DH with Hayati's extra rotation, lengths in mm, angles in rad)::

    A_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i) Ry(beta_i)
    tool position = (base A_1 ... A_n tool)[:3, 3]

``base`` is the first DH frame in the instrument's frame and ``tool`` the measured point
in the last DH frame (4x4, mm). The table is read off the calibrated arm's joint axes at
q = 0, so it reproduces the calibrated model exactly, not to first order:

* DH frame 0 has z on joint 1's axis; its origin and x axis are the nominal arm's
  (projected onto the calibrated axis): ``base`` holds the instrument registration and
  frame 0's errors.
* DH frame i (i = 1 .. n-1) has z on joint i+1's axis. Where joints i and i+1 are not
  parallel (nominally), x_i is the common normal of the two axes and beta_i = 0
  (standard DH: four numbers per pair of lines, every line-to-line error of a real arm).
  Where they are (nominally parallel within :data:`PARALLEL_DEG`, the TA-40's joints 2
  and 3), the common normal is undetermined and a small tilt moves it far along the
  axis; there d_i = 0 and Hayati's (1983) beta_i takes the tilt: frame i's origin is where
  joint i+1's axis crosses frame i-1's x-y plane.
* The last row has theta_offset = a = alpha = beta = 0 and d = the tool point's height
  along the last axis; ``tool`` holds the rest (for a position measurement only its
  translation matters).

Signs (x_i or -x_i) follow the nominal arm, whose table is built the same way from its
error frames (for the TA-40 the DH frames of ``ta40_pin.dh.TA40_DH``), so the calibrated
table is the nominal one plus small offsets.

Every geometric error of a revolute chain has a place in this table (the four line-to-line
numbers, base and tool carry all 6 (n+1) generalized errors but the redundant ones), so the
difference to the calibrated model is round-off (:func:`max_difference_mm`). A prismatic
joint is refused: its DH row would hold the joint variable in d.
"""

from __future__ import annotations

import json
import math
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.dh import TA40_DH, DHTable
from ta40_pin.errors import CalibrationError
from ta40_pin.robot import Robot
from ta40_pin.urdf_gen import dh_to_urdf

from .estimation import Registration
from .kinematic_errors import ErrorModel

__all__ = ["CONVENTION", "DH_URDF", "DHRow", "CalibratedArm", "CalibratedDH", "export_dh",
           "export_calibration", "dh_tool_positions_mm", "max_difference_mm", "ta40_table_of",
           "dh_offset_urdf"]

DH_URDF = "ta40_calibrated_dh.urdf"
"""The TA-40's calibrated URDF in DH-offset form, written by ``calibrate`` beside calibrated.urdf."""

Array = NDArray[np.float64]

CONVENTION = "A_i = Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha) Ry(beta)"

PARALLEL_DEG = 1.0
"""Consecutive nominal axes closer than this to parallel get Hayati's beta (d = 0)."""


@dataclass(frozen=True)
class DHRow:
    """One row of a DH table (:data:`CONVENTION`): the joint, its offsets (mm, rad) and Hayati's beta."""

    name: str
    theta_offset_rad: float
    d_mm: float
    a_mm: float
    alpha_rad: float
    beta_rad: float = 0.0
    hayati: bool = False
    """Whether this row uses Hayati's beta (d = 0) rather than the common normal."""


@dataclass(frozen=True, eq=False)
class CalibratedDH:
    """A DH table with its base and tool transforms (module docstring)."""

    joints: tuple[DHRow, ...]
    base_mm: Array
    """Instrument <- DH frame 0, 4x4, mm."""
    tool_mm: Array
    """DH frame n <- measured point, 4x4, mm."""

    def to_dict(self) -> dict[str, object]:
        """The JSON layout of ``export-dh``."""
        return {
            "convention": CONVENTION,
            "joints": [{"name": j.name, "theta_offset_rad": j.theta_offset_rad, "d_mm": j.d_mm,
                        "a_mm": j.a_mm, "alpha_rad": j.alpha_rad, "beta_rad": j.beta_rad}
                       for j in self.joints],
            "base": self.base_mm.tolist(),
            "tool": self.tool_mm.tolist(),
        }

    def to_json(self) -> str:
        """The text of ``export-dh``'s file."""
        return json.dumps(self.to_dict(), indent=1) + "\n"

    def write(self, path: str | Path) -> Path:
        """Write the JSON through a temporary file and a rename."""
        from ta40_pin.files import write_text_atomic

        return write_text_atomic(path, self.to_json())


def row_transform(row: DHRow, q_rad: float) -> Array:
    """A_i(q) (4x4, mm) of the module's convention."""
    ct, st = math.cos(q_rad + row.theta_offset_rad), math.sin(q_rad + row.theta_offset_rad)
    ca, sa = math.cos(row.alpha_rad), math.sin(row.alpha_rad)
    cb, sb = math.cos(row.beta_rad), math.sin(row.beta_rad)
    rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, row.d_mm], [0, 0, 0, 1.0]])
    tx_rx = np.array([[1, 0, 0, row.a_mm], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1.0]])
    ry = np.array([[cb, 0, sb, 0], [0, 1, 0, 0], [-sb, 0, cb, 0], [0, 0, 0, 1.0]])
    return rz @ tx_rx @ ry


def dh_tool_positions_mm(table: CalibratedDH, q_rad: Array) -> Array:
    """(base A_1 ... A_n tool)[:3, 3] at each configuration (N, n) rad: (N, 3) mm."""
    q = np.atleast_2d(np.asarray(q_rad, float))
    out = np.empty((len(q), 3))
    for k, qk in enumerate(q):
        t = table.base_mm.copy()
        for row, value in zip(table.joints, qk):
            t = t @ row_transform(row, float(value))
        out[k] = (t @ table.tool_mm)[:3, 3]
    return out


_FRAMES_AT_ZERO: weakref.WeakKeyDictionary[Robot, tuple[tuple[str, ...], Array]] = weakref.WeakKeyDictionary()
""":func:`_frames_at_zero` by robot (immutable): a calibration's DH-offset URDF asks for the
nominal arm's three times (issue 22; :func:`ta40_table_of` exports it on itself)."""


def _frames_at_zero(robot: Robot) -> tuple[tuple[str, ...], Array]:
    """The chain's joint names and error frames at q = 0 and zero errors, (n+1, 4, 4) mm, in
    the root frame (read only)."""
    known = _FRAMES_AT_ZERO.get(robot)
    if known is not None:
        return known
    em = ErrorModel(robot)
    prismatic = [name for name, kind in zip(em.joint_names, em.joint_types) if kind != "revolute"]
    if prismatic:
        raise CalibrationError(f"{robot.source}: a DH table holds revolute joints only; "
                               f"{', '.join(prismatic)} {'is' if len(prismatic) == 1 else 'are'} prismatic")
    frames = em.error_frames(np.zeros(em.n_parameters), np.zeros((1, em.n_joints)))[0]
    frames.setflags(write=False)
    _FRAMES_AT_ZERO[robot] = (tuple(em.joint_names), frames)
    return _FRAMES_AT_ZERO[robot]


def _unit(v: Array) -> Array:
    return v / np.linalg.norm(v)


def _row(name: str, previous: Array, origin: Array, axis: Array, reference_x: Array,
         hayati: bool) -> DHRow:
    """The DH row from frame ``previous`` (4x4, z on this joint's axis) to the frame with z on
    the next axis (``origin``, ``axis``, root coordinates); x near ``reference_x``."""
    rotation_t = previous[:3, :3].T
    p = rotation_t @ (origin - previous[:3, 3])
    u = rotation_t @ axis
    ref = rotation_t @ reference_x
    if hayati:  # d = 0: the next frame's origin is where its axis crosses this x-y plane
        c = p - (p[2] / u[2]) * u
        a = float(np.hypot(c[0], c[1]))
        theta = math.atan2(c[1], c[0]) if a > 1e-9 else math.atan2(ref[1], ref[0])
        if a > 1e-9 and c[0] * ref[0] + c[1] * ref[1] < 0:  # keep x on the nominal side
            theta, a = theta + math.pi, -a
        ct, st = math.cos(theta), math.sin(theta)
        u_turned = np.array([ct * u[0] + st * u[1], -st * u[0] + ct * u[1], u[2]])
        beta = math.asin(float(np.clip(u_turned[0], -1.0, 1.0)))
        alpha = math.atan2(-u_turned[1], u_turned[2])
        return DHRow(name, _wrap(theta), 0.0, a, alpha, beta, hayati=True)
    normal = np.cross([0.0, 0.0, 1.0], u)
    if np.linalg.norm(normal) < 1e-12:
        raise CalibrationError(f"joint {name}: the axes of this joint and the next are parallel in the "
                               "calibrated arm but not in the nominal one")
    x = _unit(normal)
    if x @ ref < 0:
        x = -x
    # closest points of the z axis (t_a e_z) and the next axis (p + t_l u)
    w = u - u[2] * np.array([0.0, 0.0, 1.0])  # u's part perpendicular to z
    t_l = -float(p @ w) / float(w @ w)
    foot = p + t_l * u
    d = float(foot[2])
    a = float(foot @ x)
    theta = math.atan2(x[1], x[0])
    alpha = math.atan2(float(np.cross([0.0, 0.0, 1.0], u) @ x), float(u[2]))
    return DHRow(name, _wrap(theta), d, a, alpha, 0.0)


def _wrap(angle: float) -> float:
    """An angle in (-pi, pi]."""
    return float(math.atan2(math.sin(angle), math.cos(angle)))


def _table(robot: Robot, frames: Array, reference_x: Array, reference_origin0: Array,
           parallel: list[bool]) -> tuple[CalibratedDH, Array]:
    """The table of an arm whose error frames at q = 0 are ``frames`` (root coordinates), and
    its DH frames' x axes (the references of a calibrated arm)."""
    em = ErrorModel(robot)
    n = em.n_joints
    z0, o0 = frames[0, :3, 2], frames[0, :3, 3]
    first = np.eye(4)
    first[:3, 3] = o0 + float((reference_origin0 - o0) @ z0) * z0
    x0 = _unit(reference_x[0] - float(reference_x[0] @ z0) * z0)
    first[:3, :3] = np.column_stack([x0, np.cross(z0, x0), z0])
    dh_frames = [first]
    rows = []
    for i in range(1, n):
        row = _row(em.joint_names[i - 1], dh_frames[-1], frames[i, :3, 3], frames[i, :3, 2],
                   reference_x[i], parallel[i - 1])
        rows.append(row)
        dh_frames.append(dh_frames[-1] @ row_transform(row, 0.0))
    last = dh_frames[-1]
    height = float((frames[n, :3, 3] - last[:3, 3]) @ last[:3, 2])
    rows.append(DHRow(em.joint_names[n - 1], 0.0, height, 0.0, 0.0, 0.0))
    dh_frames.append(last @ row_transform(rows[-1], 0.0))
    tool = np.linalg.solve(dh_frames[-1], frames[n])
    x_axes = np.array([f[:3, 0] for f in dh_frames])
    return CalibratedDH(tuple(rows), dh_frames[0], tool), x_axes


def _parallel_pairs(frames: Array) -> list[bool]:
    """For each pair of consecutive joint axes, whether they are parallel within PARALLEL_DEG."""
    z = frames[:-1, :3, 2]
    cosines = np.abs(np.sum(z[:-1] * z[1:], axis=1))
    return list(cosines > math.cos(math.radians(PARALLEL_DEG)))


def export_dh(calibrated: Robot, nominal: Robot, registration: Registration | None = None) -> CalibratedDH:
    """The DH table of ``calibrated`` (a calibrated arm rooted at the instrument frame, as
    ``CalibrationRecord.calibrated_robot()`` gives it), signs and frame 0 from ``nominal``
    (rooted at the robot's base; ``registration`` is the instrument <- base transform, by
    which the nominal references are seen from the instrument)."""
    nominal_joints, nominal_frames = _frames_at_zero(nominal)
    joints, frames = _frames_at_zero(calibrated)
    if joints != nominal_joints:
        raise CalibrationError(f"{calibrated.source}: its chain ({', '.join(joints)}) is not "
                               f"the nominal arm's ({', '.join(nominal_joints)})")
    parallel = _parallel_pairs(nominal_frames)
    _, nominal_x = _table(nominal, nominal_frames, nominal_frames[:, :3, 0], nominal_frames[0, :3, 3],
                          parallel)
    if registration is None:
        registration = Registration(np.eye(3), np.zeros(3))
    seen_x = nominal_x @ registration.rotation.T
    origin0 = registration.apply(nominal_frames[0, :3, 3][None])[0]
    table, _ = _table(calibrated, frames, seen_x, origin0, parallel)
    return table


def max_difference_mm(table: CalibratedDH, calibrated: Robot, n_configurations: int = 1000,
                      seed: int = 0) -> float:
    """Largest distance between the table's tool positions and the calibrated arm's
    (Pinocchio on its URDF), over random configurations within the joint limits."""
    em = ErrorModel(calibrated)
    q = em.random_configurations(n_configurations, seed)
    reference = em.positions_mm(np.zeros(em.n_parameters), q)
    return float(np.linalg.norm(dh_tool_positions_mm(table, q) - reference, axis=1).max())


class _Placement(Protocol):
    def transform(self) -> Registration: ...


class CalibratedArm(Protocol):
    """What :func:`export_calibration` reads of a calibration: a
    :class:`~identification.record.CalibrationRecord` has it."""

    @property
    def registration(self) -> _Placement: ...

    def calibrated_robot(self) -> Robot: ...

    def nominal_robot(self) -> Robot: ...


def export_calibration(record: CalibratedArm) -> CalibratedDH:
    """The DH table of a calibration record (its calibrated arm, and the nominal arm and
    registration of its report.json); for a directory, ``export_calibration(read_calibration(DIR))``."""
    if isinstance(record, (str, Path)):
        raise TypeError(f"export_calibration takes a calibration record, not {record!r}: "
                        "export_calibration(identification.record.read_calibration(directory))")
    return export_dh(record.calibrated_robot(), record.nominal_robot(), record.registration.transform())


def ta40_table_of(nominal: Robot) -> DHTable | None:
    """``TA40_DH`` when ``nominal`` is the TA-40 of that table (its export equals the table's
    rows to 1e-9), else None: the arms whose DH-offset URDF can be written."""
    if ErrorModel(nominal).joint_names != [j.name for j in TA40_DH.joints]:
        return None
    table = export_dh(nominal, nominal)
    for row, printed in zip(table.joints, TA40_DH.joints):
        same = (abs(row.a_mm - printed.a_mm) < 1e-9 and abs(row.d_mm - printed.d_mm) < 1e-9
                and abs(row.alpha_rad - printed.alpha_rad) < 1e-12
                and abs(math.remainder(row.theta_offset_rad - printed.theta_offset_rad, 2 * math.pi)) < 1e-12)
        if not same:
            return None
    if not np.allclose(table.base_mm, np.eye(4), atol=1e-9):
        return None
    return TA40_DH


def dh_offset_urdf(table: CalibratedDH, nominal: DHTable) -> str:
    """The calibrated arm as ``dh_to_urdf(nominal.with_offsets(...), errors, tool)``: the DH
    offsets of each row, Hayati's beta as frame i's rot_y error, the base (instrument <- DH
    frame 0) as frame 0's error and the tool transform as the tool offset. Its root link
    ``base_link`` is the instrument's frame, like calibrated.urdf's ``instrument``."""
    rows, printed = table.joints, nominal.joints
    offsets = {
        "dtheta_rad": [r.theta_offset_rad - p.theta_offset_rad for r, p in zip(rows, printed)],
        "dd_mm": [r.d_mm - p.d_mm for r, p in zip(rows, printed)],
        "da_mm": [r.a_mm - p.a_mm for r, p in zip(rows, printed)],
        "dalpha_rad": [r.alpha_rad - p.alpha_rad for r, p in zip(rows, printed)],
    }
    errors = np.zeros((len(rows) + 1, 6))
    errors[0, :3] = table.base_mm[:3, 3]
    errors[0, 3:] = pin.log3(table.base_mm[:3, :3])
    for i, row in enumerate(rows, start=1):
        errors[i, 4] = row.beta_rad
    tool = pin.SE3(table.tool_mm[:3, :3], table.tool_mm[:3, 3] * 1e-3)
    return dh_to_urdf(nominal.with_offsets(**offsets), errors, tool)
