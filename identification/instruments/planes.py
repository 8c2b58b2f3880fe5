"""Planar constraints: the tool point touches planes of unknown placement. No external
position instrument (Zhuang, Motaghedi & Roth).

Observations: one equation per touch, the signed distance of the predicted tool point
from its plane, n_k . p - d_k (mm), observed as 0. Data: ``q1..qn,plane``, the plane's
integer id. Every plane's unit normal n_k and distance d_k (mm, in the robot's root
frame) are estimated with the arm: the normal as two small rotations (rad) of a
reference normal n0_k about its tangents t1, t2, n_k = exp3(a t1 + b t2) n0_k, and
d_k = d0_k + delta_k; the reference is the plane best fitted to the nominal model's touch
points (:meth:`PlanesMeasurement.for_data`), so the parameters start at zero.

Jacobians: d r / d x = n_k^T J_v; d r / d (a, b) = -p^T R [n0]_x Jr(w) [t1 t2] with
R = exp3(w), w = a t1 + b t2 (right Jacobian of exp3); d r / d delta_k = -1.

What planes cannot identify: there is no instrument frame, the planes take its place. A
rigid motion of the whole arm moves every touch point as the inverse motion of every
plane does, so frame 0's six errors are absorbed by the plane parameters (eliminated).
On top, the point's own redundancies (the tool frame's rotations; the tilts of axes
through the point). Three or more non-parallel planes are needed: with fewer a
translation of the arm along their common direction changes no distance.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import CalibrationError, ParameterError

from ..elimination import Elimination, absorbed_by_next, error_frames_at_zero
from ..parameters import Parameter, ParameterLayout
from ..registration import Registration
from .base import (
    Array,
    Cells,
    Fit,
    Linearization,
    MeasurementModel,
    MeasurementOptions,
    RecordPositions,
    SettingsError,
)
from .point import PointMeasurement

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["PlanesMeasurement", "DESIGN_NORMALS", "touch_planes"]

DESIGN_NORMALS = np.array([[1.0, 0.0, 0.2], [0.1, 1.0, 0.0], [0.0, 0.2, 1.0], [1.0, 1.0, 0.3],
                           [-1.0, 0.5, 0.5], [0.3, -1.0, 0.6]])
"""Normals the rank tests use when no data give them: three nearly orthogonal planes, then more."""


def touch_planes(em: ErrorModel, x: Array, q_start: Array, normals: Array, distances_mm: Array) -> Array:
    """Configurations near ``q_start`` (N, n) whose tool point (arm ``x``) is on the plane
    normals[i] . p = distances_mm[i]: Newton, all rows at once, on the joint that moves each
    point most along its normal. Rows that fail (or leave the joint limits) are NaN."""
    m, n = len(q_start), em.n_joints
    q = np.array(q_start, float)
    step = 1e-6
    base = np.einsum("ni,ni->n", em.positions_mm(x, q), normals)
    moved = (q[:, None, :] + step * np.eye(n)[None]).reshape(-1, n)
    along = np.einsum("nki,ni->nk", em.positions_mm(x, moved).reshape(m, n, 3), normals)
    joint = np.argmax(np.abs(along - base[:, None]), axis=1)
    rows = np.arange(m)

    def offset(q: Array) -> Array:
        return np.einsum("ni,ni->n", em.positions_mm(x, q), normals) - distances_mm

    for _ in range(25):
        value = offset(q)
        ahead = q.copy()
        ahead[rows, joint] += step
        slope = (offset(ahead) - value) / step
        slope = np.where(np.abs(slope) < 1e-3, np.nan, slope)
        q[rows, joint] -= np.clip(value / slope, -0.5, 0.5)
        q = np.where(np.isfinite(q), q, 0.0)
    inside = np.all((q >= em.lower_rad) & (q <= em.upper_rad), axis=1)
    q[~(inside & (np.abs(offset(q)) < 1e-9))] = np.nan
    return q


def _tangents(normal: Array) -> Array:
    """(3, 2): two unit vectors orthogonal to ``normal`` and to each other."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = np.cross(normal, helper)
    t1 /= np.linalg.norm(t1)
    return np.column_stack([t1, np.cross(normal, t1)])


class PlanesMeasurement(MeasurementModel):
    kind: ClassVar[str] = "planes"
    rows = 1
    position_rows: tuple[int, ...] = ()
    reading_size = 1
    reading_columns: ClassVar[tuple[str, ...]] = ("plane",)
    header: ClassVar[str] = "q1..qn,plane"
    compared: ClassVar[str] = "plane touches"
    needs: ClassVar[str] = "a plane column"
    whole_readings: ClassVar[bool] = True
    reading_limit: ClassVar[tuple[float, str]] = (1e6, f"any plane id ({1e6:g})")

    def __init__(self, plane_ids: Sequence[int] = (0, 1, 2), normals: ArrayLike | None = None,
                 distances_mm: ArrayLike | None = None) -> None:
        self.plane_ids = tuple(int(i) for i in plane_ids)
        k = len(self.plane_ids)
        normals = DESIGN_NORMALS[:k] if normals is None else np.asarray(normals, float)
        self.normals = normals / np.linalg.norm(normals, axis=1)[:, None]
        self.distances_mm = np.full(k, 300.0) if distances_mm is None else np.asarray(distances_mm, float)
        self.tangents = np.array([_tangents(n) for n in self.normals])

    @classmethod
    def for_data(cls, em: ErrorModel, data: MeasurementSet, **options: Any) -> PlanesMeasurement:
        """Reference planes: each plane's best fit (SVD) to the nominal model's touch points."""
        if data.kind != cls.kind:
            raise CalibrationError(f"{data.source}: not a planes file (header q1..qn,plane)")
        ids = data.observations[:, 0].astype(int)
        unique = sorted(set(ids.tolist()))
        if len(unique) < 3:
            raise CalibrationError(f"{data.source}: touches of {len(unique)} plane(s) ({unique}): three or "
                                   "more non-parallel planes are needed")
        points = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
        normals, distances = [], []
        for plane in unique:
            touch = points[ids == plane]
            if len(touch) < 3:
                raise CalibrationError(f"{data.source}: plane {plane} is touched {len(touch)} times: a "
                                       "plane needs at least 3 touches, not on a line")
            centroid = touch.mean(axis=0)
            _, s, vt = np.linalg.svd(touch - centroid)
            if s[1] < 1e-6 * max(s[0], 1e-300):
                raise CalibrationError(f"{data.source}: the touches of plane {plane} are on a line")
            normal = vt[2] * (1.0 if vt[2] @ centroid >= 0 else -1.0)
            normals.append(normal)
            distances.append(float(normal @ centroid))
        normals_array = np.array(normals)
        if np.linalg.svd(normals_array, compute_uv=False)[2] < 0.05:
            raise CalibrationError(f"{data.source}: the planes' normals are (nearly) in one plane (parallel "
                                   "planes): three or more non-parallel planes are needed")
        return cls(unique, normals_array, distances, **options)

    @classmethod
    def for_design(cls, count: int) -> PlanesMeasurement:
        return cls(plane_ids=tuple(range(count)))

    @classmethod
    def parse(cls, path: str, values: Array, lines: tuple[int, ...], mm_per_unit: float) -> Cells:
        """The plane ids, whole numbers (others refused with their row)."""
        from ..data import check_plane_ids

        check_plane_ids(path, values[:, 0], lines)
        return Cells(values)

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        if options.noise is not None:
            raise ParameterError("--noise-model is for point and reflector readings, not plane touches")
        return cls.for_data(em, data)

    def settings(self) -> tuple[dict[str, float], dict[str, Any]]:
        """The reference planes (its parameters are small changes of them)."""
        return {}, {"plane_ids": list(self.plane_ids), "normals": self.normals.tolist(),
                    "distances_mm": np.asarray(self.distances_mm, float).tolist()}

    @classmethod
    def from_settings(cls, em: ErrorModel, data: MeasurementSet, noise: dict[str, float],
                      reference: dict[str, Any], cameras: tuple[Any, ...] = (),
                      source: str = "") -> MeasurementModel:
        """The calibration's planes; every plane of ``data`` must be one of them."""
        try:
            ids = [int(i) for i in reference["plane_ids"]]
            normals = np.array(reference["normals"], float).reshape(len(ids), 3)
            distances = np.array(reference["distances_mm"], float).reshape(len(ids))
        except (KeyError, TypeError, ValueError) as err:
            raise SettingsError("must hold the planes' plane_ids, normals and distances_mm (written from "
                                "schema version 5 on)", fix="re-run ta40-calib calibrate to validate plane "
                                "touches") from err
        planes = cls(ids, normals, distances, **noise)
        planes.plane_index(data)  # refuses a plane the calibration has not seen, naming the file
        return planes

    def held_out_start(self, em: ErrorModel, data: MeasurementSet) -> MeasurementModel:
        """The planes fitted to the nominal arm's touches of ``data``, as calibrate starts."""
        return type(self).for_data(em, data)

    def record_positions(self, result: Fit, data: MeasurementSet,
                         nominal_mm: Array | None = None) -> RecordPositions:
        """The calibrated tool point, its foot on its estimated plane as "measured", the nominal
        arm's point (robot root frame)."""
        em = result.error_model
        calibrated = result.predict_mm(data.q_rad)
        normals = self.planes(result.instrument)[0][self.plane_index(data)]
        residual = self.observations(data) - result.predict_observations(data)  # every row, outliers too
        touched = calibrated + residual[:, :1] * normals
        return RecordPositions(touched, calibrated, em.positions_mm(np.zeros(em.n_parameters), data.q_rad))

    @property
    def instrument_layout(self) -> ParameterLayout:
        out = []
        for plane in self.plane_ids:
            out += [Parameter(f"plane{plane}", "normal", "a", "rad"),
                    Parameter(f"plane{plane}", "normal", "b", "rad"),
                    Parameter(f"plane{plane}", "distance", "", "mm")]
        return ParameterLayout(tuple(out))

    def observations(self, data: MeasurementSet) -> Array:
        return np.zeros((len(data), 1))

    def register(self, em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Registration:
        return Registration(np.eye(3), np.zeros(3))  # no instrument frame: the robot's root frame

    def plane_index(self, data: MeasurementSet) -> NDArray[np.intp]:
        """Each touch's plane, as an index into ``plane_ids``."""
        return self._plane_index(data)

    def _plane_index(self, data: MeasurementSet) -> NDArray[np.intp]:
        touched = data.values("plane")
        if touched is None:
            raise CalibrationError(f"{data.source}: plane touches need the plane column")
        where = {plane: i for i, plane in enumerate(self.plane_ids)}
        ids = touched[:, 0].astype(int)
        unknown = sorted(set(ids.tolist()) - set(where))
        if unknown:
            raise CalibrationError(f"{data.source}: plane ids {unknown} are not among {list(self.plane_ids)}")
        return np.array([where[i] for i in ids], dtype=np.intp)

    def planes(self, instrument: Array) -> tuple[Array, Array, Array]:
        """(normals (k, 3), distances (k,) mm, d normal / d (a, b) (k, 3, 2)) at ``instrument``."""
        values = np.asarray(instrument, float).reshape(-1, 3)
        normals, derivative = np.empty((len(values), 3)), np.empty((len(values), 3, 2))
        for k, (a, b, _) in enumerate(values):
            w = self.tangents[k] @ np.array([a, b])
            rotation = pin.exp3(w)
            normals[k] = rotation @ self.normals[k]
            derivative[k] = -rotation @ pin.skew(self.normals[k]) @ pin.Jexp3(w) @ self.tangents[k]
        return normals, self.distances_mm + values[:, 2], derivative

    def _linearize(self, em: ErrorModel, x: Array, instrument: Array, q_rad: Array, which: NDArray[np.intp],
                   columns: ArrayLike | None = None, payload_kg: Array | None = None) -> Linearization:
        points, jac = em.evaluate(x, q_rad, payload_kg=payload_kg)
        if columns is not None:
            jac = jac[:, :, np.asarray(columns, dtype=int)]
        normals, distances, derivative = self.planes(instrument)
        n = normals[which]
        distance = np.einsum("ni,ni->n", n, points) - distances[which]
        arm = np.einsum("ni,nip->np", n, jac)[:, None, :]
        inst = np.zeros((len(points), 1, 3 * len(self.plane_ids)))
        rows = np.arange(len(points))
        inst[rows, 0, 3 * which] = np.einsum("ni,ni->n", points, derivative[which, :, 0])
        inst[rows, 0, 3 * which + 1] = np.einsum("ni,ni->n", points, derivative[which, :, 1])
        inst[rows, 0, 3 * which + 2] = -1.0
        return Linearization(distance[:, None], distance[:, None], arm, inst)

    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: ArrayLike | None = None) -> Linearization:
        which = self._plane_index(data)
        return self._linearize(em, x, instrument, data.q_rad, which, columns, data.payload_kg)

    def _design(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None) -> Linearization:
        """The Jacobians at touches: each pose (plane i mod k) moved onto its plane by Newton
        (a pose that cannot reach it: zero rows), since only touches show what planes cannot
        see (the scale: at a touch, scaling the arm and the planes changes no distance)."""
        which = np.arange(len(q_rad)) % len(self.plane_ids)
        q = touch_planes(em, np.zeros(em.n_parameters), q_rad, self.normals[which], self.distances_mm[which])
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(q).all(axis=1))
        lin = self._linearize(em, np.zeros(em.n_parameters), np.zeros(3 * len(self.plane_ids)),
                              np.where(ok[:, None], q, 0.0), which, columns)
        lin.arm_jacobian[~ok] = 0.0
        lin.instrument_jacobian[~ok] = 0.0
        return lin

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        return self._design(em, q_rad, columns).arm_jacobian

    def design_instrument_jacobian(self, em: ErrorModel, q_rad: Array) -> Array:
        return self._design(em, q_rad, []).instrument_jacobian

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        from ta40_pin.generalized_errors import ERROR_NAMES

        rule = ("planes replace the instrument frame: a rigid motion of the whole arm moves every touch "
                "point as the inverse motion of every plane does, so the plane parameters absorb it")
        out = [Elimination(f"frame0.{err}", rule) for err in ERROR_NAMES]
        # What the chain's rule moves from frame 0 into frame 1 (along / about joint 1's axis) is a
        # rigid motion of the arm too: one parameter of frame 1 per such direction goes as well.
        frames = error_frames_at_zero(em)
        moved = ("trans_z", "rot_z") if em.joint_types[0] == "revolute" else ("trans_x", "trans_y", "trans_z",
                                                                              "rot_z")
        own = {"trans_z", "rot_z"} if em.n_joints > 1 and em.joint_types[1] == "revolute" else set()
        taken: set[str] = set()
        for err in moved:
            twist = np.zeros(6)
            twist[ERROR_NAMES.index(err)] = 1e-3 if err.startswith("trans") else 1.0
            terms = [(name, abs(c) * (1e3 if name.split(".")[1].startswith("trans") else 1.0))
                     for name, c in absorbed_by_next(em, frames, 0, twist)]
            candidates = [(c, name) for name, c in terms if name.split(".")[1].startswith(err[:3])
                          and name.split(".")[1] not in own and name not in taken]
            if candidates:
                name = max(candidates)[1]
                taken.add(name)
                out.append(Elimination(name, f"planes: frame0.{err} moves into frame1 along this parameter "
                                       "(the joint's rule), a rigid motion of the arm the planes absorb"))
        out += PointMeasurement().structural_eliminations(em, axis_tolerance_mm)
        out.append(self._scale_elimination(em, {e.parameter for e in out}))
        return out

    @staticmethod
    def _scale_elimination(em: ErrorModel, eliminated: set[str],
                           why: str = "planes measure no length: scaling the arm and every plane's "
                                      "distance together scales every distance to its plane") -> Elimination:
        """Planes measure no length: scaling the arm about its root and every plane's distance
        together scales every residual (zero at a touch), so one length is kept at nominal: the
        kept translation that carries most of a uniform scale of the arm (least squares of
        d p / d scale = p over random poses on the kept translations and frame 0's)."""
        chain = set()
        for k, kind in enumerate(em.joint_types):
            moved = ("trans_z", "rot_z") if kind == "revolute" else ("trans_x", "trans_y", "trans_z", "rot_z")
            chain |= {f"frame{k}.{err}" for err in moved}
        columns = [i for i, name in enumerate(em.names) if em.layout[name].is_translation
                   and (name not in eliminated | chain or name.startswith("frame0."))]
        q = em.random_configurations(100, seed=0)
        points, jac = em.evaluate(np.zeros(em.n_parameters), q)
        scale, *_ = np.linalg.lstsq(jac[:, :, columns].reshape(-1, len(columns)), points.ravel(), rcond=None)
        candidates = [(abs(c), em.names[i]) for c, i in zip(scale, columns)
                      if not em.names[i].startswith("frame0.")]
        name = max(candidates)[1]
        return Elimination(name, f"{why}, so the scale is fixed by keeping this length (the one that "
                           "carries most of the scale) at nominal; the calibrated arm is the true one up "
                           "to that scale")
