"""Circle point analysis: each joint's axis from the circle its motion traces (Forbes).

Moving one joint at a time, the tool point traces a circle about that joint's axis. The
least-squares best-fit plane of the points gives the axis direction (its normal, oriented
by the right-hand rule with the joint's motion) and the least-squares best-fit circle in
that plane gives a point of the axis (its centre): Forbes, "Least-squares best-fit
geometric elements", NPL report DITC 140/89 (the plane by the SVD of the centred points;
the circle by Gauss-Newton on the geometric distances from the algebraic fit).

This needs no model of the arm: it is an independent estimate of each joint axis in the
instrument frame, and a cross-check of an identified model's axes (:func:`compare_axes`;
``ta40-calib axes DATA.csv [DIR]``).

Circles are found in a point file by their rows: at least ``MIN_POINTS`` rows in which one
joint takes different values and every other joint the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from .data import MeasurementSet
from .metrics import rms

if TYPE_CHECKING:
    from .estimation import CalibrationResult

__all__ = ["Circle", "AxisComparison", "fit_plane", "fit_circle", "joint_circles", "compare_axes",
           "check_circles", "MIN_POINTS", "MIN_RADIUS_RATIO"]

Array = NDArray[np.float64]

MIN_POINTS = 4
"""Fewest points of one circle (3 define it; one more checks it)."""

MIN_RADIUS_RATIO = 1000.0
"""A circle whose radius is below this many times its own RMS residual gives no axis worth
comparing: its plane's normal is known to about rms / radius (1 mrad and worse), and the
point is (nearly) on the joint's axis (the TA-40's tool point on joint 6's)."""


def fit_plane(points: Array) -> tuple[Array, Array, float]:
    """(centroid, unit normal, RMS distance) of the least-squares plane of (N, 3) points."""
    centroid = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - centroid)
    return centroid, vt[2], float(s[2] / np.sqrt(len(points)))


def fit_circle(points_2d: Array, iterations: int = 20) -> tuple[Array, float, float]:
    """(centre (2,), radius, RMS radial residual) of the least-squares circle of (N, 2) points:
    the algebraic (Kasa) fit, then Gauss-Newton on the geometric distances |p - c| - r."""
    a = np.column_stack([points_2d, np.ones(len(points_2d))])
    b = np.sum(points_2d**2, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:2] / 2
    radius = float(np.sqrt(sol[2] + centre @ centre))
    for _ in range(iterations):
        d = points_2d - centre
        dist = np.linalg.norm(d, axis=1)
        residual = dist - radius
        jac = np.column_stack([-d / dist[:, None], -np.ones(len(d))])
        step, *_ = np.linalg.lstsq(jac, -residual, rcond=None)
        centre, radius = centre + step[:2], radius + float(step[2])
        if np.abs(step).max() < 1e-12 * max(radius, 1.0):
            break
    residual = np.linalg.norm(points_2d - centre, axis=1) - radius
    return centre, radius, rms(residual)


@dataclass(frozen=True)
class Circle:
    """One joint's circle and the axis it gives, in the instrument frame (mm)."""

    joint: int
    """Chain index (0-based) of the joint that moved."""
    rows: tuple[int, ...]
    """Data rows (0-based) of its points."""
    direction: Array
    """Unit axis direction, right-handed with the joint's positive motion."""
    centre_mm: Array
    """The circle's centre: a point of the axis."""
    radius_mm: float
    plane_rms_mm: float
    circle_rms_mm: float
    q_rad: Array
    """The configuration of its first point (the other joints' fixed values)."""


def joint_circles(data: MeasurementSet, tolerance_rad: float = 1e-9) -> list[Circle]:
    """Every circle of ``data``'s point rows: rows where one joint alone moves (module
    docstring), but those too small to give an axis (``MIN_RADIUS_RATIO``)."""
    q, p = data.q_rad, data.positions_mm
    circles: list[Circle] = []
    for j in range(data.n_joints):
        others = np.delete(q, j, axis=1)
        keys = np.round(others / tolerance_rad).astype(np.int64) if tolerance_rad > 0 else others
        _, group = np.unique(keys, axis=0, return_inverse=True)
        for g in np.unique(group):
            rows = np.flatnonzero(group.ravel() == g)
            if len(np.unique(q[rows, j])) < MIN_POINTS:
                continue
            circle = _circle(j, rows, q[rows], p[rows])
            if circle.radius_mm > MIN_RADIUS_RATIO * max(circle.circle_rms_mm, circle.plane_rms_mm, 1e-9):
                circles.append(circle)
    return sorted(circles, key=lambda c: (c.joint, c.rows[0]))


def _circle(joint: int, rows: NDArray[np.intp], q: Array, points: Array) -> Circle:
    centroid, normal, plane_rms = fit_plane(points)
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    local = np.column_stack([(points - centroid) @ e1, (points - centroid) @ e2])
    centre_2d, radius, circle_rms = fit_circle(local)
    centre = centroid + centre_2d[0] * e1 + centre_2d[1] * e2
    # right-hand rule: the points turn counter-clockwise about the axis as the joint increases
    order = np.argsort(q[:, joint])
    angles = np.unwrap(np.arctan2(local[order, 1] - centre_2d[1], local[order, 0] - centre_2d[0]))
    if angles[-1] < angles[0]:
        normal = -normal
    return Circle(joint, tuple(int(r) for r in rows), normal, centre, radius, plane_rms, circle_rms, q[0])


@dataclass(frozen=True)
class AxisComparison:
    circle: Circle
    angle_rad: float
    """Between the circle's axis and the model's."""
    distance_mm: float
    """From the circle's centre to the model's axis line."""


def compare_axes(circles: list[Circle], result: CalibrationResult) -> list[AxisComparison]:
    """Each circle's axis against the axis of the same joint in a calibrated model
    (:class:`~identification.estimation.CalibrationResult`), at the circle's configuration,
    in the instrument frame: error frame j's z axis and origin (its own error applied)."""
    em, registration = result.error_model, result.registration
    out = []
    for circle in circles:
        frame = em.error_frames(result.x, circle.q_rad[None])[0, circle.joint]
        direction = registration.rotation @ frame[:3, 2]
        origin = registration.apply(frame[:3, 3][None])[0]
        angle = float(np.arctan2(np.linalg.norm(np.cross(direction, circle.direction)),
                                 direction @ circle.direction))
        offset = circle.centre_mm - origin
        distance = float(np.linalg.norm(offset - (offset @ direction) * direction))
        out.append(AxisComparison(circle, angle, distance))
    return out


def check_circles(circles: list[Circle], source: str) -> None:
    """Refuse a file with no circle, naming what one needs."""
    if not circles:
        raise CalibrationError(f"{source}: no circle: circle point analysis needs at least {MIN_POINTS} rows "
                               "in which one joint alone moves (every other joint the same)")
