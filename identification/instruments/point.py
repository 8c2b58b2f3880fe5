"""A point measured in the instrument's frame: a laser tracker following one reflector.

Observations: the reflector's position (x, y, z) in mm, 3 rows per pose. The instrument
frame is registered on the nominal model (Kabsch) and refined by frame 0's generalized
errors, so the model has no instrument parameters of its own. Unit weights by default:
residuals stay in mm, and the fit's noise level is in mm. With a noise model
(:class:`~identification.instruments.noise.TrackerNoise`: radial and angular noise of
a tracker at the instrument frame's origin) each reading is whitened by its own
covariance and the noise level is in multiples of the stated noise.

Structural redundancies it adds to the chain's own (rules 3 and 4 of
:mod:`identification.redundancy`): the tool frame's three rotations do not move the
point; a point on the last joint's axis makes that frame's tilts sideways translations,
again for every earlier axis the point is on (a wrist centre).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ta40_pin.errors import ParameterError

from ..elimination import Elimination, error_frames_at_zero, tool_on_axes
from ..registration import Registration
from .base import Array, Cells, Linearization, MeasurementModel, MeasurementOptions, ToolPointRegistration
from .noise import TrackerNoise, TrackerWeighted

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["PointMeasurement"]


class PointMeasurement(ToolPointRegistration, TrackerWeighted):
    kind: ClassVar[str] = "point"
    rows = 3
    reading_columns: ClassVar[tuple[str, ...]] = ("x", "y", "z")
    header: ClassVar[str] = "q1..qn,x,y,z"
    compared: ClassVar[str] = "tool points"
    tool_points: ClassVar[bool] = True
    optional_columns: ClassVar[tuple[str, ...]] = ("sigma_x_mm", "sigma_y_mm", "sigma_z_mm")

    def __init__(self, noise: TrackerNoise | None = None):
        self.noise = noise
        if noise is not None:
            self.distance_unit = "sigma"

    @classmethod
    def parse(cls, path: str, values: Array, lines: tuple[int, ...], mm_per_unit: float) -> Cells:
        """The position, and each row's standard errors when the file gives them (mm, as named)."""
        return Cells(values[:, :3] * mm_per_unit, values[:, 3:6] if values.shape[1] > 3 else None)

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        if options.noise is not None and data.sigma is not None:
            raise ParameterError(f"{data.source}: the file states each row's noise (sigma_x_mm,...): "
                                 "--noise-model would be a second noise model; give one")
        return super().from_options(em, data, options)

    def position_sigma_mm(self, noise_scale: float) -> float:
        """Unit weights: the scale itself; a tracker model: the scale times its radial noise."""
        return noise_scale if self.noise is None else noise_scale * self.noise.radial_mm

    def whitening(self, data: MeasurementSet) -> Array | None:
        """A tracker's noise model; or each row's stated standard errors, W_i = diag(median / sigma_i)
        (the median of all of them: the fit's noise scale stays in mm); else unit weights."""
        if self.noise is not None:
            return self.noise.whitening(data.positions_mm)
        if data.sigma is None:
            return None
        weights = np.median(data.sigma) / data.sigma
        return np.einsum("ni,ij->nij", weights, np.eye(3))

    def observations(self, data: MeasurementSet) -> Array:
        return data.positions_mm

    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: ArrayLike | None = None) -> Linearization:
        positions, jac = em.evaluate(x, data.q_rad, columns=columns, payload_kg=data.payload_kg)
        predicted = registration.apply(positions)
        jac = np.matmul(registration.rotation, jac)  # each pose's rows turned into the instrument frame
        return Linearization(predicted, predicted - data.positions_mm, jac, np.zeros((len(jac), 3, 0)))

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        return em.jacobian(np.zeros(em.n_parameters), q_rad, columns=columns)

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        n = em.n_joints
        out = [Elimination(f"frame{n}.{err}", "position-only measurement: a rotation of the tool frame "
                           "about its origin does not move the measured point")
               for err in ("rot_x", "rot_y", "rot_z")]
        for k, height, _ in tool_on_axes(em, error_frames_at_zero(em), axis_tolerance_mm):
            joint_name = em.robot.model.names[em.chain[k]]
            rule = (f"position-only measurement, point on joint {joint_name!r}'s axis ({height:.6g} mm "
                    f"along it, within {axis_tolerance_mm:g} mm): tilting frame{k} moves it like a "
                    "sideways translation")
            out.append(Elimination(f"frame{k}.rot_x", rule, ((f"frame{k}.trans_y", -height),)))
            out.append(Elimination(f"frame{k}.rot_y", rule, ((f"frame{k}.trans_x", height),)))
        return out
