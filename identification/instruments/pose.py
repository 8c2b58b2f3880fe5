"""A full pose measured in the instrument's frame: position and orientation of the tool.

Observations: the tool frame's position (mm) and orientation (a unit quaternion, scalar
last, ROS order) in the instrument frame. Residuals, 6 rows per pose: the position
difference (mm) and the orientation error on SO(3), log3(R_measured^T R_predicted) (rad):
a rotation vector, never a difference of Euler angles.

Jacobian of the orientation rows: with R_predicted perturbed on the right by a body
rotation d, log3(E exp(d)) = log3(E) + Jlog3(E) d, and d = R_tool^T w for the angular
velocity w in the robot's root frame (the angular rows of the error model's
LOCAL_WORLD_ALIGNED Jacobian), so d log3 / d x = Jlog3(E) R_tool^T J_w.

Noise model: independent position noise ``position_noise_mm`` per coordinate and
orientation noise ``rotation_noise_rad`` per axis: residual rows are whitened by them, so
the fit's noise scale is 1 when the stated noise is right. No structural redundancy
beyond the chain's own: the classical count 4R + 2P + 6.

Mixed rows: a pose whose quaternion cells are empty (NaN) gives its position only; its
orientation rows are masked (residual and Jacobian 0), so it counts 3 equations.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import ParameterError

from ..registration import Registration
from .base import (
    Array,
    Cells,
    Linearization,
    MeasurementModel,
    MeasurementOptions,
    ToolPointRegistration,
    rms_max,
)

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["PoseMeasurement", "DEFAULT_POSITION_NOISE_MM", "DEFAULT_ROTATION_NOISE_RAD"]

DEFAULT_POSITION_NOISE_MM = 0.05
DEFAULT_ROTATION_NOISE_RAD = float(np.radians(0.01))


def rotations_from_quaternions(xyzw: Array) -> Array:
    """(N, 3, 3) rotation matrices of unit quaternions (x, y, z, w)."""
    return np.array([pin.Quaternion(w, x, y, z).toRotationMatrix() for x, y, z, w in xyzw])


class PoseMeasurement(ToolPointRegistration, MeasurementModel):
    kind: ClassVar[str] = "pose"
    rows = 6
    distance_unit = "sigma"
    reading_columns: ClassVar[tuple[str, ...]] = ("x", "y", "z", "qx", "qy", "qz", "qw")
    header: ClassVar[str] = "q1..qn,x,y,z,qx,qy,qz,qw"
    compared: ClassVar[str] = "poses"
    needs: ClassVar[str] = "orientations (columns qx,qy,qz,qw)"
    tool_points: ClassVar[bool] = True

    def __init__(self, position_noise_mm: float = DEFAULT_POSITION_NOISE_MM,
                 rotation_noise_rad: float = DEFAULT_ROTATION_NOISE_RAD):
        self.position_noise_mm = float(position_noise_mm)
        self.rotation_noise_rad = float(rotation_noise_rad)

    @classmethod
    def optional_groups(cls, columns: list[str]) -> list[list[int]]:
        """A pose row without its orientation: the four quaternion cells empty together."""
        return [[columns.index(c) for c in ("qx", "qy", "qz", "qw")]]

    @classmethod
    def parse(cls, path: str, values: Array, lines: tuple[int, ...], mm_per_unit: float) -> Cells:
        """The position (mm) and the unit quaternion (normalised within 1e-3; others refused)."""
        from ..data import unit_quaternions

        return Cells(np.hstack([values[:, :3] * mm_per_unit, unit_quaternions(path, values[:, 3:], lines)]))

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        if options.noise is not None:
            raise ParameterError("--noise-model is for point and reflector readings; a pose's noise is "
                                 "--position-noise-mm and --rotation-noise-deg")
        return cls.for_data(em, data, position_noise_mm=options.position_noise_mm,
                            rotation_noise_rad=options.rotation_noise_rad)

    def settings(self) -> tuple[dict[str, float], dict[str, Any]]:
        noise = {"position_noise_mm": self.position_noise_mm, "rotation_noise_rad": self.rotation_noise_rad}
        return noise, {}

    def reading_errors(self, residual: Array, seen: NDArray[np.bool_],
                       unit: str) -> tuple[dict[str, float], int]:
        """The position distance (mm) and the orientation error's angle (``rms_deg``, ``max_deg``;
        poses with an orientation); one reading per pose."""
        out = rms_max(np.linalg.norm(residual[:, :3], axis=1), "mm")
        oriented = seen[:, 3:].all(axis=1)
        if oriented.any():
            out.update(rms_max(np.degrees(np.linalg.norm(residual[oriented, 3:], axis=1)), "deg"))
        return out, len(residual)

    def stated_weights(self) -> Array:
        return np.r_[np.full(3, 1 / self.position_noise_mm), np.full(3, 1 / self.rotation_noise_rad)]

    def _measured_rotations(self, data: MeasurementSet) -> Array:
        """(N, 3, 3); NaN for a row without orientation."""
        if data.orientations_xyzw is None:
            from ..data import DataFileError

            raise DataFileError(data.source, "a pose measurement needs orientations (columns qx,qy,qz,qw)")
        quats = data.orientations_xyzw
        seen = np.isfinite(quats).all(axis=1)
        out = np.full((len(quats), 3, 3), np.nan)
        if seen.any():
            out[seen] = rotations_from_quaternions(quats[seen])
        return out

    def observations(self, data: MeasurementSet) -> Array:
        rotations = self._measured_rotations(data)
        logs = np.array([pin.log3(r) if np.isfinite(r).all() else np.full(3, np.nan) for r in rotations])
        return np.hstack([data.positions_mm, logs.reshape(len(rotations), 3)])

    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: ArrayLike | None = None) -> Linearization:
        positions, jac = em.evaluate(x, data.q_rad, rows=6, payload_kg=data.payload_kg)
        if columns is not None:  # all columns, then these: the same arithmetic whatever the columns
            jac = jac[:, :, np.asarray(columns, dtype=int)]
        tool = em.placements(x, data.q_rad, payload_kg=data.payload_kg)[:, :3, :3]
        predicted_rotation = np.einsum("ij,njk->nik", registration.rotation, tool)
        measured = self._measured_rotations(data)
        n = len(positions)
        residual = np.empty((n, 6))
        out = np.empty_like(jac)
        residual[:, :3] = registration.apply(positions) - data.positions_mm
        out[:, :3] = np.einsum("ij,njp->nip", registration.rotation, jac[:, :3])
        for i in range(n):
            if not np.isfinite(measured[i]).all():  # position only: orientation rows masked
                residual[i, 3:], out[i, 3:] = 0.0, 0.0
                continue
            error = measured[i].T @ predicted_rotation[i]
            residual[i, 3:] = pin.log3(error)
            out[i, 3:] = pin.Jlog3(error) @ tool[i].T @ jac[i, 3:]
        predicted = np.hstack([registration.apply(positions),
                               np.array([pin.log3(r) for r in predicted_rotation])])
        return Linearization(predicted, residual, out, np.zeros((n, 6, 0)))

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        zero = np.zeros(em.n_parameters)
        jac = em.jacobian(zero, q_rad, rows=6, columns=columns)
        tool = em.placements(zero, q_rad)[:, :3, :3]
        jac[:, 3:] = np.einsum("nji,njp->nip", tool, jac[:, 3:])
        return jac

    def position_sigma_mm(self, noise_scale: float) -> float:
        return noise_scale * self.position_noise_mm

    def whitening(self, data: MeasurementSet) -> Array:
        weights = np.r_[np.full(3, 1.0 / self.position_noise_mm), np.full(3, 1.0 / self.rotation_noise_rad)]
        return np.broadcast_to(np.diag(weights), (len(data), 6, 6))
