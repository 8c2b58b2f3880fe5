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

The estimator (:mod:`identification.estimation`), the robust fit, the redundancy and
determinability analyses and the report reach an instrument through this contract only.
``docs/architecture.md`` has a worked example of adding one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..elimination import Elimination
from ..parameters import ParameterLayout
from ..registration import Registration

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..error_model import ErrorModel

__all__ = ["Linearization", "MeasurementModel", "masked_linearization"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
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

    @property
    def instrument_layout(self) -> ParameterLayout:
        """The instrument's own parameters (empty by default)."""
        return ParameterLayout(())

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
    def register(self, em: ErrorModel, data: MeasurementSet) -> Registration:
        """The instrument <- base transform, from the nominal model and the data."""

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
