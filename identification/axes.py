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

It is also an initial estimate of the whole arm for the fit (:func:`initial_estimate`;
``ta40-calib calibrate DATA.csv --initial axes``), in three steps:

1. each error frame in turn, from the base, is turned by the shortest arc so that its z
   axis is its joint's measured axis and moved perpendicular to that axis onto it (a
   joint without a usable circle keeps, for now, its nominal placement on the frame
   before);
2. what the axes leave free, the rotation about and the position along each measured
   axis, the frames without a circle and the tool point, is fitted to the circle points
   (Levenberg-Marquardt on those parameters only, the columns the points cannot tell
   apart dropped);
3. the result is written in the fit's identifiable parameters: the errors that reproduce
   its tool positions at the fit's poses (Gauss-Newton on the model, no measurement).

The instrument frame is the fit's (the nominal arm registered on its data) or that of the
nominal arm registered on the circle points (Kabsch); frame 0's errors carry the rest.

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
    from .estimation import CalibrationResult, Registration, Start
    from .kinematic_errors import ErrorModel
    from .redundancy import IdentifiableSet

__all__ = ["Circle", "AxisComparison", "AxesEstimate", "fit_plane", "fit_circle", "joint_circles",
           "compare_axes", "check_circles", "initial_estimate", "MIN_POINTS", "MIN_RADIUS_RATIO",
           "INITIAL_RADIUS_RATIO"]

Array = NDArray[np.float64]

MIN_POINTS = 4
"""Fewest points of one circle (3 define it; one more checks it)."""

MIN_RADIUS_RATIO = 1000.0
"""A circle whose radius is below this many times its own RMS residual gives no axis worth
comparing: its plane's normal is known to about rms / radius (1 mrad and worse), and the
point is (nearly) on the joint's axis (the TA-40's tool point on joint 6's)."""

INITIAL_RADIUS_RATIO = 100.0
"""For the initial estimate a circle is used down to this ratio: its axis is then known to
a few mrad, no worse than the nominal model's, which is what the joint would keep instead."""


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
    n_points: int
    """Its points: the distinct values of the joint. The reference pose that every joint's
    sweep starts from is in each joint's ``rows`` once per sweep; it is one point."""


def joint_circles(data: MeasurementSet, tolerance_rad: float = 1e-9,
                  min_radius_ratio: float = MIN_RADIUS_RATIO) -> list[Circle]:
    """Every circle of ``data``'s point rows: rows where one joint alone moves (module
    docstring), but those too small to give an axis (radius below ``min_radius_ratio``
    times its RMS residual)."""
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
            if circle.radius_mm > min_radius_ratio * max(circle.circle_rms_mm, circle.plane_rms_mm, 1e-9):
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
    return Circle(joint, tuple(int(r) for r in rows), normal, centre, radius, plane_rms, circle_rms, q[0],
                  len(np.unique(q[:, joint])))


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


@dataclass(frozen=True)
class AxesEstimate:
    """The arm from circle point analysis (module docstring): a start for the fit."""

    start: Start
    """Registration and errors on the fit's identifiable parameters."""
    errors: Array
    """The estimate in all 6(n+1) errors (steps 1 and 2), with ``start.registration``."""
    circles: tuple[Circle, ...]
    """The circle used for each joint that has one."""
    without_circle: tuple[int, ...]
    """Chain indices of the joints without a usable circle: their frames come from the
    points alone, where those determine them (else nominal)."""
    circle_rms_mm: float
    """RMS distance of the estimate's tool points to the circle points."""
    source: str
    data_rms_mm: float = float("nan")
    """RMS distance of the start to the fit's own measured points (set by the workflow)."""
    nominal_rms_mm: float = float("nan")
    """The same for the registered nominal arm, the start it replaces."""


def initial_estimate(em: ErrorModel, data: MeasurementSet, identifiable: IdentifiableSet,
                     q_rad: Array, registration: Registration | None = None) -> AxesEstimate:
    """The arm's errors from the circles in ``data`` (point rows, instrument frame, mm),
    written in ``identifiable``'s parameters so that the model reproduces them at the fit's
    poses ``q_rad`` (module docstring).

    ``registration``: the instrument frame to write them in, e.g. the fit's own (the nominal
    arm registered on its data, so that a fit from here and one from the nominal arm share
    frame 0's errors); frame 0's six errors carry the difference. Default: the nominal arm
    registered on the circle points."""
    from .estimation import Start, register_points

    circles = joint_circles(data, min_radius_ratio=INITIAL_RADIUS_RATIO)
    check_circles(circles, data.source)
    used: dict[int, Circle] = {}
    for c in sorted(circles, key=lambda c: (c.n_points, c.radius_mm)):
        used[c.joint] = c  # per joint, the circle with the most points (then the largest)
    if registration is None:
        nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
        try:
            registration = register_points(nominal, data.positions_mm)
        except CalibrationError as err:  # points on a line
            raise err.at(data.source) from err
    x = np.zeros(em.n_parameters)
    for j in range(em.n_joints):
        if j in used:
            x[6 * j: 6 * j + 6] = _onto_axis(em, x, j, used[j], registration)
    x[6 * em.n_joints: 6 * em.n_joints + 3] = _tool_point(em, x, data, registration)
    x = _fit_free(em, x, data, registration, used)
    residual = registration.apply(em.positions_mm(x, data.q_rad)) - data.positions_mm
    start = Start(registration, _identifiable_errors(em, x, identifiable, q_rad))
    return AxesEstimate(start, x, tuple(used[j] for j in sorted(used)),
                        tuple(j for j in range(em.n_joints) if j not in used), rms(residual), data.source)


def _onto_axis(em: ErrorModel, x: Array, j: int, circle: Circle, registration: Registration) -> Array:
    """Frame j's errors that put its z axis on the circle's axis: the shortest-arc rotation
    and the translation perpendicular to the axis (the frames before it as in ``x``)."""
    import pinocchio as pin

    frame = em.error_frames(x, circle.q_rad[None])[0, j]
    rotation = registration.rotation @ frame[:3, :3]
    origin = registration.apply(frame[:3, 3][None])[0]
    local = rotation.T @ circle.direction
    turn = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), local).toRotationMatrix()
    foot = circle.centre_mm + ((origin - circle.centre_mm) @ circle.direction) * circle.direction
    return np.r_[rotation.T @ (foot - origin), pin.log3(turn)]


def _tool_point(em: ErrorModel, x: Array, data: MeasurementSet, registration: Registration) -> Array:
    """The tool point in the tool frame: the mean of the measured points seen from it."""
    frames = em.error_frames(x, data.q_rad)[:, em.n_joints]
    rotation = np.einsum("ij,njk->nik", registration.rotation, frames[:, :3, :3])
    local = np.einsum("nji,nj->ni", rotation, data.positions_mm - registration.apply(frames[:, :3, 3]))
    return np.asarray(local.mean(axis=0), dtype=np.float64)


def _fit_free(em: ErrorModel, x: Array, data: MeasurementSet, registration: Registration,
              used: dict[int, Circle], iterations: int = 20) -> Array:
    """``x`` with what the axes leave free fitted to the points (module docstring, step 2):
    Gauss-Newton with steps in the directions the points determine (truncated SVD)."""
    free: list[int] = []
    for k in range(em.n_joints):  # about and along a measured axis; all of an unmeasured frame
        free += [6 * k + 2, 6 * k + 5] if k in used else list(range(6 * k, 6 * k + 6))
    columns = np.array(free + [6 * em.n_joints + i for i in range(3)])

    def residual(trial: Array) -> Array:
        return registration.apply(em.positions_mm(trial, data.q_rad)) - data.positions_mm

    out, cost = x.copy(), rms(residual(x))
    for _ in range(iterations):
        jac = registration.rotation @ em.jacobian(out, data.q_rad, columns=columns)
        step = _truncated_step(jac.reshape(-1, len(columns)), residual(out).ravel(), FREE_RTOL)
        for _ in range(5):  # halve a step that does not lower the RMS
            trial = out.copy()
            trial[columns] += step
            trial_cost = rms(residual(trial))
            if trial_cost < cost:
                break
            step = step / 2
        else:
            break
        gain = cost - trial_cost
        out, cost = trial, trial_cost
        if gain < 1e-9 * cost + 1e-12:
            break
    return out


def _truncated_step(jac: Array, residual: Array, rtol: float) -> Array:
    """The minimum-norm Gauss-Newton step on the column-scaled ``jac``, singular values
    below ``rtol`` of the largest left out (the directions the data do not determine)."""
    from .redundancy import column_scales

    scales = column_scales(jac)
    step = np.linalg.lstsq(jac / scales, -residual, rcond=rtol)[0] / scales
    return np.asarray(step, dtype=np.float64)


FREE_RTOL = 1e-3
"""Step 2 leaves alone the directions the circle points determine less than this well
(relative singular value of the column-scaled Jacobian)."""


def _identifiable_errors(em: ErrorModel, x: Array, identifiable: IdentifiableSet, q_rad: Array,
                         iterations: int = 20) -> Array:
    """Errors on ``identifiable`` whose tool positions at ``q_rad`` are those of ``x``: the
    eliminated errors moved into the kept ones they are redundant with (Gauss-Newton,
    minimum-norm steps on the column-scaled Jacobian)."""
    target = em.positions_mm(x, q_rad)
    idx = np.array(identifiable.indices, dtype=int)
    out = np.zeros(em.n_parameters)
    for _ in range(iterations):
        positions, jac = em.evaluate(out, q_rad, columns=idx)
        if rms(positions - target) < 1e-9:
            break
        out[idx] += _truncated_step(jac.reshape(-1, len(idx)), (positions - target).ravel(), 1e-10)
    return out
