"""The on-axis rule checked against the data: do they see the tilts it removed?

Rule 4 of :mod:`identification.redundancy` removes the tilts of the last joint's frame
(``rot_x``, ``rot_y``; and down the chain while the point stays on the axes) when the
nominal tool point is within ``axis_tolerance_mm`` of that joint's axis: a tilt then
moves the point like a sideways translation. That holds at the nominal arm. A real arm's
tool point is off the axis by its own errors, by millimetres on a large or worn arm, and
tilt x offset is then an error no kept parameter holds: on a simulated TA-40 5 mm / 1 deg
from nominal, with 100 poses at 0.02 mm noise, the held-out error is 0.15 mm with the rule
against 0.01 mm with a target off the axis (no rule).

The test (a score, or Lagrange multiplier, test of the removed tilts T at the fit
without them; Rao 1948): with r the whitened residuals and J the whitened Jacobian of
the fit, and J_T the tilts' columns there with J's span projected out,

    S = r^T P r / s^2,   P = J_T (J_T^T J_T)^+ J_T^T,   s^2 = r^T r / (m - p),

is chi-square with k = rank(J_T) degrees of freedom when the tilts are not seen (no more
than noise is in their directions). Above ``SIGNIFICANCE`` (p below 1e-3) the data see
them: they are restored and estimated with the rest. Nothing is restored when the fitted
point is on the axis (J_T is then zero: the rule is exact) or the data do not reach
significance (the tilts are then as good as zero, whatever the offset). The test needs
one fit, on at most ``identification.folds.CV_MAX_POSES`` poses.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .data import MeasurementSet
from .estimation import CalibrationResult, Start, fit_data
from .instruments import MeasurementModel
from .kinematic_errors import ErrorModel
from .redundancy import IdentifiableSet, analytical_elimination
from .robust import chi_sf

__all__ = ["TiltTest", "SIGNIFICANCE", "axis_rule_parameters", "tilt_test"]

log = logging.getLogger(__name__)

SIGNIFICANCE = 1e-3
"""The tilts are restored when the chance of a score this large without them is below this."""

PROJECTED_RTOL = 1e-9
"""A tilt column with less than this of its norm outside the fit's span is on the axis."""


@dataclass(frozen=True)
class TiltTest:
    """The score test of the tilts the on-axis rule removed (module docstring)."""

    parameters: tuple[str, ...]
    """The tilts the on-axis rule removed (tested)."""
    score: float
    """S (module docstring)."""
    dof: int
    p_value: float
    off_axis_mm: float
    """Distance of the fitted tool point from the last joint's fitted axis."""

    @property
    def restore(self) -> bool:
        return self.dof > 0 and self.p_value < SIGNIFICANCE


def axis_rule_parameters(em: ErrorModel, measurement: MeasurementModel, axis_tolerance_mm: float,
                         identifiable: IdentifiableSet) -> tuple[str, ...]:
    """The parameters the on-axis rule removes from ``identifiable``'s structure: those a
    point on no axis would keep (the rules with no point counting as on an axis)."""
    on_no_axis = analytical_elimination(em, measurement, axis_tolerance_mm=-math.inf)
    with_rule = set(analytical_elimination(em, measurement, axis_tolerance_mm).names)
    return tuple(name for name in on_no_axis.names
                 if name not in with_rule and name not in identifiable.names)


def tilt_test(em: ErrorModel, data: MeasurementSet, measurement: MeasurementModel,
              identifiable: IdentifiableSet, tilts: tuple[str, ...],
              start: CalibrationResult | Start | None = None,
              fitted: tuple[CalibrationResult, NDArray[np.float64]] | None = None) -> TiltTest:
    """The score test of ``tilts`` on ``data`` (module docstring), at ``fitted`` (the fit of
    ``data`` with ``identifiable`` from ``start`` and its whitened Jacobian) if the caller has
    made it, else at that fit made here."""
    fit, jac = fitted or fit_data(em, data, measurement, identifiable, start=start)
    columns = np.array([em.layout.index(name) for name in tilts], dtype=int)
    lin = measurement.linearize(em, fit.x, fit.instrument, fit.registration, data, columns=columns)
    whitening = measurement.whitening(data)
    residual, tilt_jac = lin.residual, lin.arm_jacobian
    if whitening is not None:
        residual = np.einsum("nij,nj->ni", whitening, residual)
        tilt_jac = np.einsum("nij,njp->nip", whitening, tilt_jac)
    r, jt = residual.reshape(-1), tilt_jac.reshape(-1, len(columns))
    q, _ = np.linalg.qr(jac)
    projected = jt - q @ (q.T @ jt)
    off_axis = _off_axis_mm(em, fit)
    norms = np.linalg.norm(projected, axis=0)
    if not np.any(norms > PROJECTED_RTOL * np.maximum(np.linalg.norm(jt, axis=0), 1e-300)):
        return TiltTest(tilts, 0.0, 0, 1.0, off_axis)
    u, s, _ = np.linalg.svd(projected, full_matrices=False)
    kept = s > 1e-8 * s[0]
    dof_fit = int(fit.observed.sum()) if fit.observed is not None else r.size
    s2 = float(r @ r) / max(dof_fit - jac.shape[1], 1)
    along = u[:, kept].T @ r
    score = float(along @ along) / s2
    k = int(kept.sum())
    p_value = chi_sf(math.sqrt(score), k)
    log.info("on-axis rule: score %.3g for %s (%d dof, p %.2g), fitted point %.3g mm off the axis",
             score, ", ".join(tilts), k, p_value, off_axis)
    return TiltTest(tilts, score, k, p_value, off_axis)


def _off_axis_mm(em: ErrorModel, fit: CalibrationResult) -> float:
    """Distance of the fitted tool point from the last joint's fitted axis (q = 0)."""
    frames = em.error_frames(fit.x, np.zeros((1, em.n_joints)))[0]
    axis, tool = frames[em.n_joints - 1], frames[em.n_joints]
    local: NDArray[np.float64] = axis[:3, :3].T @ (tool[:3, 3] - axis[:3, 3])
    return float(np.hypot(local[0], local[1]))
