"""The measurement-model contract: what an instrument supplies to the estimator.

A calibration fits the arm's parameters (and the instrument's own) to observations. Every
instrument, a laser tracker following one reflector, a tracker giving full poses, a camera,
touched planes, is a :class:`MeasurementModel` that states:

* ``kind``, its name in files and on the command line, and ``rows``, the residual rows
  per pose (3 for a point, 6 for a pose, 2 per target for a camera, 1 for a plane touch);
* :meth:`observations`: the measured values of a data set, (N, rows), NaN where an
  entry was not seen;
* :meth:`register`: the instrument frame, registered once on the nominal model
  (Kabsch for points); frame 0's generalized errors then refine it in the fit;
* ``instrument_layout`` and :meth:`initial_instrument`: its own parameters (reflector
  offsets, camera pose, plane parameters), estimated with the arm; empty when the
  registration and frame 0 hold everything;
* :meth:`linearize`: at errors x and instrument parameters, the predicted observations,
  the residuals *predicted - measured* (N, rows) and their Jacobians with respect to
  every generalized error (N, rows, 6(n+1)) and to the instrument parameters
  (N, rows, n_inst), in the observation's units (mm, rad, px);
* :meth:`design_jacobian`: the same Jacobians at zero errors for poses alone, without
  data, for the rank tests of the redundancy analysis;
* :meth:`whitening`: its noise model, the per-pose matrices W_i with W_i r_i ~ N(0, s^2 I)
  for an unknown common scale s (the fit estimates s); None for unit weights. The
  robust scale uses the median of the chi distribution with ``rows`` degrees of freedom
  (:func:`identification.robust.chi_median`);
* :meth:`structural_eliminations`: the redundancies this measurement adds to the
  chain's own (:mod:`identification.redundancy`): for a point, the tool frame's
  rotations and the tilts of axes through the point.

And what the files, the command line, the record and ``validate`` need of it, so that an
instrument is its own file and one line in ``MEASUREMENT_MODELS``:

* :meth:`columns` and :meth:`parse`: its columns after q1..qn in a measurement file and
  the observations (:class:`Cells`) their cells give, which a
  :class:`~identification.data.MeasurementSet` holds with their column names
  (:func:`identification.data.read_measurements` asks every registered instrument);
* :meth:`from_options`: the model that the command line's and the API's options
  (:class:`MeasurementOptions`) give for a data set;
* :meth:`settings` and :meth:`from_settings`: what the record keeps of it (its stated noise,
  what it was built on) and the model that a record and held-out data give back;
  :meth:`fitted_settings` and :meth:`fitted_files`: what it adds after a fit (a camera's
  estimated intrinsics, and their camera_info.yaml);
* :meth:`record_positions`: the measured, calibrated and nominal points per row that a
  record's pose table and the 3D scene show;
* :meth:`reading_errors` and ``compared``: how ``validate`` scores held-out readings;
* :meth:`stated_weights`: the weights of the design's rows, for planning and accuracy.

The estimator (:mod:`identification.estimation`), the robust fit, the redundancy and
determinability analyses and the report reach an instrument through this contract only.
``docs/architecture.md`` has a worked example of adding one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import CalibrationError

from ..elimination import Elimination
from ..metrics import rms
from ..parameters import ParameterLayout
from ..registration import Registration, register_points

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["Cells", "Fit", "Linearization", "MeasurementModel", "MeasurementOptions", "RecordPositions",
           "SettingsError", "ToolPointRegistration", "masked_linearization", "nominal_tool_points", "rms_max"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Linearization:
    """A measurement model at one parameter point: residuals and their Jacobians."""

    predicted: Array
    """(N, rows) in the observation's units."""
    residual: Array
    """(N, rows): predicted - measured; 0 where the entry was not observed."""
    arm_jacobian: Array
    """(N, rows, 6(n+1)): d residual / d generalized errors; 0 rows where not observed."""
    instrument_jacobian: Array
    """(N, rows, n_inst): d residual / d instrument parameters."""


class SettingsError(CalibrationError):
    """A record's settings of an instrument that cannot give its model back; ``fix`` says what to do
    (the record names its file and field)."""

    def __init__(self, message: str, fix: str = ""):
        self.fix = fix
        super().__init__(message)


@dataclass(frozen=True)
class MeasurementOptions:
    """What the command line and the API say of an instrument beyond its kind; each instrument
    takes what is its own (:meth:`MeasurementModel.from_options`) and refuses what is not."""

    noise: Any = None
    """A tracker's noise model (:class:`~identification.instruments.noise.TrackerNoise`), or None."""
    position_noise_mm: float = 0.05
    """A pose's stated position noise, mm per coordinate."""
    rotation_noise_rad: float = float(np.radians(0.01))
    """A pose's stated orientation noise, rad per axis."""
    cameras: tuple[Any, ...] = ()
    """A camera's intrinsics (:class:`~identification.instruments.camera.CameraIntrinsics`), one or two."""
    pixel_noise_px: float = 0.5
    """A camera's stated pixel noise, px per coordinate."""


class Fit(Protocol):
    """What :meth:`MeasurementModel.record_positions` reads of a fit (an
    :class:`~identification.estimation.CalibrationResult`, which sits above this contract)."""

    @property
    def error_model(self) -> ErrorModel: ...
    @property
    def x(self) -> Array: ...
    @property
    def instrument(self) -> Array: ...
    @property
    def instrument_estimates(self) -> dict[str, tuple[float, float]]: ...
    @property
    def registration(self) -> Registration: ...
    def predict_mm(self, q_rad: Array) -> Array: ...
    def predict_observations(self, data: MeasurementSet) -> Array: ...


class Cells(NamedTuple):
    """What :meth:`MeasurementModel.parse` reads of a measurement file's cells after the joints."""

    observations: Array
    """(N, k) its columns in its units (a length in mm), NaN where not seen: the
    :class:`~identification.data.MeasurementSet`'s ``observations``."""
    sigma: Array | None = None
    """(N, k) each row's standard errors, from its optional columns; None without them."""


class RecordPositions(NamedTuple):
    """Per data row, (N, 3) mm: what a record's pose table and the 3D scene show of a pose."""

    measured: Array
    calibrated: Array
    nominal: Array
    """The nominal arm, registered (or with the instrument parameters the fit started from)."""


def rms_max(values: Array, unit: str) -> dict[str, float]:
    """``rms_<unit>`` and ``max_<unit>`` of ``values`` (NaN max when there are none)."""
    return {f"rms_{unit}": rms(values), f"max_{unit}": float(values.max()) if values.size else float("nan")}


def masked_linearization(predicted: Array, measured: Array, arm: Array, instrument: Array) -> Linearization:
    """The linearisation of readings some of which were not seen (NaN in ``measured``): their
    residual and Jacobian rows 0 (``arm`` and ``instrument`` are zeroed there in place)."""
    seen = np.isfinite(measured)
    residual = np.where(seen, predicted - np.where(seen, measured, 0.0), 0.0)
    arm[~seen] = 0.0
    instrument[~seen] = 0.0
    return Linearization(predicted, residual, arm, instrument)


class MeasurementModel(ABC):
    """One instrument (module docstring). Subclasses are small, one file each."""

    kind: ClassVar[str]
    rows: int
    """Residual rows per pose (a class value; an instrument with a number of targets sets its own)."""
    position_rows: tuple[int, ...] = (0, 1, 2)
    """Which residual rows are a position in mm (for RMS errors in mm and the report)."""
    reading_size: int = 3
    """Rows of one reading of one target: 3 for a point (mm), 2 for a pixel, 1 for a plane touch."""
    distance_unit: str = "mm"
    """Unit of the whitened per-pose distances the robust fit judges: mm for unit weights,
    'sigma' (multiples of the stated noise) for a whitened measurement."""
    sigma_unit: str = "mm"
    """Unit of :meth:`position_sigma_mm`'s value, the fit's noise per coordinate (the
    result's ``sigma_mm``, the record's ``sigma``): "mm", or "px" for a camera."""

    reading_columns: ClassVar[tuple[str, ...]] = ()
    """Its columns after q1..qn in a measurement file; numbered per target (x1, y1, z1, x2,
    ...) when ``numbered``."""
    numbered: ClassVar[bool] = False
    """Whether its file has numbered targets (several reflectors, camera targets)."""
    optional_columns: ClassVar[tuple[str, ...]] = ()
    """Columns a file may add after its own, one per column (a point's per-row standard errors
    ``sigma_x_mm,...``), passed to :meth:`parse` with them: a set's ``sigma``."""
    header: ClassVar[str] = ""
    """Its file's header, for messages (``q1..qn,x,y,z``)."""
    needs: ClassVar[str] = ""
    """What its file must hold, for the message that refuses another kind's (``pixel columns
    u1,v1,...``); empty: "<kind> columns"."""
    whole_readings: ClassVar[bool] = False
    """Whether its readings are whole numbers (plane ids), written without a decimal point."""
    compared: ClassVar[str] = "readings"
    """What ``validate`` compares of held-out data of its kind, for the command line's line."""
    tool_points: ClassVar[bool] = False
    """Whether its file's first columns after the joints are the tool point x, y, z (mm): a point
    or a pose, which ``validate`` compares as tool points."""
    reading_limit: ClassVar[tuple[float, str]] = (1e7, "any instrument's range (10 km)")
    """The largest reading of any instrument of its kind, and what that is, for the input checks."""

    @property
    def instrument_layout(self) -> ParameterLayout:
        """The instrument's own parameters (empty by default)."""
        return ParameterLayout(())

    @classmethod
    def columns(cls, n_joints: int, count: int = 1, cameras: int = 1) -> list[str]:
        """Its file's header: q1..qn, then its columns (numbered for ``count`` targets, then
        ``_cam2`` copies for a second camera)."""
        tail = list(cls.reading_columns)
        if cls.numbered:
            tail = [f"{c}{k + 1}" for k in range(count) for c in cls.reading_columns]
            tail += [f"{name}_cam2" for name in tail] * (cameras - 1)
        return [f"q{i + 1}" for i in range(n_joints)] + tail

    @classmethod
    def header_sizes(cls, width: int) -> list[tuple[int, int]]:
        """The (targets, cameras) a header of ``width`` columns after the joints may have."""
        if not cls.numbered:
            return [(1, 1)] if width == len(cls.reading_columns) else []
        size = len(cls.reading_columns)
        return [(width // size, 1)] if width > 0 and width % size == 0 else []

    @classmethod
    def optional_groups(cls, columns: list[str]) -> list[list[int]]:
        """Column indices (from the first column after the joints) that may be empty together:
        each numbered target's (not seen in that pose); none by default."""
        if not cls.numbered:
            return []
        size = len(cls.reading_columns)
        return [list(range(k, k + size)) for k in range(0, len(columns), size)]

    @classmethod
    def parse(cls, path: str, values: Array, lines: tuple[int, ...], mm_per_unit: float) -> Cells:
        """The observations of the cells after the joints, (N, k) as the file writes them
        (``mm_per_unit``: the file's length unit in mm), in its units: by default as written."""
        return Cells(values)

    @classmethod
    def for_design(cls, count: int) -> MeasurementModel:
        """The model for rank tests without data (``parameters``), with ``count`` targets or planes
        where it has them; by default ``cls()``."""
        return cls()

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        """The model that the command line's (or the API's) ``options`` give for ``data``; by
        default :meth:`for_data`, with no options of its own."""
        return cls.for_data(em, data)

    def settings(self) -> tuple[dict[str, float], dict[str, Any]]:
        """What the record keeps of it (``measurement.noise``, ``measurement.reference``): its stated
        noise by name with its unit, and what it was built on, as JSON values; none by default."""
        return {}, {}

    def fitted_settings(self, result: Fit) -> tuple[dict[str, float], dict[str, Any]]:
        """What the record keeps of it after ``result``: :meth:`settings` by default; an instrument
        that estimates its own constants (a camera's intrinsics) adds them."""
        return self.settings()

    def fitted_files(self, result: Fit) -> dict[str, str]:
        """Files the record writes beside calibrated.urdf for ``result``, name -> text (a camera's
        fitted camera_info.yaml); none by default."""
        return {}

    @classmethod
    def from_settings(cls, em: ErrorModel, data: MeasurementSet, noise: dict[str, float],
                      reference: dict[str, Any], cameras: tuple[Any, ...] = (),
                      source: str = "") -> MeasurementModel:
        """The model of a record's :meth:`settings`, sized to held-out ``data`` (``source``: the
        record, for messages); by default ``for_data`` with the noise as options."""
        return cls.for_data(em, data, **noise)

    def held_out_start(self, em: ErrorModel, data: MeasurementSet) -> MeasurementModel:
        """The model ``validate`` fits the nominal arm's instrument with on held-out ``data``, as
        calibrate started: itself by default."""
        return self

    def record_positions(self, result: Fit, data: MeasurementSet,
                         nominal_mm: Array | None = None) -> RecordPositions:
        """What a record shows of each row: by default the tool point, measured (``positions_mm``),
        calibrated, and nominal registered on the data. ``nominal_mm``: the nominal arm's tool
        point of each row, when the caller has computed them (as :meth:`register`); an
        instrument whose record shows other points need not use them."""
        return tool_point_positions(result, data, nominal_mm)

    def reading_errors(self, residual: Array, seen: NDArray[np.bool_],
                       unit: str) -> tuple[dict[str, float], int]:
        """RMS and max of each seen reading's error, keys ``rms_<unit>``, ``max_<unit>`` (each
        reading of ``reading_size`` rows: its distance), and the number of readings."""
        n = len(residual)
        size = self.reading_size
        per_reading = np.linalg.norm(residual.reshape(n, -1, size), axis=2)
        observed = seen.reshape(n, -1, size).all(axis=2)
        return rms_max(per_reading[observed], unit), int(observed.sum())

    def stated_weights(self) -> Array | None:
        """(rows,) weights of its rows by their stated noise, for the design of planning and
        accuracy; None (by default) for unit weights, whose noise the fit estimates."""
        return None

    @classmethod
    def for_data(cls, em: ErrorModel, data: MeasurementSet, **options: Any) -> MeasurementModel:
        """The model for ``data`` (its number of targets, its planes...), by default ``cls(**options)``."""
        return cls(**options)

    def design_instrument_jacobian(self, em: ErrorModel, q_rad: Array) -> Array:
        """(N, rows, n_inst) Jacobian of the instrument parameters at nominal values, for rank
        tests (none by default)."""
        return np.zeros((len(q_rad), self.rows, 0))

    @abstractmethod
    def observations(self, data: MeasurementSet) -> Array:
        """The measured values (N, rows); NaN where not seen."""

    @abstractmethod
    def register(self, em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Registration:
        """The instrument <- base transform, from the nominal model and the data; ``nominal_mm``:
        the nominal arm's tool point of each row of ``data``, (N, 3) mm, when the caller has
        computed them (None: it has not). An instrument that registers on those points uses
        them (:class:`ToolPointRegistration`); the others need not."""

    def initial_instrument(self, em: ErrorModel, data: MeasurementSet, registration: Registration) -> Array:
        """Starting values of the instrument parameters (zeros by default)."""
        return np.zeros(len(self.instrument_layout))

    @abstractmethod
    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: ArrayLike | None = None) -> Linearization:
        """Residuals and Jacobians at errors ``x`` and instrument parameters ``instrument``.

        ``columns`` (indices of generalized errors) restricts ``arm_jacobian`` to those
        columns, in that order (all 6(n+1) by default).
        """

    @abstractmethod
    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: ArrayLike | None = None) -> Array:
        """(N, rows, p) Jacobian of the generalized errors (or ``columns`` of them) at zero
        errors and nominal instrument parameters, for rank tests: no data needed."""

    def position_sigma_mm(self, noise_scale: float) -> float:
        """The position noise in mm that a fitted noise scale stands for (unit weights: itself)."""
        return noise_scale

    def whitening(self, data: MeasurementSet) -> Array | None:
        """Per-pose (N, rows, rows) noise whitening, or None for unit weights."""
        return None

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        """Redundancies this measurement adds to the chain's own (none by default)."""
        return []

    def mask(self, data: MeasurementSet) -> NDArray[np.bool_]:
        """(N, rows): True where an entry was observed."""
        return np.isfinite(self.observations(data))


def nominal_tool_points(em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Array:
    """The nominal arm's tool point of each row of ``data``, (N, 3) mm: ``nominal_mm`` when the
    caller has computed them, else computed."""
    return em.positions_mm(np.zeros(em.n_parameters), data.q_rad) if nominal_mm is None else nominal_mm


def tool_point_positions(result: Fit, data: MeasurementSet, nominal_mm: Array | None) -> RecordPositions:
    """The tool point of each row, measured (``positions_mm``), calibrated, and nominal
    (``nominal_mm``, or computed: :func:`nominal_tool_points`) registered on the data."""
    nominal = nominal_tool_points(result.error_model, data, nominal_mm)
    registered = register_points(nominal, data.positions_mm).apply(nominal)
    return RecordPositions(data.positions_mm, result.predict_mm(data.q_rad), registered)


class ToolPointRegistration:
    """For an instrument that measures the tool point (a point's, a pose's): the registration
    on the nominal arm's tool points, using those points when the caller has computed them
    (the calibration computes them once, for its data checks)."""

    def register(self, em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Registration:
        return register_points(nominal_tool_points(em, data, nominal_mm), data.positions_mm)
