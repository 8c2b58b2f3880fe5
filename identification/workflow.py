"""From files to a calibrated arm: the steps the command line runs, as a Python API.

    robot = load_robot()                                  # bundled TA-40, tool frame "tool"
    data = read_measurements("calib.csv", n_joints=6)     # rad, mm
    calibration = calibrate_measurements(robot, data)     # outliers left out by default

The calibration then becomes one record (:mod:`identification.record`: written as
calibrated.urdf, nominal.urdf, report.json and poses.csv by ``write_calibration``) and is
checked on held-out data by :func:`identification.validation.validate`.

Defaults are the command line's: position measurement, analytical elimination with a
1 mm on-axis tolerance, parameters the data cannot determine kept at nominal (with a
warning naming them and why), blunders left out when cross-validation agrees, and the
model chosen by cross-validation (``model="auto"``, :mod:`identification.terms.selection`):
this function and ``ta40-calib calibrate`` give the same answer on the same data.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, ParameterError, errors_about
from ta40_pin.robot import Robot
from ta40_pin.urdf_gen import TA40_URDF_PATH

from .checks import check_measurements, checked_measurements, implausible_estimates
from .data import DataFileError, MeasurementSet
from .determinability import Undetermined, determinability
from .estimation import CalibrationResult, NominalLinearization, Start, check_pose_count, fit_data
from .folds import DEFAULT_FOLDS, cv_sample, sampled
from .instruments import MeasurementModel, measurement_for
from .kinematic_errors import ErrorModel
from .metrics import rms
from .redundancy import IdentifiableSet, analytical_elimination
from .robust import DEFAULT_THRESHOLD, RobustCalibration, first_damping, robust_fit, whitened_residuals
from .spelling import drop_option, option, plural
from .threads import single_blas_thread
from .urdf_export import fixed_tool_joint

if TYPE_CHECKING:
    from .axes import AxesEstimate
    from .calibrated_model import CalibratedModel
    from .terms import Payload
    from .terms.residual_gp import ResidualGP
    from .terms.selection import ModelSelection

__all__ = [
    "Calibration",
    "CalibrationOptions",
    "Outlier",
    "UnobservableError",
    "load_robot",
    "calibrate_measurements",
]

log = logging.getLogger(__name__)


def _physical_model(name: str) -> str:
    """:func:`identification.terms.gp_candidate.physical_model`, for ``geometric`` without
    importing the joint terms."""
    if name == "geometric":
        return name
    from .terms.gp_candidate import physical_model

    return physical_model(name)


def _final_residual_gp(name: str, result: CalibrationResult, rows: MeasurementSet) -> ResidualGP | None:
    """:func:`identification.terms.gp_candidate.final_residual_gp`: None for a physical model
    (for geometric without importing the joint terms)."""
    if name == "geometric":
        return None
    from .terms.gp_candidate import final_residual_gp

    return final_residual_gp(name, result, rows)


def load_robot(urdf: str | Path | None = None, tool_frame: str | None = None) -> Robot:
    """The robot to calibrate: the bundled TA-40 unless a URDF is given.

    If the tool frame is not a link on a fixed joint (say, the flange link of the last
    joint), a link ``tool`` (or ``<tool frame>_tool`` if ``tool`` is taken) is added at
    its origin, so the calibrated URDF can carry the tool frame's errors.

    Args:
        urdf: The arm's URDF file; None: the bundled TA-40.
        tool_frame: The measured frame's name; None: ``tool``.

    Returns:
        The robot, its tool frame a link on a fixed joint.
    """
    robot = Robot.from_urdf(TA40_URDF_PATH if urdf is None else urdf, tool_frame or "tool")
    if fixed_tool_joint(robot) is not None:
        return robot
    name = "tool" if not robot.model.existFrame("tool") else f"{robot.tool_frame}_tool"
    return robot.with_tool(robot.tool_frame, pin.SE3.Identity(), name)


class UnobservableError(CalibrationError):
    """The data cannot determine some parameters (raised with ``strict`` only)."""

    def __init__(self, source: str, undetermined: tuple[Undetermined, ...]):
        self.undetermined = undetermined
        self.names = [u.parameter for u in undetermined]
        super().__init__(f"{source}: these data cannot determine {_grouped(undetermined)}; "
                         f"{drop_option('strict')} to keep them at nominal")


def _grouped(undetermined: tuple[Undetermined, ...]) -> str:
    """'a, b (reason); c (other reason)': parameters grouped by their reason."""
    groups: dict[str, list[str]] = {}
    for u in undetermined:
        groups.setdefault(u.reason, []).append(u.parameter)
    return "; ".join(f"{', '.join(names)} ({reason})" for reason, names in groups.items())


@dataclass(frozen=True)
class Outlier:
    """A data row left out of the fit as a gross outlier."""

    row: int
    """Data row, 1-based, counting data rows only."""
    line: int
    """Line of the file."""
    distance_mm: float
    """Distance to the robust fit, in the measurement's ``distance_unit``: mm for a point,
    multiples of the stated noise ("sigma") for a pose."""


@dataclass(frozen=True)
class Calibration:
    """A calibration from a measurement file: the final fit and what was done to get it."""

    result: CalibrationResult
    """The final least-squares fit, on the rows kept."""
    data: MeasurementSet
    outliers: tuple[Outlier, ...] = ()
    """Rows left out as blunders."""
    sigma_hat_mm: float | None = None
    """Robust noise estimate behind the outlier threshold (None: rejection off)."""
    threshold_mm: float | None = None
    undetermined: tuple[Undetermined, ...] = ()
    """Parameters the data could not determine, kept at nominal, with why."""
    warnings: tuple[str, ...] = ()
    kept_candidates: tuple[Outlier, ...] = ()
    """Rows beyond the outlier threshold that were kept (see ``outlier_decision``)."""
    outlier_decision: str = ""
    selection: ModelSelection | None = None
    """The cross-validated choice of the model (``model="auto"``), else None."""
    requested_model: str = "geometric"
    """The model asked for: one of :data:`identification.terms.MODELS`, or ``auto``."""
    geometric: CalibrationResult | None = None
    """For a model beyond geometric: the geometric-only fit of the same rows, the best
    geometric approximation that calibrated.urdf carries (None: ``result`` is geometric)."""
    initial: AxesEstimate | None = None
    """The circle point analysis the fit started from (None: the nominal arm)."""
    residual_gp: ResidualGP | None = None
    """For a ``+gp`` model, the GP over ``result``'s residual (:mod:`identification.terms.residual_gp`)."""
    nominal_mm: NDArray[np.float64] | None = field(default=None, compare=False, repr=False)
    """The tool point of each row of ``data`` of ``result``'s arm at zero errors, (N, 3) mm, as
    the data checks computed them, for the record (None: the record computes what it needs)."""

    @property
    def geometric_result(self) -> CalibrationResult:
        """The fit that calibrated.urdf is written from."""
        return self.result if self.geometric is None else self.geometric

    def complete_model(self) -> CalibratedModel:
        """The complete model in memory, as model.json holds it: joint terms and the residual
        GP (:class:`identification.calibrated_model.CalibratedModel`)."""
        from .calibrated_model import CalibratedModel
        from .workspace import JointRange

        name = self.selection.chosen if self.selection is not None else self.requested_model
        kept = np.ones(len(self.data), bool)
        kept[[o.row - 1 for o in self.outliers]] = False
        return CalibratedModel.from_result(self.result, name, JointRange.of(self.data.q_rad[kept]),
                                           self.residual_gp)

    @property
    def fixed(self) -> tuple[str, ...]:
        """Names of the parameters kept at nominal because the data cannot determine them."""
        return tuple(u.parameter for u in self.undetermined)


@dataclass(frozen=True)
class CalibrationOptions:
    """How :func:`calibrate_measurements` calibrates; the defaults are ``ta40-calib calibrate``'s.

    The threshold and the model's name are checked at construction
    (:class:`~ta40_pin.errors.ParameterError`).
    """

    reject_outliers: bool = True
    """Leave out blunders, when cross-validation agrees (:mod:`identification.robust`)."""
    outlier_threshold: float = DEFAULT_THRESHOLD
    """Standardised distance to the robust fit beyond which a row is a candidate blunder, in
    robust standard deviations (finite, > 0)."""
    fix_unobservable: bool = True
    """Keep the parameters the data cannot determine at nominal (False refuses, as ``strict``)."""
    strict: bool = False
    """Refuse undetermined parameters and joints beyond their limits instead of warning."""
    axis_tolerance_mm: float = 1.0
    """A tool point within this distance (mm, >= 0) of the last joint's axis is taken as on it."""
    force: bool = False
    """Accept glitch rows, another robot's data and estimates beyond a real arm's errors, with a warning."""
    measurement: MeasurementModel | str | None = None
    """The instrument's model, or its kind (``point``, ``pose``...); None: the data's own kind."""
    model: str = "auto"
    """The error model (one of :data:`identification.terms.MODELS`, ``+gp`` for a residual GP), or
    ``auto``: the one cross-validation chooses."""
    payload: Payload | None = None
    """The tool's point mass (kg, centre of mass in m) when the data have no ``payload_kg`` column."""
    masses: str = "auto"
    """Where the arm's masses come from: ``auto``, ``urdf`` or ``lumped`` (compliance models)."""
    cv_folds: int = DEFAULT_FOLDS
    """Folds of the cross-validation that chooses the model (at most one per row)."""
    lumped_masses_kg: tuple[float, ...] | None = None
    """The lumped masses in kg, one per chain joint (None: 1 kg each)."""
    circles: MeasurementSet | None = None
    """Point rows (rad, mm) with one joint moving at a time, in the instrument frame: the fit starts
    from their circle point analysis (None: from the nominal arm)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.outlier_threshold) and self.outlier_threshold > 0):
            raise ParameterError(f"the outlier threshold must be a positive number of robust standard "
                                 f"deviations (4.5 by default), got {self.outlier_threshold}")
        if self.model not in ("geometric", "auto"):  # the others' names are known to the joint terms
            _check_model_name(self.model)


def _check_model_name(model: str) -> None:
    """``model`` is one of the joint terms' models, or a ParameterError names the known ones."""
    from .terms import MODELS
    from .terms.gp_candidate import GP_MODELS
    from .terms.nongeometric import OTHER_MODELS

    if model not in MODELS + OTHER_MODELS + GP_MODELS:
        known = ", ".join(MODELS + OTHER_MODELS + GP_MODELS)
        raise ParameterError(f"no model {model!r}: choose one of {known} or auto")


@single_blas_thread
def calibrate_measurements(robot: Robot, data: MeasurementSet, options: CalibrationOptions | None = None,
                           **overrides: Any) -> Calibration:
    """Check the data, register the instrument and identify the errors.

    The fit starts from the nominal arm registered on the data, or, given ``circles``
    (point rows with one joint moving at a time, in the instrument frame), from their
    circle point analysis (:func:`identification.axes.initial_estimate`).

    ``model`` is the error model (:data:`identification.terms.MODELS`: ``geometric``,
    ``compliance``, ``harmonic1``, ``harmonic``, ``full``) or ``auto``: the one that
    ``cv_folds``-fold cross-validation on the data's rows chooses
    (:mod:`identification.terms.selection`); one of them with ``+gp`` (``harmonic+gp``) adds
    a Gaussian process over its residual (tool points only;
    :mod:`identification.terms.residual_gp`), which ``auto`` tries on the model it
    chooses and keeps when cross-validation says it pays. ``payload`` is the tool's point mass when
    the data have no ``payload_kg`` column; ``masses`` where the arm's masses come from
    and ``lumped_masses_kg`` the lumped ones, one per chain joint (1 kg each by default;
    :mod:`identification.terms.compliance`).

    ``measurement`` is the instrument's model (:mod:`identification.instruments`), by
    default the data's own kind: ``point`` for positions, ``pose`` for positions with
    orientations (noise 0.05 mm and 0.01 deg unless a configured model is passed).

    Parameters the data cannot determine (a joint that hardly moves, too few poses: see
    :mod:`identification.determinability`) are kept at nominal with a warning that names
    them and why; ``strict`` refuses instead (``fix_unobservable`` is the default and is
    kept for old callers). Blunders are found and left out by default, only when
    cross-validation agrees (:mod:`identification.robust`): a pose whose standardised
    distance to the robust fit exceeds ``outlier_threshold`` robust standard deviations
    and the data's own fence.

    Data in other units, glitch rows and another robot's data are refused before any
    fit, and estimates the data put beyond a real arm's errors after it
    (:mod:`identification.checks`); ``force`` accepts the latter two (with a warning). An
    estimate beyond those errors that the data do not determine (within 3 standard
    deviations of the bound) is kept at nominal instead, with a warning, when that moves
    the predictions less than their own uncertainty (:func:`_plausibility`).

    With ``model="auto"`` and outlier rejection on, the candidates are cross-validated on
    the rows a robust geometric fit keeps (its blunders would choose the model).

    Args:
        robot: The arm, its tool frame the measured point (:func:`load_robot`).
        data: Joint values (rad; m for a prismatic joint) and the instrument's readings (mm...).
        options: How to calibrate (:class:`CalibrationOptions`; None: its defaults).
        **overrides: Fields of :class:`CalibrationOptions` that replace those of ``options``
            (``calibrate_measurements(robot, data, model="geometric")``).

    Returns:
        The final fit on the rows kept and what was done to get it (:class:`Calibration`).

    Raises:
        CalibrationError: Data or options that cannot give a calibration, naming the file and
            what to do (:class:`UnobservableError` with ``strict``).
        TypeError: An override that is no field of :class:`CalibrationOptions`.
    """
    options = replace(CalibrationOptions() if options is None else options, **overrides)
    em = ErrorModel(robot)
    warnings: list[str] = []
    problem = _checked_problem(em, data, options, warnings)
    initial = None
    if options.circles is not None:
        initial = _initial_estimate(em, options.circles, problem.measurement, problem.identifiable, data,
                                    options.strict, options.force, warnings)
    if options.model == "auto" or initial is not None or _physical_model(options.model) != "geometric":
        problem = replace(problem, nominal=None)  # the fit starts elsewhere: free its Jacobian now
    choice = _choose_model(em, data, problem, initial, options, warnings)
    fit = _robust_final_fit if options.reject_outliers else _final_fit
    return fit(robot, data, problem, choice, options, warnings, initial)


@dataclass(frozen=True, eq=False)
class _Problem:
    """What the data checks leave to fit."""

    measurement: MeasurementModel
    identifiable: IdentifiableSet
    """The geometric parameters the data determine."""
    undetermined: tuple[Undetermined, ...]
    """Those they do not, kept at nominal."""
    nominal: NominalLinearization | None = None
    """Every row's linearisation at the registered nominal arm, as the determinability test
    made it: where a geometric fit of every row from nominal starts (:func:`_nominal_start`)."""
    nominal_mm: NDArray[np.float64] | None = None
    """The nominal arm's tool point of every row, (N, 3) mm, as the data checks computed them
    (None: an instrument with readings of its own): the registration and the record use them."""


def _checked_problem(em: ErrorModel, data: MeasurementSet, options: CalibrationOptions,
                     warnings: list[str]) -> _Problem:
    """The data checked (joints, pose count, units, glitches, another robot) and the
    parameters they determine, saying in ``warnings`` which they do not."""
    if data.n_joints != em.n_joints:
        raise DataFileError(
            data.source, f"{data.n_joints} joint columns, but the chain from the root to "
            f"{em.robot.tool_frame!r} has {em.n_joints} joints ({', '.join(em.joint_names)})"
        )
    measurement = measurement_for(em, data, options.measurement)
    identifiable = analytical_elimination(em, measurement, options.axis_tolerance_mm)
    with errors_about(data.source):
        check_pose_count(len(data), identifiable.count + len(measurement.instrument_layout), measurement.rows)
    log.info("checking %d rows of %s", len(data), data.source)
    checked = checked_measurements(em, data, options.strict, options.force)
    warnings += checked.warnings
    with errors_about(data.source):  # registration: points on a line, say
        found = determinability(em, identifiable, data.q_rad, data, measurement, checked.nominal_mm)
    undetermined = found.undetermined
    if undetermined and (options.strict or not options.fix_unobservable):
        raise UnobservableError(data.source, undetermined)
    if undetermined:
        for u in undetermined:
            identifiable = identifiable.without([u.parameter], f"not determined by these data: {u.reason}")
        warnings.append(f"{data.source}: kept at nominal, not determined by these data: "
                        f"{_grouped(undetermined)}")
    if identifiable.count == 0:  # nothing left to fit (it crashed the solver)
        reasons = "; ".join(dict.fromkeys(u.reason for u in undetermined))
        raise DataFileError(data.source, f"these data determine none of the {len(undetermined)} "
                            f"identifiable parameters ({reasons})")
    return _Problem(measurement, identifiable, undetermined, found.nominal, checked.nominal_mm)


@dataclass(frozen=True, eq=False)
class _ModelChoice:
    """The error model to fit, and where its fit starts."""

    name: str
    """As asked for, or as ``auto`` chose it (with ``+gp`` for a residual GP)."""
    error_model: ErrorModel
    identifiable: IdentifiableSet
    """``error_model``'s parameters to fit."""
    geometric: IdentifiableSet
    """The geometric parameters to fit, once the on-axis test has had its say."""
    start: CalibrationResult | Start | None
    selection: ModelSelection | None
    fitted: tuple[CalibrationResult, NDArray[np.float64]] | None = None
    """The fit of every row with ``identifiable`` from ``start`` and its whitened Jacobian, if
    the on-axis test made it (:class:`_AxisCheck`): the robust fit's first fit."""
    robust: RobustCalibration | None = None
    """The robust fit of every row (:func:`_robust`), if made inside the model selection
    (``auto`` with rejection on, :func:`_choose_model`: beside the residual GP's last fold)."""


def _choose_model(geometric: ErrorModel, data: MeasurementSet, problem: _Problem,
                  initial: AxesEstimate | None, options: CalibrationOptions,
                  warnings: list[str]) -> _ModelChoice:
    """The model asked for, or the one cross-validation chooses (``auto``), with its start:
    the selection's fit of it, or a warm start from the ``geometric`` fit."""
    first = None if initial is None else initial.start
    measurement, tolerance_mm = problem.measurement, options.axis_tolerance_mm
    with errors_about(data.source):
        geometric_set, fitted, sample_fit = _on_axis_check(geometric, data, measurement, problem.identifiable,
                                                           tolerance_mm, first, warnings, problem.nominal)
        if options.model != "auto":
            return _choice_of(options.model, geometric, data, measurement, geometric_set, first, options,
                              fitted)
        physical: list[_ModelChoice] = []

        def physical_choice(selection: ModelSelection) -> None:
            """The physical model chosen, and its robust fit of every row, while the residual
            GP's last fold runs (:func:`~identification.terms.gp_candidate.gp_candidate`): the
            GP changes the model's name, not its fit."""
            choice = _choice_of(selection.chosen, geometric, data, measurement, geometric_set, first, options,
                                fitted, selection)
            physical.append(replace(choice, robust=_robust(data, problem, choice, options)))

        selection = _select_on_kept_rows(
            geometric.robot, data, measurement, geometric_set,
            options.outlier_threshold if options.reject_outliers else None,
            first, axis_tolerance_mm=tolerance_mm,
            payload=options.payload, masses=options.masses, lumped_masses_kg=options.lumped_masses_kg,
            folds=options.cv_folds, fitted=fitted or sample_fit,
            alongside=physical_choice if options.reject_outliers else None)
        if not physical:  # no robust fit to make alongside (rejection off): the final fit comes later
            physical.append(_choice_of(selection.chosen, geometric, data, measurement, geometric_set, first,
                                       options, fitted, selection))
    return replace(physical[0], name=selection.chosen, selection=selection)


def _choice_of(model: str, geometric: ErrorModel, data: MeasurementSet, measurement: MeasurementModel,
               geometric_set: IdentifiableSet, first: Start | None, options: CalibrationOptions,
               fitted: tuple[CalibrationResult, NDArray[np.float64]] | None,
               selection: ModelSelection | None = None) -> _ModelChoice:
    """The choice of ``model``, given or (with the ``selection``) chosen, with its start: the
    selection's fit of it, or a warm start from the ``geometric`` fit."""
    start: CalibrationResult | Start | None = first
    if selection is not None:
        start = selection.results.get(_physical_model(model), start)
    # the geometric model is the one checked and tested, with what it has computed
    em, identifiable = geometric, geometric_set
    if _physical_model(model) != "geometric":
        em, identifiable, start = _with_joint_terms(geometric, data, measurement, geometric_set, model,
                                                    options, start, fitted, selection)
    return _ModelChoice(model, em, identifiable, geometric_set, start, selection,
                        fitted if selection is None and type(em) is ErrorModel else None)


def _with_joint_terms(geometric: ErrorModel, data: MeasurementSet, measurement: MeasurementModel,
                      geometric_set: IdentifiableSet, model: str, options: CalibrationOptions,
                      start: CalibrationResult | Start | None,
                      fitted: tuple[CalibrationResult, NDArray[np.float64]] | None,
                      selection: ModelSelection | None) -> tuple[ErrorModel, IdentifiableSet,
                                                                   CalibrationResult | Start | None]:
    """The error model ``model`` beyond geometric, its parameters to fit and its start: a model
    given (no ``selection``) starts from the geometric fit."""
    from .terms import error_model_for
    from .terms.selection import identifiable_for, warm_start

    em = error_model_for(geometric.robot, _physical_model(model), options.payload, options.masses,
                         options.lumped_masses_kg)
    if selection is not None and isinstance(start, CalibrationResult) and _every_row(selection, data):
        identifiable = start.identifiable  # identifiable_for of these rows, as the selection called it
    else:
        identifiable = identifiable_for(em, geometric_set, data, measurement, options.axis_tolerance_mm)
    if selection is None:  # a model given (every name but geometric has joint terms): from the geometric fit
        geometric_fit = (fitted or fit_data(geometric, data, measurement, geometric_set, start=start))[0]
        start = warm_start(em, identifiable, data, measurement, geometric_fit)
    return em, identifiable, start


def _every_row(selection: ModelSelection, data: MeasurementSet) -> bool:
    """Whether ``selection`` cross-validated every row of ``data``: no sample of them
    (:func:`cv_sample`) and no blunder left out (:func:`_select_on_kept_rows`)."""
    return not selection.left_out and not sampled(len(data))


def _nominal_start(problem: _Problem, choice: _ModelChoice) -> NominalLinearization | None:
    """``problem.nominal`` for a fit of ``choice`` that starts from the nominal arm of a
    geometric model (the one the determinability test linearised), else None."""
    return problem.nominal if choice.start is None and type(choice.error_model) is ErrorModel else None


def _record_nominal(problem: _Problem, choice: _ModelChoice) -> NDArray[np.float64] | None:
    """``problem.nominal_mm`` for the record of a fit of ``choice``'s model when they are its
    nominal points (a geometric model), else None (the record computes them: a model with joint
    terms computes its own)."""
    return problem.nominal_mm if type(choice.error_model) is ErrorModel else None


def _final_fit(robot: Robot, data: MeasurementSet, problem: _Problem, choice: _ModelChoice,
               options: CalibrationOptions, warnings: list[str], initial: AxesEstimate | None) -> Calibration:
    """The calibration from a fit of every row (outlier rejection off)."""
    with errors_about(data.source):
        result, _ = fit_data(choice.error_model, data, problem.measurement, choice.identifiable,
                             start=choice.start, damping=first_damping(choice.start),
                             nominal=_nominal_start(problem, choice))
    result, held = _plausibility(data.source, result, data, options.force, warnings)
    warnings += _conditioning_warnings(data.source, result)
    geometric = _geometric_approximation(robot, data, problem.measurement, _without(choice.geometric, held),
                                         result, choice.selection)
    return Calibration(result, data, undetermined=problem.undetermined + held, warnings=tuple(warnings),
                       selection=choice.selection, requested_model=options.model, geometric=geometric,
                       initial=initial, residual_gp=_final_residual_gp(choice.name, result, data),
                       nominal_mm=_record_nominal(problem, choice))


def _robust_final_fit(robot: Robot, data: MeasurementSet, problem: _Problem, choice: _ModelChoice,
                      options: CalibrationOptions, warnings: list[str],
                      initial: AxesEstimate | None) -> Calibration:
    """The calibration from a robust fit: blunders left out when cross-validation agrees."""
    with errors_about(data.source):
        robust = choice.robust if choice.robust is not None else _robust(data, problem, choice, options)
    fitted = np.delete(np.arange(len(data)), list(robust.outliers))  # the final fit's rows, in order
    kept_rows = _rows_of(data, fitted)
    result, held = _plausibility(data.source, robust.result, kept_rows, options.force, warnings)
    with errors_about(data.source):
        geometric = _geometric_approximation(robot, kept_rows, problem.measurement,
                                             _without(choice.geometric, held), result,
                                             choice.selection if not robust.outliers else None)
    warnings += _conditioning_warnings(data.source, result)
    outliers, kept = _outlier_rows(data, robust, result, fitted, kept_rows)
    if kept:
        warnings.append(_kept_warning(data.source, len(kept), robust, problem.measurement.distance_unit))
    return Calibration(result, data, outliers, robust.sigma_hat_mm, robust.threshold_mm,
                       problem.undetermined + held, tuple(warnings), kept, robust.decision, choice.selection,
                       options.model, geometric, initial, _final_residual_gp(choice.name, result, kept_rows),
                       _record_nominal(problem, choice))


def _rows_of(data: MeasurementSet, rows: NDArray[np.intp]) -> MeasurementSet:
    """The ``rows`` (in order) of ``data``: ``data`` itself when they are all of its rows (no
    copy of 100,000 rows and their line numbers for a fit that left none out)."""
    return data if len(rows) == len(data) else data.subset(rows)


def _robust(data: MeasurementSet, problem: _Problem, choice: _ModelChoice,
            options: CalibrationOptions) -> RobustCalibration:
    """The robust fit of every row of ``data`` with ``choice``'s model, from its start."""
    return robust_fit(choice.error_model, data, problem.measurement, choice.identifiable,
                      options.outlier_threshold, start=choice.start, nominal=_nominal_start(problem, choice),
                      fitted=choice.fitted)


def _kept_warning(source: str, n_kept: int, robust: RobustCalibration, unit: str) -> str:
    """The warning for ``n_kept`` rows beyond the outlier threshold that the fit keeps: why, when
    none were left out (``robust.decision`` says it); when others were, that leaving these out
    too did not lower the leave-one-out prediction error."""
    were = "was" if n_kept == 1 else "were"
    beyond = (f"{source}: {plural(n_kept, 'row')} beyond the outlier threshold "
              f"({robust.threshold_mm:.3g} {unit})")
    if not robust.outliers:
        return f"{beyond} {were} {robust.decision}"
    return (f"{beyond} {were} kept: {plural(len(robust.outliers), 'row')} beyond it {robust.decision}; "
            "leaving these out too does not lower that error")


def _outlier_rows(data: MeasurementSet, robust: RobustCalibration, result: CalibrationResult,
                  fitted: NDArray[np.intp],
                  kept_rows: MeasurementSet) -> tuple[tuple[Outlier, ...], tuple[Outlier, ...]]:
    """The rows the robust fit left out, and the candidates it kept with their distances to
    ``result``, the fit of the rows ``fitted`` of ``data`` (``kept_rows``)."""
    lines = data.lines or tuple(range(1, len(data) + 1))
    outliers = tuple(
        Outlier(i + 1, lines[i], d) for i, d in zip(robust.outliers, robust.outlier_distances_mm)
    )
    distances = np.linalg.norm(whitened_residuals(result, kept_rows), axis=1)
    kept = tuple(Outlier(i + 1, lines[i], float(distances[np.searchsorted(fitted, i)]))
                 for i in robust.kept_candidates)
    return outliers, kept


def _select_on_kept_rows(robot: Robot, data: MeasurementSet, measurement: MeasurementModel,
                         identifiable: IdentifiableSet, outlier_threshold: float | None, start: Start | None,
                         folds: int, fitted: tuple[CalibrationResult, NDArray[np.float64]] | None = None,
                         alongside: Callable[[ModelSelection], None] | None = None,
                         **options: Any) -> ModelSelection:
    """:func:`select_model` on the rows the robust fit keeps (a sample of them past
    ``CV_MAX_POSES``): the blunders of a robust geometric fit with ``outlier_threshold``
    (None: rejection off, every row) are left out first, so that they do not choose the
    model; the selection's ``left_out`` names them. The geometric candidate starts from
    that fit; ``fitted``, the geometric fit from ``start`` of the rows cross-validated (every
    row, or :func:`cv_sample`'s) if the caller has it, is that robust fit's first
    (:class:`_AxisCheck`)."""
    from .terms.selection import select_model

    sample = cv_sample(len(data))
    rows = np.arange(len(data)) if sample is None else sample
    left_out: NDArray[np.intp] = np.zeros(0, np.intp)
    geometric_start: CalibrationResult | Start | None = start
    if outlier_threshold is not None:
        robust = robust_fit(ErrorModel(robot), data.subset(rows), measurement, identifiable,
                            outlier_threshold, start=start, fitted=fitted)
        left_out = rows[list(robust.outliers)]
        rows = np.delete(rows, list(robust.outliers))  # rows less left_out, in order
        geometric_start = robust.result
    cv_data = _rows_of(data, rows)
    marked = None if alongside is None else lambda physical: alongside(_marked(physical, left_out))
    selection = select_model(robot, cv_data, measurement, identifiable, folds=min(folds, len(cv_data)),
                             start=geometric_start, alongside=marked, **options)
    return _marked(selection, left_out)


def _marked(selection: ModelSelection, left_out: NDArray[np.intp]) -> ModelSelection:
    """``selection`` of the rows less ``left_out``, the blunders of a robust geometric fit,
    saying so (:func:`_select_on_kept_rows`)."""
    if not len(left_out):
        return selection
    shown = ", ".join(str(int(i) + 1) for i in left_out[:5]) + (" ..." if len(left_out) > 5 else "")
    return replace(selection, left_out=tuple(int(i) for i in left_out),
                   reason=f"{selection.reason} (cross-validated without the {len(left_out)} rows a robust "
                          f"geometric fit leaves out as blunders: data rows {shown})")


class _AxisCheck(NamedTuple):
    """What :func:`_on_axis_check` found."""

    identifiable: IdentifiableSet
    """The geometric parameters to fit."""
    fitted: tuple[CalibrationResult, NDArray[np.float64]] | None = None
    """The test's fit of every row with ``identifiable`` from the start it was given, and its
    whitened Jacobian (None: no test, or a test on a sample of the rows, or tilts restored):
    the first fit of a robust or warm-started fit of those rows from there."""
    sample_fit: tuple[CalibrationResult, NDArray[np.float64]] | None = None
    """The same for a test on :func:`cv_sample`'s rows (more rows than ``CV_MAX_POSES``): the
    first fit of the robust fit that the model selection starts from (:func:`_select_on_kept_rows`)."""


def _on_axis_check(em: ErrorModel, data: MeasurementSet, measurement: MeasurementModel,
                   identifiable: IdentifiableSet, axis_tolerance_mm: float, start: Start | None,
                   warnings: list[str], nominal: NominalLinearization | None = None) -> _AxisCheck:
    """``identifiable`` with the tilts the on-axis rule removed restored when the data see
    them (:mod:`identification.onaxis`), saying so in ``warnings``; ``nominal``, the rows'
    linearisation at the registered nominal arm for the test's fit from there (:func:`fit_data`)."""
    from .onaxis import SIGNIFICANCE, axis_rule_parameters, tilt_test

    if len(measurement.instrument_layout):
        return _AxisCheck(identifiable)
    tilts = axis_rule_parameters(em, measurement, axis_tolerance_mm, identifiable)
    if not tilts:
        return _AxisCheck(identifiable)
    sample = cv_sample(len(data))
    rows = data if sample is None else data.subset(sample)
    fitted = fit_data(em, rows, measurement, identifiable, start=start,
                      nominal=nominal if start is None and sample is None else None)
    test = tilt_test(em, rows, measurement, identifiable, tilts, start, fitted)
    if not test.restore:
        return _AxisCheck(identifiable, *((fitted, None) if sample is None else (None, fitted)))
    warnings.append(f"{data.source}: the tool point was taken as on the last joint's axis (within "
                    f"{axis_tolerance_mm:g} mm, nominal), but the fitted point is {test.off_axis_mm:.3g} mm "
                    f"off it and the data see the tilts that rule removed (score {test.score:.3g}, "
                    f"{test.dof} degrees of freedom, p = {test.p_value:.2g} < {SIGNIFICANCE:g}): "
                    f"{', '.join(tilts)} identified too")
    return _AxisCheck(identifiable.restoring(em, tilts))


def _initial_estimate(em: ErrorModel, circles: MeasurementSet, measurement: MeasurementModel,
                      identifiable: IdentifiableSet, data: MeasurementSet, strict: bool, force: bool,
                      warnings: list[str]) -> AxesEstimate | None:
    """The circle point analysis of ``circles`` as the fit's start, for a measurement whose
    instrument has no parameters of its own (point, pose). The circles pass the data's
    checks (units, glitches, another robot); a start farther from the data than the
    registered nominal arm (circles measured from another instrument position, say) is not
    used, with a warning (None)."""
    from .axes import initial_estimate

    if len(measurement.instrument_layout):
        raise ParameterError(f"an initial estimate from circles is built for point and pose measurements, "
                             f"not {measurement.kind} (its instrument's own parameters need a start too)")
    if not circles.instrument_class.tool_points:
        raise DataFileError(circles.source, f"circle point analysis takes tool points (header q1..qn,x,y,z), "
                                            f"not {circles.measurement_kind} readings")
    if circles.n_joints != em.n_joints:
        raise DataFileError(circles.source, f"{circles.n_joints} joint columns, but the chain has "
                                            f"{em.n_joints} joints ({', '.join(em.joint_names)})")
    warnings += check_measurements(em, circles, strict, force)
    registration = measurement.register(em, data)
    estimate = initial_estimate(em, circles, identifiable, data.q_rad, registration)

    def distance(x: NDArray[np.float64]) -> float:
        return rms(registration.apply(em.positions_mm(x, data.q_rad)) - data.positions_mm)

    estimate = replace(estimate, data_rms_mm=distance(estimate.start.x),
                       nominal_rms_mm=distance(np.zeros(em.n_parameters)))
    log.info("initial estimate from %d circles of %s: RMS %.4g mm on their points, %.4g mm on the data "
             "(nominal %.4g mm)", len(estimate.circles), circles.source, estimate.circle_rms_mm,
             estimate.data_rms_mm, estimate.nominal_rms_mm)
    if not estimate.data_rms_mm < estimate.nominal_rms_mm:
        warnings.append(f"{circles.source}: the circle point analysis is farther from {data.source} "
                        f"({estimate.data_rms_mm:.4g} mm RMS) than the registered nominal arm "
                        f"({estimate.nominal_rms_mm:.4g} mm): not used as the start (were the circles "
                        "measured from another instrument position, or of another tool?)")
        return None
    return estimate


def _geometric_approximation(robot: Robot, rows: MeasurementSet, measurement: MeasurementModel,
                             identifiable: IdentifiableSet, result: CalibrationResult,
                             selection: ModelSelection | None) -> CalibrationResult | None:
    """The geometric-only fit of the rows of ``result``, when its model has joint terms: the
    joint terms' part of the motion cannot be written in a URDF, and leaving them out of
    the full fit is no best geometric fit (a cos q harmonic trades with an offset).
    Started from the selection's geometric fit of the same rows, if there is one."""
    if not result.error_model.has_joint_terms:
        return None
    start = None if selection is None else selection.results.get("geometric")
    return fit_data(ErrorModel(robot), rows, measurement, identifiable, start=start)[0]


def _plausibility(source: str, result: CalibrationResult, rows: MeasurementSet, force: bool,
                  warnings: list[str]) -> tuple[CalibrationResult, tuple[Undetermined, ...]]:
    """The fit of ``rows``, ``result``, once its estimates beyond a real arm's errors
    (:func:`identification.checks.implausible_estimates`) are dealt with, and those kept at
    nominal, saying so in ``warnings``.

    Refused (accepted with a warning with ``force``): an estimate the data put beyond the
    bound (by more than ``STD_MARGIN`` standard deviations: a wrong unit, robot or tool
    frame), or one whose removal changes the predictions beyond their own uncertainty. The
    others, which the data do not determine that far, are kept at nominal one at a time,
    the least determined first (the largest std against its bound: a tilt and a sideways
    translation that trade with each other leave the translation to carry their
    determined combination), ``rows`` refitted each time (:func:`_held_at_nominal`),
    until no estimate is beyond the bound."""
    found = implausible_estimates(result) if result.converged else []
    if force:
        warnings += [f"{source}: accepted with {option('force')}: {f.parameter} = {f.value:.4g} {f.unit}, "
                     f"beyond a real arm's errors ({f.bound:.4g} {f.unit})" for f in found]
        return result, ()
    if not found:
        return result, ()
    determined = [f for f in found if f.determined]
    if determined:
        raise determined[0].error(source)
    weakest = max(found, key=lambda f: f.std / f.bound)
    try:
        held, change, allowed = _held_at_nominal(result, rows, [weakest.parameter])  # in ``unit``
    except CalibrationError as err:
        raise weakest.error(source) from err
    unit = result.measurement.sigma_unit
    if not (held.converged and change <= allowed):
        raise weakest.error(source)
    reason = Undetermined(weakest.parameter, "weak", (
        f"the fit put it at {weakest.shown()}, and holding it at nominal moves the predictions by "
        f"{change:.3g} {unit} RMS, within their uncertainty ({allowed:.3g} {unit})"))
    warnings.append(f"{source}: kept at nominal, beyond a real arm's errors but not determined by these "
                    f"data: {_grouped((reason,))}")
    result, more = _plausibility(source, held, rows, force, warnings)
    return result, (reason,) + more


def _held_at_nominal(result: CalibrationResult, rows: MeasurementSet,
                     names: list[str]) -> tuple[CalibrationResult, float, float]:
    """The fit of ``rows`` with ``names`` held at nominal, the RMS change of its predicted
    readings at ``rows`` from ``result``'s, and ``result``'s own Cramer-Rao RMS there
    (:meth:`~identification.estimation.CalibrationResult.predicted_observation_rms`), both
    per reading in the measurement's unit (a point's position, mm; a pixel, px)."""
    identifiable = result.identifiable.without(names, "beyond a real arm's errors, not determined by "
                                                      "these data")
    held, _ = fit_data(result.error_model, rows, result.measurement, identifiable, start=result)
    model = result.measurement
    columns = list(model.position_rows) or list(range(model.rows))
    size = 3 if model.position_rows else model.reading_size
    moved = (held.predict_observations(rows) - result.predict_observations(rows))[:, columns]
    seen = model.mask(rows)[:, columns].reshape(len(rows), -1, size).all(axis=2)
    per_reading = np.sum(np.nan_to_num(moved).reshape(len(rows), -1, size) ** 2, axis=2)
    return held, float(np.sqrt(per_reading[seen].mean())), result.predicted_observation_rms(rows)


def _without(identifiable: IdentifiableSet, held: tuple[Undetermined, ...]) -> IdentifiableSet:
    """``identifiable`` less the parameters of ``held`` it has."""
    names = [u.parameter for u in held if u.parameter in identifiable.names]
    return identifiable.without(names, "not determined by these data") if names else identifiable


CONDITION_WARNING = 1e3
"""Above this condition number of the scaled Jacobian, the calibration warns."""


def _conditioning_warnings(source: str, result: CalibrationResult) -> list[str]:
    """A warning naming the worst-determined parameters of a poorly conditioned fit.

    Standard deviations are compared as displacements: mm for a translation, mm at 1 m
    (1000 x rad) for a rotation.
    """
    if result.condition_number <= CONDITION_WARNING:
        return []
    layout = result.error_model.layout
    std_mm = {name: layout[name].displacement_mm(s) for name, (_, s) in result.estimates.items()}
    worst = sorted(std_mm, key=lambda name: std_mm[name], reverse=True)[:3]
    listed = ", ".join(f"{n} (std {result.estimates[n][1]:.3g} {layout[n].unit})" for n in worst)
    return [f"{source}: the poses determine some parameters poorly (condition number "
            f"{result.condition_number:.3g}); worst: {listed}. Measure more varied poses "
            "(every joint over a wide range)"]
