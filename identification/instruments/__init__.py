"""Measurement models: one contract (:mod:`.base`), one small file per instrument.

    measurement_model("point")          # a tracker following one reflector
    measurement_model("pose", position_noise_mm=0.05, rotation_noise_rad=1.7e-4)
    measurement_model("reflectors", count=3)   # several reflectors, offsets estimated
    measurement_for(em, data)           # the model a data set's header names, sized to it

``"position"`` is accepted as the old name of ``"point"``. A new instrument is one file (a
:class:`MeasurementModel`) and one line here, ``MEASUREMENT_MODELS[Gauge.kind] = Gauge``: the
files, the command line's API, the record and ``validate`` reach it through its contract.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping
from typing import TYPE_CHECKING, Any

from ta40_pin._lazy import lazy_exports
from ta40_pin.errors import ParameterError

from .base import Linearization, MeasurementModel, MeasurementOptions, RecordPositions, SettingsError
from .noise import TrackerNoise, parse_noise_model
from .point import PointMeasurement

if TYPE_CHECKING:  # for type checkers and editors: the instruments loaded on first use, imported eagerly
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel
    from .board import BoardMeasurement
    from .board_intrinsics import BoardIntrinsicsMeasurement
    from .camera import CameraIntrinsics, CameraMeasurement, read_camera_info
    from .eye_in_hand import EyeInHandMeasurement
    from .planes import PlanesMeasurement
    from .pose import PoseMeasurement
    from .reflectors import ReflectorsMeasurement

__all__ = ["Linearization", "MeasurementModel", "MeasurementOptions", "RecordPositions", "SettingsError",
           "instrument_class", "PointMeasurement", "PoseMeasurement",
           "ReflectorsMeasurement", "PlanesMeasurement", "CameraMeasurement", "CameraIntrinsics",
           "read_camera_info", "BoardMeasurement", "EyeInHandMeasurement", "BoardIntrinsicsMeasurement",
           "TrackerNoise",
           "parse_noise_model",
           "MEASUREMENT_MODELS", "measurement_model", "measurement_for"]

_LAZY = {"PoseMeasurement": "pose", "ReflectorsMeasurement": "reflectors", "PlanesMeasurement": "planes",
         "CameraMeasurement": "camera", "CameraIntrinsics": "camera", "read_camera_info": "camera",
         "BoardMeasurement": "board", "EyeInHandMeasurement": "eye_in_hand",
         "BoardIntrinsicsMeasurement": "board_intrinsics"}
"""The names of the instruments a tracker's point file does not use, each imported from its
module on first use (issue 22: a geometric calibration of 1,000 points loaded all eight)."""

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)


class _Registry(MutableMapping[str, "type[MeasurementModel]"]):
    """kind -> instrument class, in registration order: a built-in instrument is named by its
    class (``"PoseMeasurement"``) and imported when first looked up, so that reading a point
    file, whose kind the first entry matches, imports none of the others. Otherwise a dict."""

    def __init__(self, entries: dict[str, type[MeasurementModel] | str]) -> None:
        self._entries = entries

    def __getitem__(self, kind: str) -> type[MeasurementModel]:
        entry = self._entries[kind]
        if isinstance(entry, str):
            module = importlib.import_module(f".{_LAZY[entry]}", __name__)
            entry = self._entries[kind] = getattr(module, entry)
        return entry

    def __contains__(self, kind: object) -> bool:
        return kind in self._entries

    def __setitem__(self, kind: str, instrument: type[MeasurementModel]) -> None:
        self._entries[kind] = instrument

    def __delitem__(self, kind: str) -> None:
        del self._entries[kind]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:  # an instrument not imported yet shown by its class's name, not imported
        return f"{type(self).__name__}({self._entries!r})"


MEASUREMENT_MODELS: MutableMapping[str, type[MeasurementModel]] = _Registry({
    PointMeasurement.kind: PointMeasurement,
    "pose": "PoseMeasurement",
    "reflectors": "ReflectorsMeasurement",
    "planes": "PlanesMeasurement",
    "camera": "CameraMeasurement",
    "board": "BoardMeasurement",
    "eye_in_hand": "EyeInHandMeasurement",
    "board_intrinsics": "BoardIntrinsicsMeasurement",
})
"""The registered instruments by kind (a mapping; a new one is one line,
``MEASUREMENT_MODELS[Gauge.kind] = Gauge``)."""
_ALIASES = {"position": "point"}


def instrument_class(kind: str) -> type[MeasurementModel]:
    """The registered instrument named ``kind`` (or its old name)."""
    name = _ALIASES.get(kind, kind)
    if name not in MEASUREMENT_MODELS:
        raise ParameterError(f"unknown measurement {kind!r}; known: {', '.join(MEASUREMENT_MODELS)}")
    return MEASUREMENT_MODELS[name]


def measurement_for(em: ErrorModel, data: MeasurementSet, measurement: str | MeasurementModel | None = None,
                    options: MeasurementOptions | None = None, **settings: Any) -> MeasurementModel:
    """The model of ``data``: ``measurement`` if it is one, else the kind it names (the
    data's own by default), sized to the data (its number of reflectors or targets): from the
    command line's or the API's ``options`` if given (:meth:`MeasurementModel.from_options`),
    else with ``settings`` as its constructor's keywords."""
    if isinstance(measurement, MeasurementModel):
        return measurement
    kind = _ALIASES.get(measurement or data.measurement_kind, measurement or data.measurement_kind)
    if kind not in MEASUREMENT_MODELS:
        raise ParameterError(f"unknown measurement {kind!r}; known: {', '.join(MEASUREMENT_MODELS)}")
    reads = MEASUREMENT_MODELS.get(data.measurement_kind)  # the model of the data's own columns
    compatible = reads is not None and issubclass(MEASUREMENT_MODELS[kind], reads)
    if not compatible and not (issubclass(MEASUREMENT_MODELS[kind], PointMeasurement)
                               and reads is not None and reads.tool_points):  # a pose file's positions
        from ..data import DataFileError

        needs = MEASUREMENT_MODELS[kind].needs or f"{kind} columns"
        raise DataFileError(data.source, f"a {kind} measurement needs {needs}; the header says "
                            f"{data.measurement_kind} data")
    if options is not None:
        return MEASUREMENT_MODELS[kind].from_options(em, data, options)
    return MEASUREMENT_MODELS[kind].for_data(em, data, **settings)


def measurement_model(kind: str | MeasurementModel, **options: Any) -> MeasurementModel:
    """The measurement model named ``kind`` (or ``kind`` itself if it already is one)."""
    if isinstance(kind, MeasurementModel):
        return kind
    name = _ALIASES.get(kind, kind)
    if name not in MEASUREMENT_MODELS:
        raise ParameterError(f"unknown measurement {kind!r}; known: {', '.join(MEASUREMENT_MODELS)}")
    return MEASUREMENT_MODELS[name](**options)
