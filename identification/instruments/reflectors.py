"""Several reflectors on the tool, each followed by a laser tracker: k points per pose.

Observations: reflector j's position (x_j, y_j, z_j) in mm in the instrument frame, 3k
rows per pose; an entry not seen in a pose (the beam blocked) is NaN and its rows are
masked. Each reflector sits at an unknown offset o_j (mm) in the tool frame, estimated
with the arm: the instrument parameters ``reflector{j}.offset_{x,y,z}``.

Prediction, with the tool frame at (R, p) in the robot's root frame and the registration
(R_i, t_i): m_j = R_i (p + R o_j) + t_i. Jacobians: d m_j / d x = R_i (J_v - [R o_j]_x J_w)
(J_v, J_w the LOCAL_WORLD_ALIGNED rows of the error model), d m_j / d o_j = R_i R.

Structural redundancy it adds to the chain's own: a rigid motion of the tool frame moves
every reflector exactly as a change of its offset does, so frame n's six errors are
absorbed by the offsets (they are eliminated, and the offsets carry them). What remains
is more than a point gives: with two or more reflectors off the last axis the tool
frame's orientation is measured (the offsets are known in it), so the last joint's tilts
(rule 4 of a point on its axis) are identifiable, and the TA-40 identifies 24 arm
parameters plus 3k offsets (a single point: 25).

Noise: unit weights (mm), or a tracker's noise model per reflector (as for a point).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import CalibrationError, ParameterError

from ..elimination import Elimination
from ..parameters import Parameter, ParameterLayout
from ..registration import Registration, register_points
from .base import (
    Array,
    Cells,
    Fit,
    Linearization,
    RecordPositions,
    masked_linearization,
)
from .noise import TrackerNoise, TrackerWeighted

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["ReflectorsMeasurement", "DESIGN_OFFSETS_MM"]

DESIGN_OFFSETS_MM = np.array([[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0], [-40.0, -70.0, 40.0],
                              [0.0, 0.0, 120.0], [60.0, 60.0, 80.0], [-60.0, 60.0, 80.0]])
"""Offsets the rank tests use when no data give them (a typical triad of nests on a tool
plate, then more), mm in the tool frame."""


def _skew(v: Array) -> Array:
    """(N, 3, 3) cross-product matrices of (N, 3) vectors."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


class ReflectorsMeasurement(TrackerWeighted):
    kind: ClassVar[str] = "reflectors"
    rows = 3  # per instance: 3 per reflector; every row a position
    reading_columns: ClassVar[tuple[str, ...]] = ("x", "y", "z")
    numbered: ClassVar[bool] = True
    header: ClassVar[str] = "q1..qn,x1,y1,z1,x2,..."
    compared: ClassVar[str] = "reflector readings"
    needs: ClassVar[str] = "columns x1,y1,z1,x2,..."

    def __init__(self, count: int = 3, noise: TrackerNoise | None = None,
                 design_offsets_mm: Array | None = None):
        if count < 1:
            raise ParameterError(f"the number of reflectors must be at least 1, got {count}")
        self.count = int(count)
        self.rows = 3 * self.count
        self.position_rows = tuple(range(self.rows))
        self.noise = noise
        if noise is not None:
            self.distance_unit = "sigma"
        offsets = DESIGN_OFFSETS_MM if design_offsets_mm is None else np.asarray(design_offsets_mm, float)
        if len(offsets) < self.count:
            raise ParameterError(f"{self.count} reflectors need as many design offsets, got {len(offsets)}")
        self.design_offsets_mm = offsets[: self.count]

    @classmethod
    def for_data(cls, em: ErrorModel, data: MeasurementSet, **options: Any) -> ReflectorsMeasurement:
        if data.kind != cls.kind:
            raise CalibrationError(f"{data.source}: not a reflectors file (header q1..qn,x1,y1,z1,x2,...)")
        return cls(data.observations.shape[1] // 3, **options)

    @classmethod
    def for_design(cls, count: int) -> ReflectorsMeasurement:
        return cls(count)

    @classmethod
    def parse(cls, path: str, values: Array, lines: tuple[int, ...], mm_per_unit: float) -> Cells:
        return Cells(values * mm_per_unit)

    def record_positions(self, result: Fit, data: MeasurementSet,
                         nominal_mm: Array | None = None) -> RecordPositions:
        """The first reflector seen in each row: measured, calibrated, and the nominal arm with
        the offsets and registration the fit started from."""
        em = result.error_model
        registration = self.register(em, data)
        start = self.initial_instrument(em, data, registration)
        nominal = self.linearize(em, np.zeros(em.n_parameters), start, registration, data).predicted
        calibrated = result.predict_observations(data)
        seen = self.mask(data).reshape(len(data), -1, 3).all(axis=2)
        first = np.argmax(seen, axis=1)
        rows = np.arange(len(data))

        def pick(values: Array) -> Array:
            return values.reshape(len(data), -1, 3)[rows, first]

        return RecordPositions(pick(self.observations(data)), pick(calibrated), pick(nominal))

    @property
    def instrument_layout(self) -> ParameterLayout:
        return ParameterLayout(tuple(Parameter(f"reflector{j + 1}", "offset", axis, "mm")
                                     for j in range(self.count) for axis in "xyz"))

    def observations(self, data: MeasurementSet) -> Array:
        if data.readings is None or data.readings.shape[1] != self.rows:
            raise CalibrationError(f"{data.source}: {self.count} reflectors need {self.rows} columns "
                                   "x1,y1,z1,...")
        return data.readings

    def _initial(self, em: ErrorModel, data: MeasurementSet) -> tuple[Registration, Array]:
        """Registration and offsets of the nominal model, alternating: Kabsch on every seen
        reflector at the current offsets, then the offsets by linear least squares
        (R_tool o_j = R_i^T (m_j - t_i) - p_tool), from offsets 0 (the flange itself)."""
        placements = em.placements(np.zeros(em.n_parameters), data.q_rad)
        rotation, origin = placements[:, :3, :3], placements[:, :3, 3]
        measured = self.observations(data).reshape(len(data), self.count, 3)
        seen: NDArray[np.bool_] = np.asarray(np.isfinite(measured).all(axis=2))
        offsets = np.zeros((self.count, 3))
        for _ in range(30):
            model = origin[:, None, :] + np.einsum("nij,kj->nki", rotation, offsets)
            registration = register_points(model[seen], measured[seen])
            local = (measured - registration.translation_mm) @ registration.rotation  # R_i^T (m - t)
            new = np.array([np.linalg.lstsq(rotation[seen[:, j]].reshape(-1, 3),
                                            (local[seen[:, j], j] - origin[seen[:, j]]).ravel(),
                                            rcond=None)[0] for j in range(self.count)])
            change = float(np.abs(new - offsets).max())
            offsets = new
            if change < 1e-9:
                break
        return registration, offsets.ravel()

    def register(self, em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Registration:
        return self._initial(em, data)[0]

    def initial_instrument(self, em: ErrorModel, data: MeasurementSet, registration: Registration) -> Array:
        return self._initial(em, data)[1]

    def _jacobians(self, em: ErrorModel, x: Array, offsets: Array, q_rad: Array,
                   rotation_i: Array, columns: ArrayLike | None = None,
                   payload_kg: Array | None = None) -> tuple[Array, Array, Array]:
        """Root-frame reflector positions (N, k, 3), their arm Jacobian (N, 3k, p) and
        offsets Jacobian (N, 3k, 3k), both turned by ``rotation_i`` (``payload_kg``: per pose,
        for a model that bends under it)."""
        origin, jac = em.evaluate(x, q_rad, rows=6, payload_kg=payload_kg)
        if columns is not None:
            jac = jac[:, :, np.asarray(columns, dtype=int)]
        tool = em.placements(x, q_rad, payload_kg=payload_kg)[:, :3, :3]
        n = len(origin)
        points = np.empty((n, self.count, 3))
        arm = np.empty((n, self.rows, jac.shape[2]))
        inst = np.zeros((n, self.rows, self.rows))
        turned = np.einsum("ij,njk->nik", rotation_i, tool)
        for j, o in enumerate(np.asarray(offsets).reshape(self.count, 3)):
            lever = tool @ o
            points[:, j] = origin + lever
            block = slice(3 * j, 3 * j + 3)
            arm[:, block] = np.einsum("ij,njp->nip", rotation_i, jac[:, :3] - _skew(lever) @ jac[:, 3:])
            inst[:, block, block] = turned
        return points, arm, inst

    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: ArrayLike | None = None) -> Linearization:
        points, arm, inst = self._jacobians(em, x, instrument, data.q_rad, registration.rotation, columns,
                                            data.payload_kg)
        predicted = registration.apply(points.reshape(-1, 3)).reshape(len(data), self.rows)
        return masked_linearization(predicted, self.observations(data), arm, inst)

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        return self._jacobians(em, np.zeros(em.n_parameters), self.design_offsets_mm, q_rad,
                               np.eye(3), columns)[1]

    def design_instrument_jacobian(self, em: ErrorModel, q_rad: Array) -> Array:
        return self._jacobians(em, np.zeros(em.n_parameters), self.design_offsets_mm, q_rad,
                               np.eye(3), [])[2]

    def position_sigma_mm(self, noise_scale: float) -> float:
        return noise_scale if self.noise is None else noise_scale * self.noise.radial_mm

    def whitening(self, data: MeasurementSet) -> Array | None:
        if self.noise is None:
            return None
        measured = self.observations(data).reshape(len(data), self.count, 3)
        placeholder = np.where(np.isfinite(measured), measured, 1000.0)  # masked rows: any finite W
        out = np.zeros((len(data), self.rows, self.rows))
        for j in range(self.count):
            out[:, 3 * j: 3 * j + 3, 3 * j: 3 * j + 3] = self.noise.whitening(placeholder[:, j])
        return out

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        from ta40_pin.generalized_errors import ERROR_NAMES

        n = em.n_joints
        rule = ("reflector offsets: a rigid motion of the tool frame moves every reflector as a change "
                "of its offset does, so the offsets absorb it (the tool's orientation is measured "
                "through them)")
        return [Elimination(f"frame{n}.{err}", rule) for err in ERROR_NAMES]
