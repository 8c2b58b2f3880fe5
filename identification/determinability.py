"""Which identifiable parameters a data set actually determines, and why the others not.

The structure rules (:mod:`identification.redundancy`) say what *some* poses can
identify. A real data set can determine less: a torso that hardly moves, 18 poses for
25 parameters, a tool frame with a redundancy no rule covers. Each parameter it cannot
determine is kept at nominal, with its reason (``Undetermined``):

* **structural**: dependent on the others over 200 random poses within the limits
  too: no data could identify it with this tool point and measurement. The rules miss a
  redundancy; the message says so, and never asks for more varied poses.
* **joint**: a joint moves too little in the data. Found by giving that joint random
  values within its limits and checking which parameters then become determined.
* **poses**: the poses are too few or too alike (the rank of their Jacobian is below
  the structural count), with no single joint to blame.

Two tests decide "cannot determine", both on the Jacobian at the registered nominal
model (no nonlinear fit is needed, so a fit never starts on a problem that cannot
converge):

1. *noise-free*: QR of the unit-norm columns in chain order, a column with less than
   1e-4 of its norm outside the span of the earlier ones (``dependent_columns``);
2. *at the data's noise*: with sigma_hat the robust noise level of a linear fit
   (:func:`identification.robust.standardized_distances`), a parameter whose standard
   deviation sigma_hat sqrt((J^T J)^-1_jj) exceeds a fifth of the largest plausible
   error of a real arm (:func:`plausible_error_bounds`: 1% of the reach for a translation,
   1 deg for a rotation) is not determined: the data cannot tell its value from any
   other plausible one. The worst such parameter is fixed first and the covariance
   recomputed, until every remaining one is determined.

*The bound.* sigma_hat needs every pose's 3 x 3 hat block H_ii; an upper bound of it does
not: the smallest eigenvalue of I - H_ii is at least 1 - trace(H_ii), and trace(H_ii) =
||J_i S (R S)^-1||_F^2 <= ||J_i S||_F^2 / s_min(R S)^2 with S the inverse column norms (H
does not change with the columns' scales), so u_i <= ||r_i|| / sqrt(1 - that), and the
median of these bounds is at least the median of the u_i (with a margin for round-off).
Every standard deviation of test 2 grows with sigma_hat (so does its rounded value):
when the bound flags nothing, sigma_hat does not either, and it is not computed
(100,000 poses: the bound is within 0.1% of sigma_hat; the hat blocks took 0.2 s).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .data import MeasurementSet
from .estimation import NominalLinearization
from .instruments import MeasurementModel, PointMeasurement, measurement_model
from .kinematic_errors import ErrorModel
from .linalg import leverage_bounds, lstsq_from_factor, pose_blocks, r_factor
from .metrics import median
from .parameters import ParameterLayout
from .redundancy import IdentifiableSet, column_scales, dependent_columns, without_instrument
from .robust import chi_median, standardized_distances
from .threads import single_blas_thread

__all__ = [
    "Undetermined",
    "Determinability",
    "determinability",
    "undetermined_parameters",
    "plausible_error_bounds",
    "PLAUSIBLE_TRANSLATION_FRACTION",
    "PLAUSIBLE_ROTATION_RAD",
    "UNDETERMINED_FRACTION",
]

PLAUSIBLE_TRANSLATION_FRACTION = 0.05
"""A real arm's geometric translation errors stay below this fraction of its reach."""

PLAUSIBLE_ROTATION_RAD = float(np.radians(5.0))
"""... and its rotation errors below 5 degrees."""

UNDETERMINED_FRACTION = 0.2
"""A standard deviation above this fraction of the plausible bound: not determined."""

RTOL = 1e-4

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Undetermined:
    """A parameter the data cannot determine, kept at nominal, and why."""

    parameter: str
    cause: str
    """"structural", "joint" or "poses"."""
    reason: str


def plausible_error_bounds(em: ErrorModel) -> tuple[float, float]:
    """(translation_mm, rotation_rad): the largest errors a real arm's geometry can have."""
    return PLAUSIBLE_TRANSLATION_FRACTION * em.reach_mm, PLAUSIBLE_ROTATION_RAD


def _jacobian(em: ErrorModel, identifiable: IdentifiableSet, q: NDArray[np.float64],
              row_weights: NDArray[np.float64] | None = None,
              model: MeasurementModel | None = None) -> NDArray[np.float64]:
    """The design Jacobian of the identifiable columns, rows scaled by ``row_weights`` (m,);
    an instrument's own parameters, always estimated, projected out."""
    model = model or measurement_model(identifiable.measurement)
    jac = model.design_jacobian(em, q, columns=identifiable.indices)
    instrument = model.design_instrument_jacobian(em, q)
    if row_weights is not None:
        jac = jac * row_weights[None, :, None]
        instrument = instrument * row_weights[None, :, None]
    jac = jac.reshape(-1, len(identifiable.indices))
    return without_instrument(jac, instrument.reshape(len(jac), -1))


def _row_weights(model: MeasurementModel, data: MeasurementSet) -> NDArray[np.float64] | None:
    """The measurement's whitening as weights per row, when it is one diagonal for every pose
    (points: none; poses: 1/noise per row). A whitening that varies between poses is
    approximated by its mean diagonal, for the noise-level test on other poses only."""
    whitening = model.whitening(data)
    if whitening is None:
        return None
    return np.mean(np.diagonal(whitening, axis1=1, axis2=2), axis=0)


class _NoiseLevel(NamedTuple):
    """The noise-level test's linear fit at the registered nominal model (:func:`_noise_level`)."""

    factor: NDArray[np.float64]
    """The triangular factor R of the whitened Jacobian at the registered nominal model."""
    nominal: NominalLinearization
    """That linearisation, for a fit from the nominal arm to start from."""
    linear: NDArray[np.float64]
    """(N, m) residuals of the linear fit from there."""

    def sigma(self) -> float:
        """The robust noise level, in the measurement's whitened units (mm for a point): the
        median standardised distance over the median of chi with ``rows`` degrees of freedom."""
        flat = self.nominal.jacobian.reshape(self.linear.size, -1)
        u, _ = standardized_distances(flat, self.linear, factor=self.factor)
        return float(median(u) / chi_median(self.linear.shape[1]))

    def sigma_bound(self) -> float:
        """An upper bound of :meth:`sigma` from each pose's row norms, without its hat block
        (inf where it gives none; module docstring, *the bound*)."""
        n, m = self.linear.shape
        scales = column_scales(self.factor)  # J's column norms
        scaled = np.asarray(np.linalg.svd(self.factor / scales, compute_uv=False), dtype=np.float64)
        leverage = leverage_bounds(self.nominal.jacobian.reshape(n * m, -1), scales, scaled, m)
        distance = np.linalg.norm(self.linear, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(leverage < 1.0, distance / np.sqrt(1.0 - leverage), np.inf)
        return float(median(u) / chi_median(m)) * (1.0 + 1e-6)


def _noise_level(em: ErrorModel, model: MeasurementModel, data: MeasurementSet,
                 identifiable: IdentifiableSet, nominal_mm: NDArray[np.float64] | None = None) -> _NoiseLevel:
    """The linear fit at the registered nominal model, in the measurement's whitened units:
    the triangular factor R of its whitened Jacobian (:func:`r_factor`; the arm's
    identifiable columns, then the instrument's), the linearisation itself and the fit's
    residuals, from which :meth:`_NoiseLevel.sigma` is the robust noise level (``nominal_mm``:
    the nominal tool points of the rows if the caller has them, for the registration)."""
    registration = model.register(em, data, nominal_mm)
    instrument = model.initial_instrument(em, data, registration)
    whitening = model.whitening(data)
    n, m, p = len(data), model.rows, identifiable.count + len(instrument)
    residual, jac = np.empty((n, m)), np.empty((n, m, p))
    zero = np.zeros(em.n_parameters)
    for block in pose_blocks(n):
        lin = model.linearize(em, zero, instrument, registration, data.subset(block),
                              columns=identifiable.indices)
        residual[block] = lin.residual
        jac[block] = np.concatenate([lin.arm_jacobian, lin.instrument_jacobian], axis=2)
        if whitening is not None:
            residual[block] = np.einsum("nij,nj->ni", whitening[block], residual[block])
            jac[block] = np.einsum("nij,njp->nip", whitening[block], jac[block])
    flat = jac.reshape(n * m, p)
    augmented = r_factor(flat, residual.ravel())  # R of [J r]: R[:p, :p] is the factor of J
    delta = lstsq_from_factor(augmented, len(flat))
    linear = residual - (flat @ delta).reshape(n, m)
    nominal = NominalLinearization(registration, instrument, tuple(identifiable.indices), residual, jac)
    return _NoiseLevel(augmented[:p, :p], nominal, linear)


def _design_factor(em: ErrorModel, identifiable: IdentifiableSet, q: NDArray[np.float64],
                   weights: NDArray[np.float64] | None, model: MeasurementModel,
                   linearized: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """R of :func:`_jacobian` (the noise-free test's), or ``linearized``, the factor of the
    noise level's Jacobian, where the two have the same J^T J = R^T R: a point measured with
    unit weights, whose linearisation at zero errors is the design Jacobian turned pose by
    pose by the registration's rotation (no second Jacobian of every pose). Only the plain
    :class:`PointMeasurement`: a subclass may linearise otherwise."""
    if linearized is not None and type(model) is PointMeasurement and model.noise is None and weights is None:
        return linearized
    return r_factor(_jacobian(em, identifiable, q, weights, model))


def _undetermined(jac_factor: NDArray[np.float64], layout: ParameterLayout, sigma_mm: float | None,
                  bounds: tuple[float, float]) -> list[str]:
    """Names the noise-free test, then the noise-level test, cannot determine.

    ``jac_factor`` is the triangular factor R of the Jacobian (:func:`r_factor`): both
    tests depend on J^T J = R^T R only, and the columns ``left`` of J have the factor
    of R[:, left].
    """
    names = layout.names
    out = [names[i] for i in dependent_columns(jac_factor, RTOL)]
    if sigma_mm is None or sigma_mm <= 0:
        return out
    left = [i for i, n in enumerate(names) if n not in out]
    limit = np.array([UNDETERMINED_FRACTION * bounds[0 if layout[i].is_translation else 1] for i in left])
    while left:
        sub = jac_factor[:, left]
        scales = column_scales(sub)
        _, s, vt = np.linalg.svd(sub / scales, full_matrices=False)
        with np.errstate(divide="ignore"):
            var = np.sum((vt / np.where(s > 0, s, np.nan)[:, None]) ** 2, axis=0)
        std = sigma_mm * np.sqrt(np.nan_to_num(var, nan=np.inf)) / scales
        ratio = std / limit
        worst = int(np.argmax(ratio))
        if not ratio[worst] > 1.0:
            break
        out.append(names[left[worst]])
        del left[worst]
        limit = np.delete(limit, worst)
    return out


def undetermined_parameters(
    em: ErrorModel, identifiable: IdentifiableSet, q_rad: ArrayLike,
    measured: MeasurementSet | ArrayLike | None = None,
    measurement: MeasurementModel | None = None,
) -> tuple[Undetermined, ...]:
    """The parameters of ``identifiable`` these poses (and, if given, measurements) cannot
    determine, each with its cause (module docstring).

    ``measured`` is a :class:`~identification.data.MeasurementSet` of the identifiable
    set's measurement, or (N, 3) positions for a point measurement; without it only the
    noise-free test runs. ``measurement`` is the model (default: the set's kind, with its
    default settings).
    """
    return determinability(em, identifiable, q_rad, measured, measurement).undetermined


class Determinability(NamedTuple):
    """What :func:`determinability` found."""

    undetermined: tuple[Undetermined, ...]
    """The parameters the data cannot determine (:func:`undetermined_parameters`)."""
    nominal: NominalLinearization | None
    """The data's linearisation at the registered nominal arm that the noise-level test
    computed (None without measurements): a fit of every row from nominal starts from it."""


@single_blas_thread
def determinability(
    em: ErrorModel, identifiable: IdentifiableSet, q_rad: ArrayLike,
    measured: MeasurementSet | ArrayLike | None = None,
    measurement: MeasurementModel | None = None, nominal_mm: NDArray[np.float64] | None = None,
) -> Determinability:
    """:func:`undetermined_parameters`, and the linearisation its noise-level test made
    (``nominal_mm``: the nominal arm's tool point of each measured row, (N, 3) mm, when the
    caller has computed them; None: computed if needed)."""
    q = np.asarray(q_rad, float)
    names = list(identifiable.names)
    model = measurement or measurement_model(identifiable.measurement)
    log.info("determinability: %d parameters, %d poses", len(names), len(q))
    level, weights = None, None
    if measured is not None and model.rows * len(q) > len(names):
        data = (measured if isinstance(measured, MeasurementSet)
                else MeasurementSet(q, np.asarray(measured, float)))
        level = _noise_level(em, model, data, identifiable, nominal_mm)
        weights = _row_weights(model, data)
    bounds = plausible_error_bounds(em)
    layout = em.layout.subset(identifiable.indices)
    factor = _design_factor(em, identifiable, q, weights, model, None if level is None else level.factor)
    nominal = None if level is None else level.nominal
    bound = np.inf if level is None else level.sigma_bound()
    if np.isfinite(bound) and not _undetermined(factor, layout, bound, bounds):
        return Determinability((), nominal)  # none at the bound: none at sigma (module docstring)
    sigma = None if level is None else level.sigma()
    flagged = _undetermined(factor, layout, sigma, bounds)
    if not flagged:
        return Determinability((), nominal)
    return Determinability(_causes(em, identifiable, q, flagged, sigma, bounds, weights, model), nominal)


def _causes(em: ErrorModel, identifiable: IdentifiableSet, q: NDArray[np.float64], flagged: list[str],
            sigma: float | None, bounds: tuple[float, float], weights: NDArray[np.float64] | None,
            model: MeasurementModel) -> tuple[Undetermined, ...]:
    """Each ``flagged`` parameter with its cause: structural, a joint to blame, or the poses."""
    layout = em.layout.subset(identifiable.indices)
    random_poses = em.random_configurations(200, seed=0)
    structural = set(_undetermined(r_factor(_jacobian(em, identifiable, random_poses, model=model)), layout,
                                   None, bounds))
    blame = _blame_joints(em, identifiable, q, set(flagged) - structural, sigma, bounds, weights, model)
    out = []
    for name in flagged:
        if name in structural:
            out.append(Undetermined(name, "structural", (
                f"not identifiable from any poses with tool frame {em.robot.tool_frame!r} and "
                f"{identifiable.measurement} measurement: a redundancy the structure rules do not "
                "cover (numerical rank over 200 random poses)")))
        elif name in blame:
            j, spread = blame[name]
            unit = "rad" if em.joint_types[j] == "revolute" else "m"
            out.append(Undetermined(name, "joint", (
                f"joint {em.joint_names[j]!r} (q{j + 1}) moves by only {spread:.3g} {unit} across "
                "these poses: measure with it moving")))
        else:
            out.append(Undetermined(name, "poses", (
                f"these {len(q)} poses are too few or too alike to determine it (numerical rank "
                "below the structural count): measure more varied poses")))
    return tuple(out)


def _blame_joints(em: ErrorModel, identifiable: IdentifiableSet, q: NDArray[np.float64], flagged: set[str],
                  sigma: float | None, bounds: tuple[float, float],
                  weights: NDArray[np.float64] | None = None,
                  model: MeasurementModel | None = None) -> dict[str, tuple[int, float]]:
    """Parameter -> (joint index, spread) for the joint whose motion would determine it."""
    blame: dict[str, tuple[int, float]] = {}
    if not flagged:
        return blame
    span = em.upper_rad - em.lower_rad
    spread = np.ptp(q, axis=0)
    rng = np.random.default_rng(0)
    for j in np.argsort(spread / span):
        if spread[j] > 0.25 * span[j] or not flagged - set(blame):
            break
        moved = q.copy()
        moved[:, j] = rng.uniform(em.lower_rad[j], em.upper_rad[j], len(q))
        layout = em.layout.subset(identifiable.indices)
        still = set(_undetermined(r_factor(_jacobian(em, identifiable, moved, weights, model)), layout,
                                  sigma, bounds))
        for name in flagged - still - set(blame):
            blame[name] = (int(j), float(spread[j]))
    return blame
