"""From files to a calibrated arm: the steps the command line runs, as a Python API.

    robot = load_robot()                                  # bundled TA-40, tool frame "tool"
    data = read_measurements("calib.csv", n_joints=6)     # rad, mm
    result = calibrate_measurements(robot, data)
    write_calibration("out", robot, data, result)         # calibrated.urdf, report.json
    check = validate("out/calibrated.urdf", read_measurements("valid.csv", 6), robot)

Defaults are the command line's: position measurement, analytical elimination with a
1 mm on-axis tolerance.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ta40_pin.errors import CalibrationError
from ta40_pin.robot import Robot, load_ta40

from .data import MeasurementSet
from .error_model import ErrorModel
from .estimation import CalibrationResult, calibrate, register_points
from .outputs import atomic_output_dir
from .redundancy import analytical_elimination
from .urdf_export import calibrated_urdf, fixed_tool_joint

__all__ = [
    "load_robot",
    "calibrate_measurements",
    "calibration_report",
    "write_calibration",
    "Validation",
    "validate",
    "position_errors",
]


def load_robot(urdf: str | Path | None = None, tool_frame: str | None = None) -> Robot:
    """The robot to calibrate: the bundled TA-40 unless a URDF is given.

    If the tool frame is not a link on a fixed joint (say, the flange link of the last
    joint), a link ``tool`` is added at its origin, so the calibrated URDF can carry
    the tool frame's errors.
    """
    if urdf is None:
        robot = load_ta40()
        if tool_frame in (None, "tool"):
            return robot
        return Robot(robot.model, tool_frame, robot.source, robot.urdf)
    robot = Robot.from_urdf(urdf, tool_frame or "tool")
    if fixed_tool_joint(robot) is not None:
        return robot
    return robot.with_tool(robot.tool_frame, pin.SE3.Identity(), "tool")


def calibrate_measurements(
    robot: Robot, data: MeasurementSet, axis_tolerance_mm: float = 1.0
) -> CalibrationResult:
    """Register the instrument and identify the errors from position measurements."""
    em = ErrorModel(robot)
    if data.n_joints != em.n_joints:
        raise CalibrationError(
            f"{data.source}: {data.n_joints} joint columns, but the chain from the root to "
            f"{robot.tool_frame!r} has {em.n_joints} joints ({', '.join(em.joint_names)})"
        )
    identifiable = analytical_elimination(em, "position", axis_tolerance_mm)
    try:
        return calibrate(em, data.q_rad, data.positions_mm, identifiable)
    except CalibrationError as err:
        raise CalibrationError(f"{data.source}: {err}") from err


def position_errors(predicted_mm: np.ndarray, measured_mm: np.ndarray) -> dict[str, float]:
    """RMS and max of the per-pose distance, mm."""
    dist = np.linalg.norm(predicted_mm - measured_mm, axis=1)
    return {"rms_mm": float(np.sqrt(np.mean(dist**2))), "max_mm": float(dist.max())}


def calibration_report(robot: Robot, data: MeasurementSet, result: CalibrationResult) -> dict:
    """The content of report.json (units in the key names or in ``unit``)."""
    em = result.error_model
    nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
    before = position_errors(register_points(nominal, data.positions_mm).apply(nominal), data.positions_mm)
    unit = {name: ("mm" if ".trans" in name else "rad") for name in em.names}
    return {
        "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame, "joints": em.joint_names},
        "data": {"file": data.source, "n_poses": len(data)},
        "measurement": result.identifiable.measurement,
        "n_poses": result.n_poses,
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
        "residuals_mm": np.round(result.residuals_mm, 9).tolist(),
    }


def write_calibration(
    out: str | Path, robot: Robot, data: MeasurementSet, result: CalibrationResult, force: bool = False
) -> Path:
    """Write ``calibrated.urdf``, ``report.json`` and ``nominal.urdf`` into ``out``, atomically."""
    if not result.converged:
        raise CalibrationError(
            f"the solver did not converge ({result.message}); last RMS residual "
            f"{result.rms_residual_mm:.4g} mm. Nothing was written"
        )
    urdf_text = calibrated_urdf(result)
    report = json.dumps(calibration_report(robot, data, result), indent=1)
    with atomic_output_dir(out, force) as tmp:
        (tmp / "calibrated.urdf").write_text(urdf_text)
        (tmp / "nominal.urdf").write_text(robot.urdf or "")
        (tmp / "report.json").write_text(report + "\n")
    return Path(out)


@dataclass(frozen=True)
class Validation:
    n_poses: int
    before: dict[str, float]
    """Nominal model, best-fit registered on these data."""
    after: dict[str, float]
    """Calibrated URDF as written, no fitting."""


def validate(calibrated: str | Path, data: MeasurementSet, nominal: Robot) -> Validation:
    """Position errors on held-out data before and after calibration."""
    calibrated_robot = Robot.from_urdf(calibrated, nominal.tool_frame)
    em_after = ErrorModel(calibrated_robot)
    if em_after.n_joints != data.n_joints:
        raise CalibrationError(
            f"{data.source}: {data.n_joints} joint columns, but {calibrated} has "
            f"{em_after.n_joints} joints in its chain"
        )
    after = em_after.positions_mm(np.zeros(em_after.n_parameters), data.q_rad)
    em_before = ErrorModel(nominal)
    nominal_mm = em_before.positions_mm(np.zeros(em_before.n_parameters), data.q_rad)
    registered = register_points(nominal_mm, data.positions_mm).apply(nominal_mm)
    return Validation(
        n_poses=len(data),
        before=position_errors(registered, data.positions_mm),
        after=position_errors(after, data.positions_mm),
    )
