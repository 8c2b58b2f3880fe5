"""Measurement models: one contract (:mod:`.base`), one small file per instrument.

    measurement_model("point")          # a tracker following one reflector
    measurement_model("pose", position_noise_mm=0.05, rotation_noise_rad=1.7e-4)

``"position"`` is accepted as the old name of ``"point"``.
"""

from __future__ import annotations

from ta40_pin.errors import ParameterError

from .base import Linearization, MeasurementModel
from .point import PointMeasurement
from .pose import PoseMeasurement

__all__ = ["Linearization", "MeasurementModel", "PointMeasurement", "PoseMeasurement",
           "MEASUREMENT_MODELS", "measurement_model"]

MEASUREMENT_MODELS: dict[str, type[MeasurementModel]] = {
    PointMeasurement.kind: PointMeasurement,
    PoseMeasurement.kind: PoseMeasurement,
}
_ALIASES = {"position": "point"}


def measurement_model(kind: str | MeasurementModel, **options: float) -> MeasurementModel:
    """The measurement model named ``kind`` (or ``kind`` itself if it already is one)."""
    if isinstance(kind, MeasurementModel):
        return kind
    name = _ALIASES.get(kind, kind)
    if name not in MEASUREMENT_MODELS:
        raise ParameterError(f"unknown measurement {kind!r}; known: {', '.join(MEASUREMENT_MODELS)}")
    return MEASUREMENT_MODELS[name](**options)
