"""The small values a calibration record is made of (:class:`~identification.record.CalibrationRecord`).

Each is one part of report.json (docs/report-json.md): the robot, the data, the
measurement, the outlier rejection, an estimate, the registration, residual statistics,
the observability, the error model and where the fit started. Lengths in mm, angles in rad,
wherever a name does not say otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..estimation import Registration
from ..metrics import rms
from ..workflow import Outlier

if TYPE_CHECKING:
    from collections.abc import Mapping

__all__ = [
    "SELECTION_RULE",
    "CandidateRecord",
    "DataRecord",
    "Estimate",
    "InitialRecord",
    "MeasurementRecord",
    "ModelRecord",
    "Observability",
    "OutlierRejection",
    "RegistrationRecord",
    "ResidualStatistics",
    "RobotRecord",
]


@dataclass(frozen=True)
class RobotRecord:
    """The nominal arm calibrated: its URDF, the measured frame and the chain's joints."""

    urdf: str
    """Where the nominal URDF came from (a path, or ``<urdf text>``)."""
    tool_frame: str
    """The measured frame."""
    joints: tuple[str, ...]
    """The chain's joints, root first: the CSV's joint columns."""


@dataclass(frozen=True)
class DataRecord:
    """The measurement file and its number of data rows."""

    file: str
    """The measurement file (or ``<memory>``, ``<simulated calibration>``)."""
    n_rows: int
    """Its data rows, outliers included."""


@dataclass(frozen=True)
class MeasurementRecord:
    """What the instrument measured, and the measurement model's settings."""

    kind: str
    """What a pose's observation is (:mod:`identification.instruments`): ``"point"``, ``"pose"``."""
    noise: Mapping[str, float] = field(default_factory=dict)
    """The measurement model's stated noise, by name with its unit (a pose's
    ``position_noise_mm``, ``rotation_noise_rad``; none for a point)."""
    reference: Mapping[str, Any] = field(default_factory=dict)
    """What the model was built on beyond its noise (planes: ``plane_ids``, ``normals``,
    ``distances_mm`` of the reference planes their parameters are relative to); empty else."""

    @property
    def distance_unit(self) -> str:
        """Unit of the outlier distances, ``sigma_hat_mm`` and ``threshold_mm``: "mm" for a
        point (unit weights), "sigma" (multiples of the stated noise) for a whitened one."""
        from ..instruments import MEASUREMENT_MODELS

        model = MEASUREMENT_MODELS.get(self.kind)  # stated noise: whitened (a tracker's, a pose's, px)
        return "sigma" if self.noise else (model.distance_unit if model else "mm")

    @property
    def position_only(self) -> bool:
        """Whether every residual row is a position (mm): a point, not a pose."""
        from ..instruments import MEASUREMENT_MODELS

        model = MEASUREMENT_MODELS.get(self.kind)
        return model is not None and len(model.position_rows) == model.rows


@dataclass(frozen=True)
class OutlierRejection:
    """The outlier test of the fit: its noise estimate, threshold and decision."""

    enabled: bool
    sigma_hat_mm: float | None
    """Robust noise estimate behind the threshold (None: rejection off)."""
    threshold_mm: float | None
    factor: float | None
    """threshold_mm / sigma_hat_mm."""
    rule: str
    decision: str
    """Why the candidates were left out, or kept."""
    candidates_kept: tuple[Outlier, ...]
    """Rows beyond the threshold that were kept."""


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: its value and standard deviation, in its unit."""

    name: str
    value: float
    std: float
    unit: str
    """"mm" (translations) or "rad" (rotations)."""


@dataclass(frozen=True)
class RegistrationRecord:
    """Instrument frame <- robot base: p_instrument = rotation @ p_base + translation_mm."""

    rotation: tuple[tuple[float, ...], ...]
    """3 rows of 3."""
    translation_mm: tuple[float, ...]

    def transform(self) -> Registration:
        """As the estimator's :class:`~identification.estimation.Registration` (mm)."""
        return Registration(np.array(self.rotation, float), np.array(self.translation_mm, float))

    def homogeneous_m(self) -> NDArray[np.float64]:
        """The placement of the robot's base in the instrument frame, 4x4, m."""
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = self.rotation, np.asarray(self.translation_mm) * 1e-3
        return matrix


@dataclass(frozen=True)
class ResidualStatistics:
    """Distance from a model to the measured point, over poses (mm)."""

    rms_mm: float
    max_mm: float

    @classmethod
    def of(cls, predicted_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]) -> ResidualStatistics:
        dist = np.linalg.norm(predicted_mm - measured_mm, axis=1)
        return cls(rms(dist), float(dist.max()))


@dataclass(frozen=True)
class Observability:
    """How well the fit's poses determine the parameters: the singular values and O1..O5."""

    singular_values: tuple[float, ...]
    """Of the column-scaled identification Jacobian of the fit, largest first (dimensionless)."""
    indices: Mapping[str, float]
    """O1..O5 (:mod:`identification.observability`)."""
    definitions: Mapping[str, str]


@dataclass(frozen=True)
class CandidateRecord:
    """One model's cross-validation (:class:`identification.terms.selection.Candidate`)."""

    name: str
    n_parameters: int
    cv_rms: float | None
    """None when skipped."""
    cv_se: float | None
    fold_rms: tuple[float, ...] = ()
    skipped: str = ""


@dataclass(frozen=True)
class InitialRecord:
    """Where the fit started (:attr:`identification.workflow.Calibration.initial`)."""

    kind: str = "nominal"
    """"nominal" (the nominal arm registered on the data) or "axes" (circle point analysis)."""
    circles: str = ""
    """The circle file (for "axes")."""
    joints: tuple[str, ...] = ()
    """q columns whose axis came from a circle."""
    without_circle: tuple[str, ...] = ()
    circle_rms_mm: float | None = None
    """RMS distance of the estimate to its circle points."""
    data_rms_mm: float | None = None
    """RMS distance of the start to the calibration's measured points..."""
    nominal_rms_mm: float | None = None
    """...and of the registered nominal arm (the start it replaced)."""

    def to_dict(self) -> dict[str, Any]:
        if self.kind == "nominal":
            return {"kind": "nominal"}
        return {"kind": self.kind, "circles": self.circles, "joints": list(self.joints),
                "without_circle": list(self.without_circle), "circle_rms_mm": self.circle_rms_mm,
                "data_rms_mm": self.data_rms_mm, "nominal_rms_mm": self.nominal_rms_mm}


@dataclass(frozen=True)
class ModelRecord:
    """The error model fitted, and how it was chosen."""

    name: str = "geometric"
    requested: str = "geometric"
    terms: tuple[Mapping[str, Any], ...] = ()
    """The joint terms, as model.json holds them (:func:`identification.terms.terms_to_json`)."""
    candidates: tuple[CandidateRecord, ...] = ()
    """Every candidate of ``auto``, smallest first; empty when the model was given."""
    folds: int | None = None
    seed: int | None = None
    reason: str = ""
    unit: str = "mm"
    """Of the candidates' CV values: mm, or px for a camera."""

    @property
    def rule(self) -> str:
        return SELECTION_RULE if self.candidates else ""


SELECTION_RULE = (
    "k-fold cross-validation on the calibration rows (seeded folds): the smallest model whose CV RMS "
    "no larger model beats by more than that larger model's standard error (std of its fold RMS / "
    "sqrt(k)); never one worse than geometric on CV"
)
