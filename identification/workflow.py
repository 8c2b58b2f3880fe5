"""From files to a calibrated arm: the steps the command line runs, as a Python API.

    robot = load_robot()                                  # bundled TA-40, tool frame "tool"
    data = read_measurements("calib.csv", n_joints=6)     # rad, mm
    calibration = calibrate_measurements(robot, data)     # outliers left out by default
    write_calibration("out", robot, calibration)          # calibrated.urdf, report.json, poses.csv
    check = validate("out/calibrated.urdf", read_measurements("valid.csv", 6), robot)

Defaults are the command line's: position measurement, analytical elimination with a
1 mm on-axis tolerance, parameters the data cannot determine kept at nominal (with a
warning naming them and why), blunders left out when cross-validation agrees.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ta40_pin.errors import CalibrationError, ParameterError
from ta40_pin.robot import Robot
from ta40_pin.urdf_gen import TA40_URDF_PATH

from .checks import ImplausibleEstimateError, check_measurements, implausible_estimates
from .data import MeasurementSet
from .determinability import (
    Undetermined,
    plausible_error_bounds,
    undetermined_parameters,
)
from .error_model import ErrorModel
from .estimation import CalibrationResult, check_pose_count, fit_data, register_points
from .measurements import MeasurementModel, measurement_model
from .observability import INDEX_NAMES, observability_indices
from .outputs import atomic_output_dir
from .pose_table import POSES_FILE, PoseTable, pose_columns, write_pose_table
from .redundancy import analytical_elimination
from .robust import DEFAULT_THRESHOLD, robust_fit
from .threads import single_blas_thread
from .urdf_export import calibrated_urdf, fixed_tool_joint

__all__ = [
    "Calibration",
    "Outlier",
    "UnobservableError",
    "load_robot",
    "calibrate_measurements",
    "calibration_report",
    "calibration_poses",
    "write_calibration",
    "Validation",
    "validate",
    "position_errors",
]

log = logging.getLogger(__name__)


def load_robot(urdf: str | Path | None = None, tool_frame: str | None = None) -> Robot:
    """The robot to calibrate: the bundled TA-40 unless a URDF is given.

    If the tool frame is not a link on a fixed joint (say, the flange link of the last
    joint), a link ``tool`` (or ``<tool frame>_tool`` if ``tool`` is taken) is added at
    its origin, so the calibrated URDF can carry the tool frame's errors.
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
                         "drop --strict to keep them at nominal")


def _grouped(undetermined: tuple[Undetermined, ...]) -> str:
    """'a, b (reason); c (other reason)': parameters grouped by their reason."""
    groups: dict[str, list[str]] = {}
    for u in undetermined:
        groups.setdefault(u.reason, []).append(u.parameter)
    return "; ".join(f"{', '.join(names)} ({reason})" for reason, names in groups.items())


@dataclass(frozen=True)
class Outlier:
    row: int
    """Data row, 1-based, counting data rows only."""
    line: int
    """Line of the file."""
    distance_mm: float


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

    @property
    def fixed(self) -> tuple[str, ...]:
        """Names of the parameters kept at nominal because the data cannot determine them."""
        return tuple(u.parameter for u in self.undetermined)


@single_blas_thread
def calibrate_measurements(
    robot: Robot,
    data: MeasurementSet,
    reject_outliers: bool = True,
    outlier_threshold: float = DEFAULT_THRESHOLD,
    fix_unobservable: bool = True,
    strict: bool = False,
    axis_tolerance_mm: float = 1.0,
    force: bool = False,
    measurement: MeasurementModel | str | None = None,
) -> Calibration:
    """Check the data, register the instrument and identify the errors.

    ``measurement`` is the instrument's model (:mod:`identification.measurements`), by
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
    fit, and estimates beyond a real arm's errors after it (:mod:`identification.checks`);
    ``force`` accepts the latter two (with a warning).
    """
    if not (np.isfinite(outlier_threshold) and outlier_threshold > 0):
        raise ParameterError(f"the outlier threshold must be a positive number of robust standard "
                             f"deviations (4.5 by default), got {outlier_threshold}")
    em = ErrorModel(robot)
    if data.n_joints != em.n_joints:
        raise CalibrationError(
            f"{data.source}: {data.n_joints} joint columns, but the chain from the root to "
            f"{robot.tool_frame!r} has {em.n_joints} joints ({', '.join(em.joint_names)})"
        )
    model = measurement_model(measurement or data.measurement_kind)
    identifiable = analytical_elimination(em, model, axis_tolerance_mm)
    try:
        check_pose_count(len(data), identifiable.count, model.rows)
    except CalibrationError as err:
        raise err.at(data.source) from err
    log.info("checking %d rows of %s", len(data), data.source)
    warnings = check_measurements(em, data, strict, force)
    try:
        undetermined = undetermined_parameters(em, identifiable, data.q_rad, data)
    except CalibrationError as err:  # registration: points on a line, say
        raise err.at(data.source) from err
    if undetermined and (strict or not fix_unobservable):
        raise UnobservableError(data.source, undetermined)
    if undetermined:
        for u in undetermined:
            identifiable = identifiable.without([u.parameter], f"not determined by these data: {u.reason}")
        warnings.append(f"{data.source}: kept at nominal, not determined by these data: "
                        f"{_grouped(undetermined)}")
    if identifiable.count == 0:  # nothing left to fit (it crashed the solver)
        reasons = "; ".join(dict.fromkeys(u.reason for u in undetermined))
        raise CalibrationError(f"{data.source}: these data determine none of the {len(undetermined)} "
                               f"identifiable parameters ({reasons})")
    try:
        if not reject_outliers:
            result, _ = fit_data(em, data, model, identifiable)
            warnings += _conditioning_warnings(data.source, result)
            warnings += _plausibility(data.source, result, force)
            return Calibration(result, data, undetermined=undetermined, warnings=tuple(warnings))
        robust = robust_fit(em, data, model, identifiable, outlier_threshold)
    except CalibrationError as err:
        raise err.at(data.source) from err
    warnings += _conditioning_warnings(data.source, robust.result)
    warnings += _plausibility(data.source, robust.result, force)
    lines = data.lines or tuple(range(1, len(data) + 1))
    outliers = tuple(
        Outlier(i + 1, lines[i], d) for i, d in zip(robust.outliers, robust.outlier_distances_mm)
    )
    kept = tuple(Outlier(i + 1, lines[i], float(np.linalg.norm(robust.result.residuals[i])))
                 for i in robust.kept_candidates)
    if kept:
        warnings.append(f"{data.source}: {len(kept)} rows beyond the outlier threshold "
                        f"({robust.threshold_mm:.3g} {model.distance_unit}) were {robust.decision}")
    return Calibration(robust.result, data, outliers, robust.sigma_hat_mm, robust.threshold_mm,
                       undetermined, tuple(warnings), kept, robust.decision)


def _plausibility(source: str, result: CalibrationResult, force: bool) -> list[str]:
    """Refuse estimates beyond a real arm's errors (warn with ``force``), once converged."""
    found = implausible_estimates(result) if result.converged else []
    if found and not force:
        raise ImplausibleEstimateError(source, *found[0])
    return [f"{source}: accepted with --force: {name} = {value:.4g} {unit}, beyond a real arm's "
            f"errors ({bound:.4g} {unit})" for name, value, bound, unit in found]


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


def _likely_cause(calibration: Calibration) -> str:
    """The most likely reason a fit did not converge, for the message."""
    result = calibration.result
    em = result.error_model
    bound_mm = plausible_error_bounds(em)[0]
    if result.rms_residual_mm > bound_mm:
        return (f"the residuals are larger than any real arm's error ({bound_mm:.3g} mm, 5% of the "
                f"reach): the data may belong to another robot (pass its URDF with --urdf) or be in "
                "other units")
    if result.condition_number > 1e6:
        return (f"the poses determine some parameters very poorly (condition number "
                f"{result.condition_number:.3g}): measure more varied poses")
    return "the problem is very ill-conditioned; please report it with the data"


def position_errors(predicted_mm: np.ndarray, measured_mm: np.ndarray) -> dict[str, float]:
    """RMS and max of the per-pose distance, mm."""
    dist = np.linalg.norm(predicted_mm - measured_mm, axis=1)
    return {"rms_mm": float(np.sqrt(np.mean(dist**2))), "max_mm": float(dist.max())}


def calibration_report(robot: Robot, calibration: Calibration) -> dict:
    """The content of report.json (units in the key names or in ``unit``).

    The per-pose results are in the side file ``poses.csv`` (:func:`calibration_poses`),
    which ``poses.file`` names.
    """
    return _report_and_poses(robot, calibration)[0]


def calibration_poses(calibration: Calibration) -> PoseTable:
    """The per-pose results: the content of poses.csv (:mod:`identification.pose_table`)."""
    return _report_and_poses(calibration.result.error_model.robot, calibration)[1]


def _report_and_poses(robot: Robot, calibration: Calibration) -> tuple[dict, PoseTable]:
    result, data = calibration.result, calibration.data
    em = result.error_model
    nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
    nominal_registered = register_points(nominal, data.positions_mm).apply(nominal)
    before = position_errors(nominal_registered, data.positions_mm)
    outlier = np.zeros(len(data), bool)
    outlier[[o.row - 1 for o in calibration.outliers]] = True
    poses = PoseTable(
        row=np.arange(1, len(data) + 1),
        line=np.asarray(data.lines or range(1, len(data) + 1)),
        q_rad=data.q_rad, measured_mm=data.positions_mm,
        calibrated_mm=np.round(result.predict_mm(data.q_rad), 9),
        nominal_registered_mm=np.round(nominal_registered, 9), outlier=outlier,
    )
    unit = {name: ("mm" if ".trans" in name else "rad") for name in em.names}
    return {
        "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame, "joints": em.joint_names},
        "data": {"file": data.source, "n_rows": len(data)},
        "measurement": result.identifiable.measurement,
        "n_poses": result.n_poses,
        "outliers": [
            {"row": o.row, "line": o.line, "distance_mm": o.distance_mm} for o in calibration.outliers
        ],
        "outlier_rejection": {
            "enabled": calibration.threshold_mm is not None,
            "sigma_hat_mm": calibration.sigma_hat_mm,
            "threshold_mm": calibration.threshold_mm,
            "factor": (calibration.threshold_mm / calibration.sigma_hat_mm
                       if calibration.threshold_mm and calibration.sigma_hat_mm else None),
            "rule": "candidate: standardised distance to the robust fit > threshold_mm = "
                    "max(factor x sigma_hat_mm, Q3 + 2.5 IQR), sigma_hat_mm = median standardised "
                    "distance / 1.5382; left out only if the remaining poses determine every "
                    "parameter and the leave-one-out prediction error does not grow",
            "decision": calibration.outlier_decision,
            "candidates_kept": [{"row": o.row, "line": o.line, "distance_mm": o.distance_mm}
                                for o in calibration.kept_candidates],
        },
        "fixed_parameters": list(calibration.fixed),
        "undetermined": [{"parameter": u.parameter, "cause": u.cause, "reason": u.reason}
                         for u in calibration.undetermined],
        "warnings": list(calibration.warnings),
        "identifiable_parameters": list(result.identifiable.names),
        "eliminated": [
            {"parameter": e.parameter, "rule": e.rule,
             "absorbed_by": [{"parameter": n, "coefficient": c} for n, c in e.absorbed_by]}
            for e in result.identifiable.eliminated
        ],
        "estimates": {
            name: {"value": value, "std": std, "unit": unit[name]}
            for name, (value, std) in result.estimates.items()
        },
        "registration": {
            "rotation": result.registration.rotation.tolist(),
            "translation_mm": result.registration.translation_mm.tolist(),
        },
        "rms_residual_mm": result.rms_residual_mm,
        "max_residual_mm": result.max_residual_mm,
        "sigma_mm": result.sigma_mm,
        "nominal_registered_rms_mm": before["rms_mm"],
        "nominal_registered_max_mm": before["max_mm"],
        "condition_number": result.condition_number,
        "iterations": result.iterations,
        "converged": result.converged,
        "solver_message": result.message,
        "observability": {
            "singular_values": result.singular_values.tolist(),
            "indices": observability_indices(result.singular_values, result.n_poses),
            "definitions": INDEX_NAMES,
        },
        "poses": {
            "file": POSES_FILE,
            "n_rows": len(data),
            "columns": pose_columns(data.n_joints),
            "description": "one line per data row: its row (1-based) and file line, the joints "
                           "(rad), the measured, calibrated and registered nominal positions (mm, "
                           "instrument frame) and 1 for an outlier left out of the fit; residual = "
                           "measured - calibrated",
        },
    }, poses


@single_blas_thread
def write_calibration(
    out: str | Path, robot: Robot, calibration: Calibration, force: bool = False
) -> Path:
    """Write ``calibrated.urdf``, ``report.json``, ``poses.csv`` and ``nominal.urdf`` into ``out``,
    atomically (all of them or none).

    ``force`` replaces a previous output of ta40-calib only, never a directory that holds
    the data file or the URDF (:func:`identification.outputs.check_output_dir`).
    """
    result = calibration.result
    if not result.converged:
        raise CalibrationError(
            f"{calibration.data.source}: the solver did not converge ({result.message}); last RMS "
            f"residual {result.rms_residual_mm:.4g} mm; {_likely_cause(calibration)}. Nothing was written"
        )
    urdf_text = calibrated_urdf(result)
    content, poses = _report_and_poses(robot, calibration)
    report = json.dumps(content, indent=1)
    log.info("writing %s (%d poses)", out, len(poses))
    with atomic_output_dir(out, force, inputs=(calibration.data.source, robot.source)) as tmp:
        (tmp / "calibrated.urdf").write_text(urdf_text)
        (tmp / "nominal.urdf").write_text(robot.urdf or "")
        (tmp / "report.json").write_text(report + "\n")
        write_pose_table(tmp / POSES_FILE, poses)
    return Path(out)


@dataclass(frozen=True)
class Validation:
    n_poses: int
    before: dict[str, float]
    """Nominal model, best-fit registered on these data."""
    after: dict[str, float]
    """Calibrated URDF as written, no fitting."""


@single_blas_thread
def validate(calibrated: str | Path, data: MeasurementSet, nominal: Robot) -> Validation:
    """Position errors on held-out data before and after calibration.

    Refuses files that do not belong together: a calibrated URDF whose chain is not the
    nominal robot's, held-out data the nominal model cannot be this robot for (more than
    twice a real arm's largest error after best-fit registration), and a calibration that
    is more than ten times worse than the registered nominal model (another arm or another
    instrument set-up).
    """
    calibrated_robot = Robot.from_urdf(calibrated, nominal.tool_frame)
    em_after, em_before = ErrorModel(calibrated_robot), ErrorModel(nominal)
    if em_after.joint_names != em_before.joint_names:
        raise CalibrationError(
            f"{calibrated}: its chain to {nominal.tool_frame!r} has the joints "
            f"{', '.join(em_after.joint_names)}, but the nominal robot {nominal.source} has "
            f"{', '.join(em_before.joint_names)}: the files do not belong together"
        )
    if em_after.n_joints != data.n_joints:
        raise CalibrationError(
            f"{data.source}: {data.n_joints} joint columns, but {calibrated} has "
            f"{em_after.n_joints} joints in its chain"
        )
    after = em_after.positions_mm(np.zeros(em_after.n_parameters), data.q_rad)
    nominal_mm = em_before.positions_mm(np.zeros(em_before.n_parameters), data.q_rad)
    registered = register_points(nominal_mm, data.positions_mm).apply(nominal_mm)
    check = Validation(
        n_poses=len(data),
        before=position_errors(registered, data.positions_mm),
        after=position_errors(after, data.positions_mm),
    )
    bound = plausible_error_bounds(em_before)[0]
    if check.before["rms_mm"] > 2.0 * bound:
        raise CalibrationError(
            f"{data.source}: the nominal model of {nominal.source} misses these held-out points by "
            f"{check.before['rms_mm']:.4g} mm RMS after best-fit registration, more than twice any "
            f"real arm's error ({bound:.4g} mm): they may belong to another robot (--urdf) or be in "
            "other units (--length-unit)"
        )
    if check.after["rms_mm"] > 10.0 * check.before["rms_mm"] and check.after["rms_mm"] > 1.0:
        raise CalibrationError(
            f"{data.source}: after calibration the RMS error is {check.after['rms_mm']:.4g} mm, "
            f"against {check.before['rms_mm']:.4g} mm for the registered nominal model: the files "
            f"probably do not belong together (the calibration {calibrated}, the nominal robot and "
            "these held-out data must come from one arm and one instrument set-up)"
        )
    return check
