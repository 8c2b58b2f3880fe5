"""A camera's intrinsics estimated with the arm, as model.json keeps them for the pixels' accuracy.

A board calibration without ``--camera`` (:mod:`identification.instruments.board_intrinsics`)
fits fx, fy, cx, cy and the chosen plumb_bob terms with the arm. A pixel predicted through them
is off by J_a delta_a + J_i delta_i: J_a d pixel / d (identified parameters, the board points'
offsets), J_i d pixel / d intrinsics (OpenCV's analytic Jacobian,
:func:`identification.instruments.board_intrinsics.intrinsics_jacobian`), and (delta_a, delta_i)
of the fit's joint covariance. The two are strongly correlated (fx with the camera's distance,
cx, cy with its rotation): the covariance of delta_a alone, taken through J_a, overstates the
pixels' error 30- to 60-fold on simulated cells (docs/instruments.md), so the pixel accuracy
(``accuracy --camera``, ``predict --camera``) uses the joint one.

model.json (``targets.intrinsics``, for such a calibration only)::

    names        ["fx", "fy", "cx", "cy", "k1", ...]: the intrinsics estimated, in px and 1
    values       their estimates
    cross        (p + 3k) x m: their covariance with targets.covariance's rows
    covariance   m x m: their own covariance

A position in mm does not depend on the intrinsics: ``targets.covariance`` (the marginal of the
fit's covariance) is already the whole of a position's uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .instruments.camera import CameraIntrinsics

__all__ = ["EstimatedIntrinsics", "read_estimated_intrinsics"]

Array = NDArray[np.float64]


def _numbers(rows: Any) -> list[Any]:
    """A matrix as JSON: null where not finite (a parameter not determined)."""
    return [[float(c) if np.isfinite(c) else None for c in row] for row in np.atleast_2d(rows)]


@dataclass(frozen=True, eq=False)
class EstimatedIntrinsics:
    """The intrinsics a calibration estimated and their covariance (module docstring)."""

    names: tuple[str, ...]
    values: Array
    cross: Array
    """(p + 3k, m): their covariance with the identified parameters and the targets' offsets."""
    covariance: Array
    """(m, m)."""

    def to_json(self) -> dict[str, Any]:
        return {"names": list(self.names), "values": [float(v) for v in self.values],
                "cross": _numbers(self.cross), "covariance": _numbers(self.covariance)}

    def joint(self, target_covariance: Array) -> Array:
        """The covariance of (identified parameters, offsets, intrinsics)."""
        return np.block([[target_covariance, self.cross], [self.cross.T, self.covariance]])

    def camera_mismatch(self, camera: CameraIntrinsics) -> str | None:
        """What ``camera`` has that the estimates have not (None: the estimated camera, to within
        a hundredth of each estimate's std, as its camera_info.yaml writes it). The covariance
        belongs to these estimates: pixels through another camera would be stated with it."""
        from .instruments.board_intrinsics import DISTORTION_TERMS, FOCAL_TERMS

        k = camera.matrix
        given = dict(zip(FOCAL_TERMS, (k[0, 0], k[1, 1], k[0, 2], k[1, 2])))
        given.update(dict.fromkeys(DISTORTION_TERMS, 0.0))  # plumb_bob's terms not given: 0
        given.update(zip(DISTORTION_TERMS, np.ravel(camera.distortion)))
        estimated = dict(zip(self.names, self.values))
        std = dict(zip(self.names, np.sqrt(np.abs(np.diag(self.covariance)))))
        for name in FOCAL_TERMS + DISTORTION_TERMS:
            value = estimated.get(name, 0.0)  # a term not estimated is held at 0
            tolerance = max(0.01 * std.get(name, 0.0), 1e-9 * abs(value), 1e-12)
            if not abs(float(given[name]) - value) <= tolerance:
                return f"its {name} is {float(given[name]):.6g}, the calibration's {value:.6g}"
        return None

    def pixel_jacobian(self, points_camera_mm: Array, camera: CameraIntrinsics) -> Array:
        """(N, 2, m) d pixel / d the estimated intrinsics at points (N, 3) in the camera frame."""
        from .instruments.board_intrinsics import DISTORTION_TERMS, FOCAL_TERMS, intrinsics_jacobian

        order = FOCAL_TERMS + DISTORTION_TERMS
        return intrinsics_jacobian(points_camera_mm, camera)[:, :, [order.index(n) for n in self.names]]


def read_estimated_intrinsics(content: Any, target_covariance: Array,
                              path: Path) -> EstimatedIntrinsics | None:
    """model.json's ``targets.intrinsics`` beside its ``targets.covariance``, or None: each
    name an OpenCV term once, fx and fy positive, each covariance and the joint one symmetric
    positive semi-definite (a hand edit is refused naming the key)."""
    from .calibrated_model import ModelFileError
    from .instruments.board_intrinsics import DISTORTION_TERMS, FOCAL_TERMS
    from .integrity import check_covariance, json_matrix

    if content is None:
        return None
    size = len(target_covariance)
    try:
        if not isinstance(content["names"], list):
            raise TypeError("names is not a list")
        names = tuple(str(n) for n in content["names"])
        values = np.array(content["values"], float)
        if values.shape != (len(names),):
            raise ValueError(f"{values.shape} values")
        cross, covariance = json_matrix(content["cross"], (size, len(names))), json_matrix(
            content["covariance"], (len(names), len(names)))
    except (TypeError, KeyError, ValueError) as err:
        raise ModelFileError(path, f"must be {{names, values, cross ({size} x m), covariance (m x m)}} or "
                             "absent", "targets.intrinsics") from err
    known = FOCAL_TERMS + DISTORTION_TERMS
    if not set(names) <= set(known) or len(set(names)) < len(names):
        raise ModelFileError(path, f"must name each estimated intrinsic once, of {', '.join(known)}",
                             "targets.intrinsics.names")
    if not np.all(np.isfinite(values)):
        raise ModelFileError(path, "holds a value that is not finite", "targets.intrinsics")
    if any(values[names.index(f)] <= 0 for f in ("fx", "fy") if f in names):
        raise ModelFileError(path, "gives a focal length (fx, fy) that is not positive",
                             "targets.intrinsics.values")
    check_covariance(covariance, path, "targets.intrinsics.covariance")
    intrinsics = EstimatedIntrinsics(names, values, cross, covariance)
    check_covariance(intrinsics.joint(target_covariance), path,
                     "targets.intrinsics.cross (with targets.covariance and targets.intrinsics.covariance)")
    return intrinsics
