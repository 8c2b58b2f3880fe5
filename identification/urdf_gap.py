"""How far calibrated.urdf alone is from the complete model, on the calibration's own poses.

A URDF (and a DH table exported from it) carries geometric errors only. For a model with
joint terms (gravity compliance, transmission harmonics, a generalized compliance),
``calibrate`` writes into calibrated.urdf the best geometric fit of the same rows, and the
complete model into model.json. The gap is the distance between the two tool positions
(instrument frame, mm) at the joints of the poses the fit kept::

    gap = urdf_gap(record)          # None for a geometric model: the URDF is all of it
    gap.rms_mm, gap.max_mm          # over gap.n_poses poses
    urdf_gap_warning(gap)           # a sentence when the gap is beyond the noise, else None

The noise it is judged against is the fit's sigma per coordinate (mm); for a camera, whose
sigma is in pixels, the complete model's RMS position uncertainty at the same poses (mm).
Poses are at the model's own payload (poses.csv holds no payload column).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .kinematic_errors import ErrorModel
from .metrics import rms

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["UrdfGap", "urdf_gap", "urdf_gap_warning"]


@dataclass(frozen=True)
class UrdfGap:
    """calibrated.urdf against the complete model at the calibration's kept poses."""

    model: str
    """The complete model's name (model.json)."""
    rms_mm: float
    max_mm: float
    n_poses: int
    noise_mm: float
    """What the gap is judged against (module docstring)."""
    noise_name: str
    """What ``noise_mm`` is, in words."""

    @property
    def beyond_noise(self) -> bool:
        return self.rms_mm > self.noise_mm

    def describe(self) -> str:
        """One line: the gap, on which poses, against which noise."""
        return (f"calibrated.urdf alone (geometric errors only) is RMS {self.rms_mm:.4f} mm, max "
                f"{self.max_mm:.4f} mm from the complete {self.model} model (model.json) on the "
                f"{self.n_poses} poses of the fit; {self.noise_name} {self.noise_mm:.4f} mm")


def urdf_gap(record: CalibrationRecord) -> UrdfGap | None:
    """The gap of a calibration record (module docstring); None when its model has no joint
    terms and no residual GP, or the record has no model.json (calibrated.urdf is then the
    complete model)."""
    from .calibrated_model import record_model

    model = record_model(record)
    if model is None or not model.beyond_geometry:
        return None
    q_rad = record.poses.q_rad[~np.asarray(record.poses.outlier, bool)]
    urdf = ErrorModel(record.calibrated_robot())
    distance_mm = np.linalg.norm(urdf.positions_mm(np.zeros(urdf.n_parameters), q_rad)
                                 - model.positions_mm(q_rad), axis=1)
    if model.sigma_mm is not None:
        noise_mm, noise_name = model.sigma_mm, "the fit's noise (sigma per coordinate)"
    else:
        noise_mm = rms(model.position_std_mm(q_rad))
        noise_name = "the complete model's RMS position uncertainty"
    return UrdfGap(model.name, rms(distance_mm), float(distance_mm.max()), len(q_rad), float(noise_mm),
                   noise_name)


def urdf_gap_warning(gap: UrdfGap | None) -> str | None:
    """The warning for a gap beyond the noise: calibrated.urdf (and a DH table exported from
    it) is then less accurate than the calibration; None otherwise."""
    if gap is None or not gap.beyond_noise:
        return None
    return (f"{gap.describe()}: more than the noise, so calibrated.urdf and a DH table exported from it "
            f"are less accurate than the calibration; for the complete model's accuracy use "
            f"ta40-calib predict (or compensate), which read model.json")
