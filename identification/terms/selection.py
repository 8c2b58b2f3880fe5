"""Which model to fit: k-fold cross-validation on the calibration rows.

Each candidate (:data:`identification.terms.MODELS`, smallest first) is fitted on k-1
folds of the rows and predicts the k-th, k times (folds from a seeded permutation of
the rows, so the choice is the same on every run). Its CV error is the RMS distance of
the held-out predictions over all rows; its standard error the spread of the k fold
RMS values, std / sqrt(k).

The rule (the "one standard error" rule of Hastie, Tibshirani & Friedman, 2009, 7.10):
take the smallest model whose CV error no larger model beats by more than that larger
model's standard error. A larger model pays for its parameters only when it predicts
clearly better, which guards a small data set (18 poses) against a model that fits its
noise. The choice is never worse than the geometric model on CV: should the rule land
on such a model, geometric is taken. A candidate with more parameters than the training
folds' equations is skipped, with the reason.

The rows are those the robust fit keeps: ``calibrate_measurements`` leaves out the
blunders of a robust geometric fit first (:mod:`identification.robust`), so that they do
not choose the model (three 8 mm blunders in the real UR5's rows made every candidate's
CV 0.64 mm, and geometric the choice, against harmonic at 0.095 mm without them).

Each candidate is fitted once on all rows (plain least squares, warm-started from the
geometric fit; the final fit of the chosen model rejects outliers), with its own
redundancy analysis (:func:`identification.terms.nongeometric_elimination`); the folds
are Gauss-Newton steps on that fit's linearisation (:func:`cross_validate`).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, ParameterError

from ..folds import DEFAULT_FOLDS, DEFAULT_SEED, cv_folds
from .nongeometric import MODELS, NonGeometricModel, error_model_for, nongeometric_elimination

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

    from ..data import MeasurementSet
    from ..estimation import CalibrationResult, Start
    from ..instruments import MeasurementModel
    from ..kinematic_errors import ErrorModel
    from ..redundancy import IdentifiableSet
    from .compliance import Payload

__all__ = ["Candidate", "ModelSelection", "identifiable_for", "select_model", "cross_validate", "fold_steps",
           "first_unbeaten", "warm_start", "whitened_prediction"]  # the rows: identification.folds

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

WARM_DAMPING = 1e-10
"""The solver's first lambda from a warm start (:func:`warm_start`)."""
CANDIDATE_EVALUATIONS = 10
"""A candidate beyond geometric, warm-started next to its minimum, is fitted within this many
evaluations per parameter (+1), a tenth of the solver's default budget: one that has not
converged by then crawls along a direction its data hardly determine (on 29 camera images the
harmonic and full candidates ran 4,900 and 5,000 evaluations, 2 minutes each, and did not
converge) and is not a model to choose; it is reported as not converged and not cross-validated."""


@dataclass(frozen=True)
class Candidate:
    """One model's cross-validation."""

    name: str
    n_parameters: int
    """Identified parameters (after every elimination)."""
    cv_rms: float
    """RMS held-out distance per reading seen, in the selection's ``unit`` (NaN when skipped)."""
    cv_se: float
    """Standard error of ``cv_rms``: std of the fold RMS values / sqrt(k)."""
    fold_rms: tuple[float, ...] = ()
    skipped: str = ""
    """Why it was not cross-validated (empty when it was)."""


@dataclass(frozen=True)
class ModelSelection:
    """The candidates, in order of size, and the one chosen."""

    candidates: tuple[Candidate, ...]
    chosen: str
    folds: int
    seed: int
    reason: str
    results: Mapping[str, CalibrationResult] = field(default_factory=dict, repr=False, compare=False)
    """The fit of all rows of each cross-validated candidate (not part of the record)."""
    unit: str = "mm"
    """Of the CV values: a reading's unit, mm (a position, a reflector, a plane touch) or px."""
    left_out: tuple[int, ...] = ()
    """Rows (0-based, of the calibration data) not cross-validated: the blunders a robust
    geometric fit leaves out (:func:`identification.workflow.calibrate_measurements`)."""

    def candidate(self, name: str) -> Candidate:
        for c in self.candidates:
            if c.name == name:
                return c
        raise ParameterError(f"no candidate {name!r}; the candidates are "
                             f"{', '.join(c.name for c in self.candidates)}")


ABSORBED_BY_INSTRUMENT = ("joint term the instrument's own parameters take up at these poses (with the "
                          "geometric errors): numerical rank")
"""Why :func:`identifiable_for` eliminates a term the instrument's parameters absorb."""


def identifiable_for(em: ErrorModel, geometric: IdentifiableSet, data: MeasurementSet,
                     measurement: MeasurementModel, axis_tolerance_mm: float = 1.0) -> IdentifiableSet:
    """The geometric identifiable set ``geometric`` with ``em``'s joint terms added, less the
    terms that cannot move what is measured and those the data's poses cannot separate
    from the rest: the geometric errors, then an instrument's own parameters (the rank test,
    :func:`identification.terms.nongeometric_elimination`).
    Geometric errors come first in every layout, so their indices are the same in ``em``.

    A point on a joint's axis (within ``axis_tolerance_mm``, rule 4 of
    :mod:`identification.redundancy`) is not moved by that joint: its terms go, whatever
    round-off leaves of their columns (a lever of a micrometre would put a harmonic at
    hundreds of degrees)."""
    from ..redundancy import (
        Elimination,
        IdentifiableSet,
        error_frames_at_zero,
        tool_on_axes,
        without_instrument,
    )

    if not isinstance(em, NonGeometricModel):
        return geometric
    extra = [i for i in range(em.n_geometric, em.n_parameters)]
    eliminated = list(geometric.eliminated)
    if measurement.kind == "point":
        on_axis = {k for k, _, _ in tool_on_axes(em, error_frames_at_zero(em), axis_tolerance_mm)}
        for i in [i for i in extra if em.layout[i].joint_index in on_axis]:
            k = int(em.layout[i].joint_index or 0)  # in on_axis: not None
            eliminated.append(Elimination(em.names[i], (
                f"position-only measurement, point on joint {em.joint_names[k]!r}'s axis (within "
                f"{axis_tolerance_mm:g} mm): its motion does not move the point")))
            extra.remove(i)
    full = IdentifiableSet(geometric.names + tuple(em.names[i] for i in extra),
                           geometric.indices + tuple(extra), tuple(eliminated),
                           geometric.measurement, geometric.method)
    if not len(measurement.instrument_layout):
        return nongeometric_elimination(em, full, _design_factor(em, data, measurement.rows))
    # its rows are not the tool frame's: its own design Jacobian, and its parameters, always
    # estimated, take up what they can (the planes: a rigid motion of the arm, frame 0's errors
    # per fz among them); their columns at zero errors are the geometric model's
    design = measurement.design_jacobian(em, data.q_rad).reshape(-1, em.n_parameters)
    instrument = measurement.design_instrument_jacobian(em.geometric, data.q_rad).reshape(len(design), -1)
    separable = nongeometric_elimination(em, full, design)
    return nongeometric_elimination(em, separable, without_instrument(design, instrument),
                                    rule=ABSORBED_BY_INSTRUMENT)


def _design_factor(em: ErrorModel, data: MeasurementSet, rows: int) -> Array:
    """R (p x p) of the design Jacobian J (rows N, p) at zero errors of every parameter of ``em``
    at the data's poses, a block of poses at a time (:func:`identification.linalg.r_factor`).

    J = Q R, so R's columns in any order are those of J turned by Q^T: the rank test of
    :func:`nongeometric_elimination` (a QR of the unit-norm columns in order) finds the same
    dependent columns in R as in J, without J's (N, rows, p) array (158 MB for the harmonic
    model at 100,000 poses, where this took 2 s, issue 22)."""
    from ..linalg import pose_blocks, r_factor

    zeros = np.zeros(em.n_parameters)
    factor = None
    for block in pose_blocks(len(data)):
        payload = None if data.payload_kg is None else data.payload_kg[block]
        design = em.jacobian(zeros, data.q_rad[block], rows=rows, payload_kg=payload)
        factor = r_factor(design.reshape(-1, em.n_parameters), start=factor)
    return np.zeros((0, em.n_parameters)) if factor is None else factor


def warm_start(em: ErrorModel, identifiable: IdentifiableSet, data: MeasurementSet,
               measurement: MeasurementModel, geometric: CalibrationResult) -> CalibrationResult:
    """A start for fitting ``em`` from the geometric fit: its registration, errors and
    instrument parameters, the joint terms from one Gauss-Newton step on the linearisation
    there (with the instrument's parameters).

    The problem is nearly linear, so Levenberg-Marquardt then needs a few iterations
    instead of dozens: its damping is slow along the ill-conditioned directions that
    harmonics add."""
    x0 = np.zeros(em.n_parameters)
    x0[: len(geometric.x)] = geometric.x
    idx = np.array(identifiable.indices)
    lin = measurement.linearize(em, x0, geometric.instrument, geometric.registration, data, columns=idx)
    residual, jac = _whitened(measurement, data, lin.residual,
                              np.concatenate([lin.arm_jacobian, lin.instrument_jacobian], axis=2))
    step = _scaled_lstsq(jac.reshape(len(residual.ravel()), -1), -residual.ravel())
    x0[idx] += step[: len(idx)]
    return replace(geometric, error_model=em, identifiable=identifiable, x=x0,
                   instrument=geometric.instrument + step[len(idx):])


def _whitened(measurement: MeasurementModel, data: MeasurementSet, residual: Array,
              jac: Array) -> tuple[Array, Array]:
    w = measurement.whitening(data)
    if w is None:
        return residual, jac
    return np.einsum("nij,nj->ni", w, residual), np.einsum("nij,njp->nip", w, jac)


def _scaled_lstsq(jac: Array, rhs: Array) -> Array:
    """Minimum-norm least squares on the column-scaled ``jac`` (zero columns stay zero)."""
    from ..linalg import lstsq_from_factor, r_factor
    from ..redundancy import column_scales

    scales = column_scales(jac)
    step = lstsq_from_factor(r_factor(jac / scales, rhs), len(jac))
    return step / scales


def fold_steps(result: CalibrationResult, jac: Array, data: MeasurementSet, measurement: MeasurementModel,
               folds: list[np.ndarray]) -> list[Array]:
    """Each fold's Gauss-Newton step from ``result``, the fit of all rows, on the other folds'
    rows (``jac``: the whitened Jacobian there): the parameters of :func:`cross_validate`'s
    folds, and of the physical model in the residual GP's
    (:func:`identification.terms.gp_candidate.gp_candidate`), which shares them."""
    m = measurement.rows
    residual = whitened_prediction(result, measurement.whitening(data)).ravel()
    steps = []
    for test in folds:
        train = np.ones(len(data), bool)
        train[test] = False
        train_rows = np.repeat(train, m)
        steps.append(_scaled_lstsq(jac[train_rows], -residual[train_rows]))
    return steps


def whitened_prediction(result: CalibrationResult, whitening: Array | None) -> Array:
    """Predicted - measured (N, m) at ``result``, whitened by ``whitening`` (the measurement's
    noise model at its rows, ``MeasurementModel.whitening``; None: none)."""
    predicted_minus_measured = -result.residuals
    if whitening is None:
        return predicted_minus_measured
    return np.einsum("nij,nj->ni", whitening, predicted_minus_measured)


def cross_validate(result: CalibrationResult, jac: Array, data: MeasurementSet,
                   measurement: MeasurementModel, folds: list[np.ndarray],
                   steps: list[Array] | None = None) -> tuple[float, float, tuple[float, ...]]:
    """(CV RMS, its standard error, fold RMS values), from the linearisation at the fit of
    all rows: each fold's parameters are one Gauss-Newton step from that fit on the other
    folds' rows (:func:`fold_steps`, or ``steps`` if the caller has them), and its
    prediction error the linearised residual of its own rows.

    The RMS is per reading seen, in the measurement's own unit: the distance of a position
    (mm; a pose's position rows), of a reflector (mm), of a pixel (px), of a plane touch
    (mm). Entries not seen (a hidden reflector) count for nothing.

    The model is linear to a few micrometres over the steps between folds (tests compare
    it with full refits), and this costs k small least-squares solves instead of k fits.
    """
    m = measurement.rows
    whitening = measurement.whitening(data)
    residual = whitened_prediction(result, whitening).ravel()
    rows = list(measurement.position_rows) or list(range(m))
    seen = measurement.mask(data)[:, rows]
    readings = seen.sum(axis=1) / measurement.reading_size  # positions, reflectors, pixels, touches
    squared = np.empty(len(data))
    fold_rms = []
    for test, step in zip(folds, steps or fold_steps(result, jac, data, measurement, folds)):
        test_rows = np.zeros(len(data) * m, bool)
        test_rows.reshape(-1, m)[test] = True
        predicted = (residual[test_rows] + jac[test_rows] @ step).reshape(-1, m)
        if whitening is not None:
            predicted = np.linalg.solve(whitening[test], predicted[..., None])[..., 0]
        squared[test] = np.sum(np.where(seen[test], predicted[:, rows], 0.0) ** 2, axis=1)
        fold_rms.append(float(np.sqrt(squared[test].sum() / readings[test].sum())))
    k = len(folds)
    cv = float(np.sqrt(squared.sum() / readings.sum()))
    return cv, float(np.std(fold_rms, ddof=1) / np.sqrt(k)), tuple(fold_rms)


def select_model(
    robot: Robot,
    data: MeasurementSet,
    measurement: MeasurementModel,
    geometric: IdentifiableSet,
    *,
    names: tuple[str, ...] = MODELS,
    axis_tolerance_mm: float = 1.0,
    payload: Payload | None = None,
    masses: str = "auto",
    lumped_masses_kg: tuple[float, ...] | None = None,
    folds: int = DEFAULT_FOLDS,
    seed: int = DEFAULT_SEED,
    start: CalibrationResult | Start | None = None,
    residual_gp: bool = True,
    alongside: Callable[[ModelSelection], None] | None = None,
) -> ModelSelection:
    """Cross-validate the models ``names`` (``geometric`` among them) on ``data`` and choose
    one (module docstring). ``geometric`` is the geometric identifiable set (after the
    structure rules and what the data cannot determine); each model adds its joint terms
    to it. The fit of all rows of each candidate is kept in ``results``. ``start``: where
    the geometric fit starts (the nominal arm if None, or a fit to warm-start from); the
    others start from it. ``residual_gp``: also cross-validate the chosen model with the
    residual GP (:mod:`identification.terms.gp_candidate`), taken as ``<chosen>+gp`` when
    it pays. ``alongside``, if given, is called once with the selection among the physical
    models (the GP's candidate not in it): a caller's work that depends on the physical model
    chosen only (its final fit). With threaded GP folds it runs while the last fold is
    cross-validated (its log lines then come before the GP's); otherwise after the GP's
    cross-validation, in the order of a caller who ran it after this function."""
    from ..estimation import fit_data

    if "geometric" not in names:
        raise ParameterError("the candidates must include the geometric model")
    parts = cv_folds(len(data), folds, seed)
    n_train = len(data) - max(len(p) for p in parts)
    candidates, results, jacobians, steps = [], {}, {}, {}
    geometric_fit: CalibrationResult | None = None
    for name in ("geometric",) + tuple(n for n in names if n != "geometric"):
        em = error_model_for(robot, name, payload, masses, lumped_masses_kg)
        identifiable = identifiable_for(em, geometric, data, measurement, axis_tolerance_mm)
        if measurement.rows * n_train <= identifiable.count:
            candidates.append(Candidate(name, identifiable.count, float("nan"), float("nan"), (),
                                        f"{identifiable.count} parameters, {measurement.rows * n_train} "
                                        f"equations in a training fold"))
            continue
        try:
            if geometric_fit is None:
                result, jac = fit_data(em, data, measurement, identifiable, start=start)
            else:
                warm = warm_start(em, identifiable, data, measurement, geometric_fit)
                budget = CANDIDATE_EVALUATIONS * (identifiable.count + 1)
                result, jac = fit_data(em, data, measurement, identifiable, start=warm, damping=WARM_DAMPING,
                                       max_evaluations=budget)
                if not result.converged:
                    raise CalibrationError(f"did not converge in {budget} evaluations: it crawls along a "
                                           "direction the data hardly determine")
        except CalibrationError as err:
            candidates.append(Candidate(name, identifiable.count, float("nan"), float("nan"), (), str(err)))
            continue
        if geometric_fit is None:
            geometric_fit = result
        steps[name] = fold_steps(result, jac, data, measurement, parts)
        cv, se, per_fold = cross_validate(result, jac, data, measurement, parts, steps[name])
        log.info("model %s: %d parameters, CV RMS %.4g mm (SE %.2g)", name, identifiable.count, cv, se)
        candidates.append(Candidate(name, identifiable.count, cv, se, per_fold))
        results[name], jacobians[name] = result, jac
    ordered = sorted(candidates, key=lambda c: names.index(c.name))
    chosen, reason = _choose(ordered, measurement.sigma_unit)
    physical = ModelSelection(tuple(ordered), chosen, folds, seed, reason, results, measurement.sigma_unit)
    then = None if alongside is None else functools.cache(functools.partial(alongside, physical))
    if residual_gp:
        return _with_residual_gp(physical, jacobians[chosen], data, measurement, parts, steps[chosen], then)
    if then is not None:
        then()
    return physical


def _with_residual_gp(physical: ModelSelection, jac: Array, data: MeasurementSet,
                      measurement: MeasurementModel, parts: list[np.ndarray], steps: list[Array],
                      alongside: Callable[[], None] | None) -> ModelSelection:
    """``physical``, the selection among the physical models, with the residual GP on the one
    chosen as a candidate (``jac`` and ``steps``: that model's whitened Jacobian and fold
    steps), chosen when it pays (:func:`select_model`). ``alongside`` is called once, at the
    latest after the GP's cross-validation: it must be idempotent when called again."""
    from .gp_candidate import gp_candidate, gp_pays

    chosen, reason = physical.chosen, physical.reason
    base = physical.candidate(chosen)
    gp = gp_candidate(base, physical.results[chosen], jac, data, measurement, parts, physical.seed, steps,
                      alongside)
    if gp.skipped:
        log.info("model %s: not cross-validated: %s", gp.name, gp.skipped)
    else:
        log.info("model %s: CV RMS %.4g mm (SE %.2g)", gp.name, gp.cv_rms, gp.cv_se)
    if alongside is not None:
        alongside()  # once: nothing if the threaded folds ran it
    if gp_pays(base, gp):
        chosen, reason = gp.name, (f"{reason}; the residual GP on it: CV {gp.cv_rms:.4g} mm against "
                                   f"{base.cv_rms:.4g} mm, better by more than its standard error")
    return replace(physical, candidates=physical.candidates + (gp,), chosen=chosen, reason=reason)


def first_unbeaten(fitted: list[Candidate]) -> Candidate | None:
    """The one-standard-error rule on ``fitted`` (smallest first): the first candidate that no larger
    one beats by more than that larger one's standard error (module docstring)."""
    for i, c in enumerate(fitted):
        if not any(L.cv_rms < c.cv_rms - L.cv_se for L in fitted[i + 1:]):
            return c
    return None


def _choose(candidates: list[Candidate], unit: str = "mm") -> tuple[str, str]:
    """The one-standard-error rule, never worse than geometric on CV."""
    fitted = sorted((c for c in candidates if not c.skipped), key=lambda c: c.n_parameters)
    geometric = next(c for c in candidates if c.name == "geometric")
    if geometric.skipped:
        raise CalibrationError(f"too few poses to cross-validate even the geometric model "
                               f"({geometric.skipped})")
    c = first_unbeaten(fitted)
    if c is not None:
        if c.cv_rms > geometric.cv_rms:
            return "geometric", (f"{c.name} is worse than geometric on CV: geometric kept")
        if c.name == "geometric":
            return c.name, "no larger model predicts better by more than its standard error"
        return c.name, (f"CV {c.cv_rms:.4g} {unit} against geometric {geometric.cv_rms:.4g} {unit}; no "
                        "larger model predicts better by more than its standard error")
    return "geometric", "no model chosen"  # unreachable: the largest is never beaten
