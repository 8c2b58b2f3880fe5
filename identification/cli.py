"""The ``ta40-calib`` command line.

It sits on top of both packages and is the only place that talks to people: one line
on a user error (exit status 2), never a traceback for bad input. Heavy modules are
imported inside each command so that start-up stays short.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from ta40_pin.errors import CalibrationError, ParameterError

if TYPE_CHECKING:
    from identification.checks import TargetSet
    from identification.data import JointTable, MeasurementSet
    from identification.error_model import ErrorModel
    from identification.measurements import MeasurementModel
    from identification.models import Payload
    from identification.record import CalibrationRecord
    from identification.simulation import SimulatedExperiment
    from identification.urdf_gap import UrdfGap
    from identification.validation import Validation
    from identification.workflow import Calibration
    from ta40_pin.robot import Robot

__all__ = ["main"]


def _cmd_verify(args: argparse.Namespace) -> int:
    from ta40_pin import appendix_a
    from ta40_pin.verify import verify

    result = verify(args.configurations, args.seed, corrected=args.corrected)
    # The corrected forms, checked in the same run at the same configurations.
    fixed = result if args.corrected else verify(args.configurations, args.seed, corrected=True,
                                                  check_fd=False)
    fixed_error = {e.label: e.max_abs_error for e in fixed.entries}
    if args.json:
        report = result.to_dict()
        report["corrected_forms"] = {
            "all_agree": not fixed.disagreeing,
            "max_abs_error": {label: fixed_error[label] for label in appendix_a.CORRECTED},
        }
        print(json.dumps(report, indent=1))
        return 0
    kind = "corrected" if result.corrected else "printed"
    print(
        f"Appendix A ({kind}) against Pinocchio at {result.n_configurations} random "
        f"configurations (seed {result.seed}), tolerance 1e-9 mm"
    )
    bad = result.disagreeing
    print(f"{len(result.entries) - len(bad)} of {len(result.entries)} entries agree.")
    if bad:
        print(f"\n{'entry':<11} {'max |error|':>13}  {'corrected form':>15}")
        for entry in bad:
            fix = f"{fixed_error[entry.label]:15.2g}" if entry.label in appendix_a.CORRECTED else (
                "  no correction")
            print(f"{entry.label:<11} {entry.max_abs_error:13.6g}  {fix}")
    print(f"Corrected closed forms: {len(fixed.entries) - len(fixed.disagreeing)} of "
          f"{len(fixed.entries)} entries agree.")
    if appendix_a.TRANSCRIPTION_REPAIRS:
        print(
            "\nRead with one closing parenthesis added at the end (unbalanced as printed): "
            + ", ".join(appendix_a.TRANSCRIPTION_REPAIRS)
        )
    print("\nColumns of the identification Jacobian (frame: errors in printed order):")
    for frame in range(7):
        cols = [m for m in result.column_map if m.frame == frame]
        desc = ", ".join(f"{m.col}={m.error}{'*' if m.tied else ''}" for m in cols)
        print(f"  frame {frame}: {desc}")
    print("  * the same sensitivity as another error; placed by the block order")
    print(
        "\nSensitivities vs finite differences of the exactly perturbed model: "
        f"max gap {result.sensitivity_fd_max_error:.2g} mm per unit error"
    )
    return 0


def _cmd_parameters(args: argparse.Namespace) -> int:
    from .error_model import ErrorModel
    from .measurements import measurement_model
    from .redundancy import analytical_elimination, numerical_elimination, rank_difference
    from .workflow import load_robot

    em = ErrorModel(load_robot(args.urdf, args.tool_frame))
    options: dict = {"count": args.reflectors} if args.measurement == "reflectors" else {}
    if args.measurement == "planes":
        options = {"plane_ids": tuple(range(args.planes))}
    if args.measurement == "camera":
        options = {"count": args.reflectors}
    model = measurement_model(args.measurement, **options)
    rules = analytical_elimination(em, model, args.axis_tolerance_mm)
    numeric = numerical_elimination(em, model, n_poses=200, seed=0)
    why = rank_difference(em, rules, numeric, args.axis_tolerance_mm)
    instrument = list(model.instrument_layout.names)
    beyond_point: list[str] = []
    if instrument:
        point = analytical_elimination(em, "point", args.axis_tolerance_mm)
        beyond_point = [name for name in rules.names if name not in point.names]
    if args.json:
        print(json.dumps({
            "measurement": args.measurement,
            "identifiable_parameters": list(rules.names),
            "count": rules.count,
            "numerical_rank": numeric.count,
            "rank_difference": why,
            "instrument_parameters": instrument,
            "identified_beyond_a_point": beyond_point,
            "eliminated": [{"parameter": e.parameter, "rule": e.rule,
                            "absorbed_by": dict(e.absorbed_by)} for e in rules.eliminated],
        }, indent=1))
        return 0
    print(f"{em.robot.source}, tool frame {em.robot.tool_frame!r}, {args.measurement} measurement:")
    print(f"{rules.count} of {em.n_parameters} parameters are identifiable "
          f"(numerical rank of the scaled Jacobian over 200 random poses: {numeric.count})")
    if why:
        print(f"the two differ: {why}")
    print("kept: " + ", ".join(rules.names))
    if instrument:
        print(f"and the instrument's own {len(instrument)}: " + ", ".join(instrument))
    if args.measurement == "reflectors":
        print(f"{args.reflectors} reflectors: the tool frame's orientation is measured through their "
              f"offsets (frame{em.n_joints}'s errors move into them); identified beyond a single point: "
              + (", ".join(beyond_point) or "none"))
    print("eliminated:")
    for e in rules.eliminated:
        into = ", ".join(f"{c:+.4g} {n}" for n, c in e.absorbed_by)
        print(f"  {e.parameter:<16} {e.rule}" + (f" [= {into}]" if into else ""))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from .outputs import check_output_dir, check_output_file
    from .record import CalibrationRecord
    from .report import REPORT_DIR, SCENE, write_report
    from .scene import write_scene_html

    out = check_output_dir(Path(args.dir) / REPORT_DIR, args.force)
    scene = check_output_file(Path(args.dir) / SCENE, force=True, own=(Path(args.dir) / SCENE,))
    record = CalibrationRecord.read(args.dir, args.accept_modified)  # a bad directory fails before any write
    if args.force or not scene.exists():  # the report embeds the 3D scene: export it first
        written = write_scene_html(record, scene)
        print(f"wrote {written.path} (the 3D scene)")
    page = write_report(record, out, force=args.force, scene=scene)
    print(f"wrote {page} (open it in a browser)")
    return 0


def _cmd_make_urdf(args: argparse.Namespace) -> int:
    from ta40_pin.dh import TA40_DH
    from ta40_pin.urdf_gen import TA40_URDF_PATH, dh_to_urdf

    from .outputs import write_output_file

    out = write_output_file(args.out or TA40_URDF_PATH, dh_to_urdf(TA40_DH), force=args.force,
                            own=(TA40_URDF_PATH,))
    print(f"wrote {out}")
    return 0


def _whole_number(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum`` and, for a size, <= ``maximum``: a size is
    refused in one line before anything is allocated, not after the machine's memory."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text[:40]!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be at most {maximum:,}, got {value:,}")
        return value

    return parse


def _non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


MAX_POSES = 1_000_000
"""The most poses simulate and demo make (calibrate is measured on 600,000)."""

MAX_CONFIGURATIONS = 100_000
"""The most random configurations verify and export-dh check at (10^8 took 17 GB)."""


def _seed_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=_whole_number(0), default=0,
                   help="seed of the random numbers; the same seed gives the same output (default 0)")


def _simulation_args(p: argparse.ArgumentParser) -> None:
    _robot_args(p)
    p.add_argument("--poses", type=_whole_number(1, MAX_POSES), default=100,
                   help=f"calibration poses (default 100, at most {MAX_POSES:,})")
    p.add_argument("--heldout", type=_whole_number(1, MAX_POSES), default=100,
                   help=f"held-out poses (default 100, at most {MAX_POSES:,})")
    p.add_argument("--noise-mm", type=_in_range(0.0, NOISE_RANGES["mm"][1], "mm"), default=0.05,
                   help="measurement noise (standard deviation per coordinate), mm (0 to 100; default 0.05)")
    p.add_argument("--measurement", choices=("point", "pose"), default="point",
                   help="what the simulated instrument measures: the tool point, or the tool frame's "
                        "full pose (default point)")
    p.add_argument("--rotation-noise-deg", type=_in_range(0.0, NOISE_RANGES["deg"][1], "deg"), default=0.01,
                   help="orientation noise per axis of a pose measurement, deg (0 to 10; default 0.01)")
    _seed_arg(p)


def _noise_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml", action="append",
                   help="the camera's intrinsics for pixel data (header u1,v1,...): an OpenCV / ROS "
                        "camera_info YAML (K, D with plumb_bob, width, height); twice for two cameras "
                        "(camera 2's columns u1_cam2,v1_cam2,...), camera 1's first")
    p.add_argument("--pixel-noise-px", type=_noise("px"), default=0.5,
                   help="stated pixel noise of a camera, px per coordinate: the weight of its rows "
                        "(0.001 to 100; default 0.5)")
    p.add_argument("--measurement", choices=("point", "pose", "reflectors", "planes", "camera"),
                   help="what the file measures (default: what its header says: x,y,z a point; "
                        "x,y,z,qx,qy,qz,qw a pose; x1,y1,z1,x2,... several reflectors; plane: touches "
                        "of planes); 'point' reads only the positions of a pose file")
    p.add_argument("--noise-model", metavar="SPEC",
                   help="per-reading noise of the tracker, e.g. tracker:radial_mm=0.01,angular_urad=5 "
                        "(radial noise along the beam, angular noise across it growing with range): "
                        "readings are weighted by it, in the fit, its uncertainty and the outlier "
                        "test (radial_mm 0.0001 to 100, angular_urad 0.01 to 1e5; default: equal weights, "
                        "the noise estimated from the residuals)")
    p.add_argument("--position-noise-mm", type=_noise("mm"), default=0.05,
                   help="stated position noise of a pose measurement, mm: the weight of its position "
                        "rows (0.0001 to 100; default 0.05; a point measurement estimates its own)")
    p.add_argument("--rotation-noise-deg", type=_noise("deg"), default=0.01,
                   help="stated orientation noise of a pose measurement, deg: the weight of its "
                        "orientation rows (0.0001 to 10; default 0.01)")


def _measurement_for(args: argparse.Namespace, em: ErrorModel, data: MeasurementSet) -> MeasurementModel:
    """The measurement model of ``data`` (its header, or --measurement), with the stated noise."""
    import math

    from .measurements import measurement_for, parse_noise_model

    kind = args.measurement or data.measurement_kind
    noise = None if args.noise_model is None else parse_noise_model(args.noise_model)
    if kind == "pose":
        if noise is not None:
            raise ParameterError("--noise-model is for point and reflector readings; a pose's noise is "
                                 "--position-noise-mm and --rotation-noise-deg")
        return measurement_for(em, data, "pose", position_noise_mm=args.position_noise_mm,
                               rotation_noise_rad=math.radians(args.rotation_noise_deg))
    if kind == "camera":
        if args.camera is None:
            raise ParameterError(f"{data.source}: pixel data need the camera's intrinsics: pass --camera "
                                 "camera_info.yaml")
        from .measurements import read_camera_info

        if len(args.camera) > 2:
            raise ParameterError(f"--camera is given {len(args.camera)} times: at most two cameras are read")
        cameras = [read_camera_info(path) for path in args.camera]
        return measurement_for(em, data, kind, intrinsics=cameras[0], pixel_noise_px=args.pixel_noise_px,
                               second=cameras[1] if len(cameras) == 2 else None)
    if kind == "planes":
        if noise is not None:
            raise ParameterError("--noise-model is for point and reflector readings, not plane touches")
        return measurement_for(em, data, kind)
    return measurement_for(em, data, kind, noise=noise)


def check_input(em: ErrorModel, data: MeasurementSet | JointTable | TargetSet, strict: bool = False,
                force: bool = False) -> None:
    """Every command's input policy (:func:`identification.checks.check_input`): refuse, or
    print its warnings on stderr."""
    from .checks import check_input as check

    for warning in check(em, data, strict, force):
        print(f"warning: {warning}", file=sys.stderr)


NOISE_RANGES = {"mm": (1e-4, 100.0), "deg": (1e-4, 10.0), "px": (1e-3, 100.0)}
"""The stated noise an option may give, by unit: outside, the fit's weights are absurd (a
rotation noise of 1e-6 deg kept every translation at nominal and wrote a calibration 36x worse)."""


def _noise(unit: str) -> Callable[[str], float]:
    """An argparse type: a stated noise in ``unit``, within NOISE_RANGES."""
    return _in_range(*NOISE_RANGES[unit], unit)


PAYLOAD_RANGE_KG = (0.0, 1e5)
"""A payload option's range, as a file's payload_kg column (identification.checks.MAX_PAYLOAD_KG)."""


def _in_range(low: float, high: float, unit: str) -> Callable[[str], float]:
    """An argparse type: a number from ``low`` to ``high`` ``unit``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be between {low:g} and {high:g} {unit}, got {text}")
        return value

    return parse


def _positive_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _robot_args(p: argparse.ArgumentParser, urdf_default: str = "the bundled TA-40",
                tool_frame_default: str = "tool") -> None:
    p.add_argument("--urdf", help=f"robot URDF (default: {urdf_default})")
    p.add_argument("--tool-frame", help=f"frame whose position is measured (default: {tool_frame_default})")


def _json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout (for scripts) instead of the text lines")


def _angle_unit_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--angle-unit", choices=("rad", "deg"), default="rad",
                   help="unit of the joint columns (default rad)")


def _unit_args(p: argparse.ArgumentParser) -> None:
    _angle_unit_arg(p)
    p.add_argument("--length-unit", choices=("mm", "cm", "dm", "m", "in"), default="mm",
                   help="unit of the x, y, z columns and of prismatic joint columns (default mm)")


CALIBRATION_FILES = ("calibrated.urdf", "nominal.urdf", "report.json", "poses.csv", "model.json")
DH_FILE = "ta40_calibrated_dh.urdf"
"""Written beside them for the TA-40 (identification.dh_export.DH_URDF)."""


def _written(out: Path) -> list[str]:
    """The files a calibration wrote into ``out``: CALIBRATION_FILES, and the DH-offset URDF of a TA-40."""
    return [str(out / name) for name in (*CALIBRATION_FILES, DH_FILE) if (out / name).exists()]


def _warn(calibration: Calibration, *more: str | None) -> None:
    for warning in (*calibration.warnings, *more):
        if warning:
            print(f"warning: {warning}", file=sys.stderr)


def _calibration_summary(record: CalibrationRecord, out: Path | None) -> dict:
    """What --json prints for a calibration: report.json's headline numbers, and the files."""
    report = record.to_dict()
    keys = ("n_poses", "fixed_parameters", "outliers", "warnings", "rms_residual_mm", "max_residual_mm",
            "sigma", "sigma_unit", "sigma_mm", "nominal_registered_rms_mm", "condition_number", "iterations",
            "converged")
    return {
        "files": _written(out) if out is not None else [],
        "data": report["data"],
        "identifiable": len(record.identifiable),
        "n_parameters": len(record.identifiable) + len(record.eliminated),
        "model": report["model"],
        **{key: report[key] for key in keys},
    }


def _print_calibration(calibration: Calibration, out: Path | None) -> None:
    """The text summary of a calibration; ``out`` None: its files are not kept."""
    if calibration.fixed:
        print(f"kept at nominal (not determined by these data): {', '.join(calibration.fixed)}")
    unit = calibration.result.measurement.distance_unit
    if calibration.threshold_mm is None:
        print("outlier rejection off")
    elif calibration.kept_candidates:
        print(f"{len(calibration.kept_candidates)} rows beyond the outlier threshold "
              f"({calibration.threshold_mm:.3g} {unit}) {calibration.outlier_decision}")
    elif calibration.outliers:
        sigma_hat_mm = calibration.sigma_hat_mm
        assert sigma_hat_mm is not None  # the robust fit sets it with the threshold
        rows = ", ".join(f"row {o.row} ({o.distance_mm:.3g} {unit})" for o in calibration.outliers[:10])
        more = " ..." if len(calibration.outliers) > 10 else ""
        print(f"{len(calibration.outliers)} outliers left out: {rows}{more}; threshold "
              f"{calibration.threshold_mm:.3g} {unit} = "
              f"{calibration.threshold_mm / sigma_hat_mm:.3g} x robust sigma "
              f"{calibration.sigma_hat_mm:.3g} {unit}")
    else:
        print(f"no outliers (threshold {calibration.threshold_mm:.3g} {unit})")
    result = calibration.result
    ident = result.identifiable
    selection = calibration.selection
    if selection is not None:
        cells = [f"{c.name} {c.cv_rms:.4f}+-{c.cv_se:.4f} {selection.unit} ({c.n_parameters} parameters)"
                 if not c.skipped else f"{c.name} skipped ({c.skipped})" for c in selection.candidates]
        print(f"model: {selection.chosen}, by {selection.folds}-fold cross-validation "
              f"(CV RMS: {'; '.join(cells)}): {selection.reason}")
    else:
        print(f"model: {calibration.requested_model}")
    print(f"identifiable parameters: {ident.count} of {result.error_model.n_parameters} "
          f"({len(ident.eliminated)} eliminated by the structure rules and the rank of the joint terms)")
    initial = calibration.initial
    if initial is not None:
        joints = ", ".join(f"q{c.joint + 1}" for c in initial.circles)
        kept = ", ".join(f"q{j + 1}" for j in initial.without_circle)
        print(f"initial estimate: circle point analysis of {initial.source} (axes of {joints}"
              f"{'; ' + kept + ' without a usable circle, from the points alone' if kept else ''}), "
              f"RMS {initial.circle_rms_mm:.4f} mm on its points; it starts {initial.data_rms_mm:.4g} mm "
              f"from the data, the registered nominal arm {initial.nominal_rms_mm:.4g} mm")
    state = "converged" if result.converged else "did NOT converge"
    px = result.measurement.reading_size == 2  # a camera: residuals in pixels
    unit = "px" if px else "mm"
    position = "" if len(result.measurement.position_rows) == result.measurement.rows else "position "
    if px or not result.measurement.position_rows:
        position = ""
    print(f"calibration: {result.n_poses} poses, {state} after {result.iterations} iterations; "
          f"RMS {position}residual {_fixed(result.rms_residual_mm)} {unit}, "
          f"max {_fixed(result.max_residual_mm)} {unit}, "
          f"sigma {_fixed(result.sigma_mm)} {unit}, condition number {result.condition_number:.3g}")
    if result.instrument.size and not px:
        names = result.measurement.instrument_layout.names
        more = ", ..." if len(names) > 3 else ""
        print(f"instrument parameters: {len(names)} ({', '.join(names[:3])}{more}), "
              "in report.json's instrument_estimates")
    if out is not None:
        *first, last = _written(out)
        print(f"wrote {', '.join(first)} and {last}")


def _fixed(value: float) -> str:
    """Four decimals where they are the significant digits (1e-3..1e4), else four significant
    digits: a sigma of 1e300 is not 300 digits long."""
    return f"{value:.4f}" if 1e-3 <= abs(value) < 1e4 else f"{value:.4g}"


def _print_validation(check: Validation) -> None:
    from .validation import COMPARED

    unit = check.unit

    def errors(stats: dict[str, float]) -> str:
        text = f"RMS {stats[f'rms_{unit}']:.4f} {unit}, max {stats[f'max_{unit}']:.4f} {unit}"
        if "rms_deg" in stats:  # a pose's orientation
            text += f", orientation RMS {stats['rms_deg']:.4f} deg, max {stats['max_deg']:.4f} deg"
        return text

    if check.measurement == "point":
        print(f"held-out ({check.n_poses} poses): before (nominal, registered) {errors(check.before)}; "
              f"after {_validated_models(check)}")
        return
    readings = "" if check.n_readings in (None, check.n_poses) else f", {check.n_readings} readings"
    print(f"held-out {COMPARED[check.measurement]} ({check.n_poses} poses{readings}; {unit}): before "
          f"(nominal arm, instrument fitted to these data) {errors(check.before)}; after ({check.model} "
          f"model, calibrated instrument) {errors(check.after)}")


def _validated_models(check: Validation) -> str:
    """Each figure of a tool-point validation with the model it is: the complete model of
    model.json, or the calibrated URDF alone (geometric errors only); the evaluated one first."""
    def figure(what: str, stats: dict[str, float] | None) -> str | None:
        return None if stats is None else f"{what} RMS {stats['rms_mm']:.4f} mm, max {stats['max_mm']:.4f} mm"

    name = f"{check.model} " if check.evaluated == "model.json" else ""
    complete = figure(f"complete {name}model (model.json)", check.after_complete)
    urdf = figure("calibrated URDF alone (geometric errors only)", check.after_urdf)
    first, second = (complete, urdf) if check.evaluated == "model.json" else (urdf, complete)
    return "; ".join(text for text in (first, second) if text is not None)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .data import read_measurements
    from .error_model import ErrorModel
    from .outputs import check_output_dir
    from .record import CalibrationRecord
    from .urdf_gap import urdf_gap, urdf_gap_warning
    from .workflow import calibrate_measurements, load_robot

    inputs = (args.data, args.urdf, args.circles)
    out = check_output_dir(args.out, args.force, inputs=inputs)  # before any work
    robot = load_robot(args.urdf, args.tool_frame)
    em = ErrorModel(robot)
    data = read_measurements(args.data, em.n_joints, args.angle_unit, args.length_unit, em.joint_types)
    circles = None
    if args.initial == "axes" or args.circles is not None:
        circles = data if args.circles is None else read_measurements(
            args.circles, em.n_joints, args.angle_unit, args.length_unit, em.joint_types)
    calibration = calibrate_measurements(
        robot, data, reject_outliers=not args.no_outlier_rejection,
        outlier_threshold=args.outlier_threshold, strict=args.strict, force=args.force,
        measurement=_measurement_for(args, em, data), model=args.model, payload=_payload(args),
        masses=args.masses, cv_folds=args.cv_folds,
        lumped_masses_kg=None if args.lumped_masses_kg is None else tuple(args.lumped_masses_kg),
        circles=circles)
    record = CalibrationRecord.from_calibration(robot, calibration)
    record.write(out, force=args.force)
    gap = urdf_gap(record)
    gap_warning = urdf_gap_warning(gap)
    _warn(calibration, gap_warning)
    if args.json:
        print(json.dumps({"out": str(out), **_calibration_summary(record, out), "urdf_gap": _gap_json(gap)},
                         indent=1))
    else:
        _print_calibration(calibration, out)
        if gap is not None and gap_warning is None:
            print(gap.describe())
    return 0


def _gap_json(gap: UrdfGap | None) -> dict | None:
    """calibrated.urdf against the complete model (identification.urdf_gap), for --json."""
    if gap is None:
        return None
    return {"model": gap.model, "rms_mm": gap.rms_mm, "max_mm": gap.max_mm, "n_poses": gap.n_poses,
            "noise_mm": gap.noise_mm, "beyond_noise": gap.beyond_noise}


def _payload(args: argparse.Namespace) -> Payload:
    from .models import Payload

    return Payload(args.payload_kg, tuple(args.payload_com_m))


MODEL_CHOICES = ("geometric", "compliance", "harmonic1", "harmonic", "full", "coupled", "generalized", "auto",
                 "geometric+gp", "compliance+gp", "harmonic1+gp", "harmonic+gp", "full+gp", "coupled+gp")
"""identification.models.MODELS, OTHER_MODELS, auto and GP_MODELS, spelled out: importing the
models loads Pinocchio."""


def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=MODEL_CHOICES, default="auto",
                   help="error model: geometric errors only; + gravity compliance per joint; + first "
                        "(harmonic1) or first and second (harmonic) harmonics of each joint angle; full: "
                        "compliance and harmonics; coupled: harmonics and joint couplings 2-3, 5-6 (a "
                        "cable differential's); generalized: Meggiolaro's, each frame's errors linear in "
                        "the wrench it carries (slower, for comparison); auto (default): the smallest of "
                        "geometric..full that k-fold cross-validation does not find beaten, never worse "
                        "than geometric on it, then with a Gaussian process over its residual (+gp, tool "
                        "points only) if that cross-validates better by more than its standard error")
    p.add_argument("--cv-folds", type=_whole_number(2, 100), default=5, metavar="K",
                   help="folds of the cross-validation of --model auto (default 5, at most 100)")
    p.add_argument("--masses", choices=("auto", "urdf", "lumped"), default="auto",
                   help="masses behind the gravity torques: the URDF's inertias, or 1 kg at each link's "
                        "origin (lumped); auto: the URDF's when its chain weighs >= 1 kg")
    p.add_argument("--lumped-masses-kg", type=_non_negative, nargs="+", metavar="KG",
                   help="with lumped masses: one mass per chain joint, at its link's origin (default 1 kg "
                        "each: the compliances absorb the scale, not the distribution)")
    p.add_argument("--payload-kg", type=_in_range(*PAYLOAD_RANGE_KG, "kg"), default=0.0,
                   help="mass on the tool when the data have no payload_kg column (0 to 1e5; default 0)")
    p.add_argument("--payload-com-m", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="the payload's centre of mass in the tool frame, m (default 0 0 0)")


def _nominal_for(calibrated: Path, urdf: str | None, tool_frame: str | None) -> Robot:
    """The nominal robot of a calibration: --urdf, else nominal.urdf and report.json beside it."""
    from .validation import nominal_beside
    from .workflow import load_robot

    if urdf is not None:
        return load_robot(urdf, tool_frame)
    return nominal_beside(calibrated, tool_frame)  # report.json read as every command reads it


def _same_chain(calibrated: Path, em: ErrorModel) -> bool:
    """Whether the calibrated URDF's chain to the tool frame is the nominal robot's (``em``)."""
    from ta40_pin.robot import Robot

    from .error_model import ErrorModel

    try:
        return ErrorModel(Robot.from_urdf(calibrated, em.robot.tool_frame)).joint_names == em.joint_names
    except CalibrationError:  # a file that cannot be read: validate says so
        return False


def _cmd_validate(args: argparse.Namespace) -> int:
    from .data import read_measurements
    from .error_model import ErrorModel
    from .measurements import read_camera_info
    from .record import REPORT_JSON, check_directory
    from .validation import validate

    calibrated = Path(args.calibrated)
    if calibrated.is_dir():  # the calibration directory itself
        calibrated = calibrated / "calibrated.urdf"
    if (calibrated.parent / REPORT_JSON).exists():  # its files belong together before any is used
        check_directory(calibrated.parent, args.accept_modified)
    nominal = _nominal_for(calibrated, args.urdf, args.tool_frame)
    em = ErrorModel(nominal)
    data = read_measurements(args.heldout, em.n_joints, args.angle_unit, args.length_unit, em.joint_types)
    if _same_chain(calibrated, em):  # else validate names both files, which do not belong together
        check_input(em, data, args.strict)
    cameras = [read_camera_info(path) for path in args.camera or ()]
    check = validate(args.calibrated, data, nominal, cameras, args.accept_modified)  # a directory, or a URDF
    if args.json:
        units = {"unit": check.unit, **({"orientation_unit": "deg"} if check.measurement == "pose" else {})}
        print(json.dumps({"n_poses": check.n_poses, "measurement": check.measurement, **units,
                          "n_readings": check.n_readings, "model": check.model, "before": check.before,
                          "after": check.after, "after_urdf": check.after_urdf, "evaluated": check.evaluated,
                          "after_complete": check.after_complete}))
    else:
        _print_validation(check)
    return 0


def _write_simulation(out: Path, robot: Robot, experiment: SimulatedExperiment, force: bool) -> dict:
    """Write the simulation into ``out``; return what --json says."""
    from .simulation import CIRCLES_FILE, SIMULATION_FILES

    experiment.write(out, robot, force)
    names = SIMULATION_FILES + ((CIRCLES_FILE,) if experiment.circles is not None else ())
    return {"files": [str(out / name) for name in names],
            "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame},
            "n_poses": len(experiment.calibration), "n_heldout": len(experiment.heldout),
            "noise_mm": experiment.noise_mm, "seed": experiment.seed}


def _simulate(args: argparse.Namespace) -> tuple[Robot, SimulatedExperiment]:
    from .error_model import ErrorModel
    from .simulation import simulate
    from .workflow import load_robot

    robot = load_robot(args.urdf, args.tool_frame)
    experiment = simulate(ErrorModel(robot), args.poses, args.heldout, args.noise_mm, args.seed,
                          measurement=args.measurement, rotation_noise_deg=args.rotation_noise_deg,
                          deflection_mm=getattr(args, "deflection_mm", 0.0),
                          harmonic_mrad=getattr(args, "harmonic_mrad", 0.0),
                          circle_points=getattr(args, "circle_points", 0))
    return robot, experiment


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .outputs import check_output_dir
    from .simulation import CIRCLES_FILE

    out = check_output_dir(args.out, args.force, inputs=(args.urdf,))
    robot, experiment = _simulate(args)
    written = _write_simulation(out, robot, experiment, args.force)
    if args.json:
        print(json.dumps({"out": str(out), **written}, indent=1))
        return 0
    circles = experiment.circles
    circles_text = "" if circles is None else f", {out / CIRCLES_FILE} ({len(circles)} points)"
    print(f"wrote {out / 'calibration.csv'} ({len(experiment.calibration)} poses), "
          f"{out / 'heldout.csv'} ({len(experiment.heldout)} poses){circles_text} and {out / 'truth.json'}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    import tempfile

    from .outputs import check_output_dir

    if args.out is None:  # the files live as long as the command: no folder left per run
        with tempfile.TemporaryDirectory(prefix="ta40-demo-") as scratch:
            summary = _run_demo(args, Path(scratch), keep=False)
        if not args.json:
            print("the demo's files were in a temporary directory, now removed; "
                  "pass --out DIR to keep them")
    else:
        for part in ("data", "calibration"):
            check_output_dir(Path(args.out) / part, args.force, inputs=(args.urdf,))
        summary = _run_demo(args, Path(args.out), keep=True)
    if args.json:
        print(json.dumps(summary, indent=1))
    return 0


def _run_demo(args: argparse.Namespace, out: Path, keep: bool) -> dict:
    """Simulate into out/data, calibrate into out/calibration, validate; print (unless --json)
    and return the summary."""
    import numpy as np

    from .data import read_measurements
    from .metrics import rms
    from .record import CalibrationRecord
    from .validation import validate
    from .workflow import calibrate_measurements

    robot, experiment = _simulate(args)
    distance_m = float(np.linalg.norm(experiment.instrument.translation_mm) / 1e3)
    if not args.json:
        print(f"{robot.source} ({robot.tool_frame}): a random arm with errors of about 1 mm and 0.2 deg "
              f"on every frame, seen by an instrument {distance_m:.2f} m away, noise {args.noise_mm} mm")
    simulation = _write_simulation(out / "data", robot, experiment, args.force)
    data = read_measurements(out / "data" / "calibration.csv", experiment.calibration.n_joints)
    calibration = calibrate_measurements(robot, data, model="geometric")  # the demo's arm is geometric
    record = CalibrationRecord.from_calibration(robot, calibration)
    record.write(out / "calibration", force=args.force)
    _warn(calibration)
    result = calibration.result
    heldout = read_measurements(out / "data" / "heldout.csv", experiment.heldout.n_joints)
    check = validate(record, heldout, robot)
    truth_rms_mm = rms(result.predict_mm(heldout.q_rad) - experiment.heldout_true_mm)
    predicted_rms_mm = result.predicted_rms_mm(heldout.q_rad, args.noise_mm)
    if not args.json:
        _print_calibration(calibration, out / "calibration" if keep else None)
        _print_validation(check)
        print(f"against the true arm: RMS {truth_rms_mm:.4f} mm; Cramer-Rao "
              f"prediction {predicted_rms_mm:.4f} mm")
    return {
        "out": str(out) if keep else None,
        "instrument_distance_m": distance_m,
        "simulation": {**simulation, "files": simulation["files"] if keep else []},
        "calibration": _calibration_summary(record, out / "calibration" if keep else None),
        "validation": {"n_poses": check.n_poses, "before": check.before, "after": check.after},
        "true_arm_rms_mm": truth_rms_mm,
        "cramer_rao_rms_mm": predicted_rms_mm,
    }


def _cmd_view(args: argparse.Namespace) -> int:
    from ta40_pin.viewer import MeshcatServer, ViewerError

    from .outputs import check_output_file
    from .record import CalibrationRecord
    from .scene import write_scene_html

    directory = Path(args.directory)
    inputs = [directory / name for name in ("calibrated.urdf", "nominal.urdf", "report.json", "poses.csv")]
    own = (directory / "scene.html",)  # rewritten by each run
    out = check_output_file(Path(args.out) if args.out else own[0], inputs, args.force, own)
    record = CalibrationRecord.read(directory, args.accept_modified)
    with MeshcatServer() as server:
        written = write_scene_html(record, out, server)
        scene = written.scene
        outliers = f", {scene.n_outliers} outliers" if scene.n_outliers else ""
        drawn = "" if scene.n_measured == scene.n_poses else f" ({scene.n_measured} drawn)"
        print(f"wrote {out} ({written.size_bytes / 1e6:.1f} MB): {scene.n_poses} poses{drawn}, residuals "
              f"drawn x{scene.residual_scale:g}{outliers}")
        if args.no_serve:
            return 0
        args.progress.idle()  # serving: no stage under way
        try:  # from the moment the URL is out, Ctrl-C stops the server (and is no error)
            print(f"meshcat is serving the scene at {server.web_url} (this machine only); "
                  "Ctrl-C to stop", flush=True)
            while server.running:
                time.sleep(0.5)
        except KeyboardInterrupt:
            print("stopped")
            return 0
    raise ViewerError("the meshcat server stopped unexpectedly")


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error in one line (as every other user error)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Version(argparse.Action):
    """--version: the installed package's version (pyproject.toml), read only when asked."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> NoReturn:
        from importlib.metadata import PackageNotFoundError, version

        try:
            installed = version("ta40-calib")
        except PackageNotFoundError:
            installed = "(not installed: run scripts/setup.sh)"
        print(f"ta40-calib {installed}")
        parser.exit(0)


def _strict_arg(p: argparse.ArgumentParser, also: str = "") -> None:
    p.add_argument("--strict", action="store_true",
                   help=f"refuse (exit 2, nothing written) joint values outside the robot's limits{also} "
                        "(default: warn)")


def _force_arg(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--force", action="store_true", help=help)


FORCE_FILE = "replace --out if a regular file is there (never an input, a link, a device, a package file)"
"""--force of a one-file output (identification.outputs.check_output_file)."""


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ta40-calib",
        description="Kinematic calibration of serial arms (TA-40 first) on Pinocchio.",
    )
    parser.add_argument("--version", action=_Version, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="one of these (ta40-calib COMMAND --help for its options):")

    p = sub.add_parser("verify", help="check Appendix A's closed forms against Pinocchio")
    p.add_argument("--configurations", type=_whole_number(1, MAX_CONFIGURATIONS), default=1000, metavar="N",
                   help=f"random configurations to check the forms at (default 1000, at most "
                        f"{MAX_CONFIGURATIONS:,})")
    _seed_arg(p)
    p.add_argument("--corrected", action="store_true", help="check the corrected forms")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_verify)

    p = sub.add_parser("simulate", help="a synthetic data set from a randomly perturbed arm")
    _simulation_args(p)
    p.add_argument("--deflection-mm", type=_non_negative, default=0.0,
                   help="RMS tool deflection of a gravity-compliant true arm (lumped unit masses; default 0)")
    p.add_argument("--harmonic-mrad", type=_non_negative, default=0.0,
                   help="spread of the true arm's joint transmission errors, first and second harmonics "
                        "of each joint angle, mrad (default 0)")
    p.add_argument("--circle-points", type=_whole_number(0, 10_000), default=0, metavar="N",
                   help="also write circles.csv: N points per joint, one joint moving at a time through "
                        "+-1 rad, for circle point analysis (ta40-calib axes, calibrate --initial axes; "
                        "default 0: none; at most 10,000)")
    p.add_argument("--out", required=True,
                   help="directory to create for calibration.csv, heldout.csv, truth.json")
    _force_arg(p, "replace --out if it holds a previous output of ta40-calib")
    _json_arg(p)
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("calibrate", help="identify the arm from a measurement CSV")
    p.add_argument("data", help="CSV: q1..qn,x,y,z (a point) or q1..qn,x,y,z,qx,qy,qz,qw (a pose); "
                                "rad and mm by default")
    p.add_argument("--out", required=True,
                   help="directory to create for calibrated.urdf, nominal.urdf, report.json")
    _force_arg(p, "replace --out if it holds a previous output of ta40-calib; accept data and "
                  "estimates beyond any real arm's errors (another robot's data, implausible estimates)")
    _robot_args(p)
    _unit_args(p)
    _noise_args(p)
    _json_arg(p)
    p.add_argument("--no-outlier-rejection", action="store_true",
                   help="use every row (default: leave out gross outliers, see report.json)")
    p.add_argument("--outlier-threshold", type=_positive_float, default=4.5, metavar="K",
                   help="outlier candidate: distance > K x robust noise sigma, or beyond the data's own "
                        "fence (scaled with K) where its tails are heavier; left out only if "
                        "cross-validation agrees (default 4.5)")
    p.add_argument("--fix-unobservable", action="store_true",
                   help="keep parameters the data cannot determine at nominal (the default; "
                        "kept for old scripts)")
    p.add_argument("--strict", action="store_true",
                   help="refuse joint values outside the robot's limits and parameters the data "
                        "cannot determine (default: warn, and keep those parameters at nominal)")
    _model_args(p)
    p.add_argument("--initial", choices=("nominal", "axes"), default="nominal",
                   help="where the fit starts: the nominal arm registered on the data (default), or the "
                        "circle point analysis of --circles (each joint's axis from the circle it traces)")
    p.add_argument("--circles", metavar="CSV",
                   help="point CSV (q1..qn,x,y,z, same units as DATA) with rows where one joint alone "
                        "moves, for --initial axes (default: DATA itself); implies --initial axes")
    p.set_defaults(run=_cmd_calibrate)

    p = sub.add_parser("validate", help="errors on held-out data, before and after, in the instrument's "
                                        "units")
    p.add_argument("calibrated", help="calibrated.urdf written by calibrate, or its directory")
    p.add_argument("heldout", help="CSV of held-out measurements of the calibration's kind: tool points "
                                   "x,y,z (mm), poses x,y,z,qx,qy,qz,qw (mm, deg), reflectors x1,y1,z1,... "
                                   "(mm), pixels u1,v1,... (px, with --camera) or plane touches (mm)")
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml", action="append",
                   help="the camera's intrinsics for pixel data, as calibrate took them (twice for two "
                        "cameras, camera 1's first)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _robot_args(p, urdf_default="nominal.urdf beside CALIBRATED",
                tool_frame_default="the one in report.json beside CALIBRATED, else tool")
    _unit_args(p)
    _strict_arg(p)
    p.set_defaults(run=_cmd_validate)

    p = sub.add_parser("demo", help="simulate, calibrate and validate a TA-40, with a summary")
    _simulation_args(p)
    p.add_argument("--out", help="directory to keep the demo's files in, as data/ and calibration/ "
                                 "(default: a temporary directory, removed at the end)")
    _force_arg(p, "replace data/ and calibration/ in --out if they hold a previous output of ta40-calib")
    _json_arg(p)
    p.set_defaults(run=_cmd_demo)

    p = sub.add_parser("parameters", help="which errors a robot and measurement can identify, and why")
    _robot_args(p)
    p.add_argument("--measurement", choices=("point", "position", "pose", "reflectors", "planes", "camera"),
                   default="point",
                   help="what the instrument measures: the tool point's position (3 coordinates a "
                        "pose; 'position' is an old name for it), its full pose (6), several "
                        "reflectors on the tool with unknown offsets (3 each), or touches of planes of "
                        "unknown placement (1 each) (default point)")
    p.add_argument("--reflectors", type=_whole_number(1, 100), default=3,
                   help="how many reflectors, with --measurement reflectors (default 3, at most 100)")
    p.add_argument("--planes", type=_whole_number(3, 100), default=3,
                   help="how many planes, with --measurement planes (default 3; at least 3, at most 100)")
    p.add_argument("--axis-tolerance-mm", type=_non_negative, default=1.0,
                   help="a tool point this close to the last joint axis counts as on it (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_parameters)

    from . import cmd_axes

    cmd_axes.register(sub)

    p = sub.add_parser("report", help="an HTML page with figures from a calibration directory")
    p.add_argument("dir", help="a directory written by calibrate (holds report.json)")
    _force_arg(p, "replace DIR/report if it holds a previous report")
    p.set_defaults(run=_cmd_report)

    p = sub.add_parser("view", help="see a calibration in 3D (meshcat), and write it as one HTML file")
    p.add_argument("directory", help="directory written by calibrate (calibrated.urdf, report.json)")
    p.add_argument("--out", help="where to write the static HTML (default: DIRECTORY/scene.html, "
                                 "rewritten each run)")
    _force_arg(p, FORCE_FILE)
    p.add_argument("--no-serve", action="store_true",
                   help="only write the HTML, do not serve the live scene")
    p.set_defaults(run=_cmd_view)

    p = sub.add_parser("make-urdf", help="regenerate urdf/ta40.urdf from the DH table")
    p.add_argument("--out", help="where to write (default: the bundled urdf/ta40.urdf, rewritten each run)")
    _force_arg(p, FORCE_FILE)
    p.set_defaults(run=_cmd_make_urdf)

    from . import cmd_accuracy, cmd_compensate, cmd_dh, cmd_iso9283, cmd_plan, cmd_predict, cmd_rehearse

    cmd_dh.register(sub)
    cmd_compensate.register(sub)
    cmd_plan.register(sub)
    cmd_accuracy.register(sub)
    cmd_rehearse.register(sub)
    cmd_iso9283.register(sub)
    cmd_predict.register(sub)
    _accept_modified_args(sub)
    return parser


def _one_line_warning(command: str) -> Callable[..., None]:
    """``warnings.showwarning`` for the command line: a library warning that got this far
    (numpy's RuntimeWarning on a hostile input, say) is one line, without its source line."""
    def show(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
        print(f"ta40-calib {command}: warning: {category.__name__}: {message}", file=sys.stderr)

    return show


READS_CALIBRATION = ("report", "view", "validate", "predict", "accuracy", "compensate", "iso9283",
                     "export-dh", "axes")
"""The commands that read a calibration directory: each checks it (identification.integrity)."""


def _accept_modified_args(sub: argparse._SubParsersAction) -> None:
    """``--accept-modified`` on every command that reads a calibration directory (one name
    for all: ``--force`` is the replacement of an output). Spelled here rather than imported
    from identification.integrity (its ACCEPT_MODIFIED, in the messages), so that building the
    parser loads no numpy; test_calibration_directory runs every command with it."""
    for name in READS_CALIBRATION:
        sub.choices[name].add_argument(
            "--accept-modified", action="store_true",
            help="use a calibration directory whose files differ from the hashes its report.json records "
                 "(edited, replaced or deleted since calibrate), with a warning for each")


@contextlib.contextmanager
def _warnings_on_stderr(command: str) -> Iterator[None]:
    """The library's warnings (logged, level WARNING) as ``ta40-calib CMD: warning: ...`` lines,
    each once (a directory read twice warns once)."""
    seen: set[str] = set()

    def first_time(record: logging.LogRecord) -> bool:
        message = record.getMessage()
        new = message not in seen
        seen.add(message)
        return new

    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(logging.WARNING)
    handler.addFilter(first_time)
    handler.setFormatter(logging.Formatter(f"ta40-calib {command}: warning: %(message)s"))
    logger = logging.getLogger("identification")
    logger.addHandler(handler)
    try:
        yield
    finally:
        logger.removeHandler(handler)


def main(argv: list[str] | None = None) -> int:
    # The linear algebra here is small (a few thousand rows, a few dozen columns): BLAS
    # threads only add overhead, several-fold on a busy machine. Set before numpy loads;
    # a variable the user set wins.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    started = time.monotonic()
    parser = _parser()
    args = parser.parse_args(argv)
    from .outputs import terminate_as_interrupt
    from .progress import progress_on_stderr

    try:
        # SIGTERM cleans up like Ctrl-C; progress on stderr once a run lasts 2 s
        with (terminate_as_interrupt(), warnings.catch_warnings(), _warnings_on_stderr(args.command),
              progress_on_stderr(f"ta40-calib {args.command}", started) as progress):
            warnings.showwarning = _one_line_warning(args.command)
            args.progress = progress
            return args.run(args)
    except CalibrationError as err:
        print(f"ta40-calib {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ta40-calib {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a program that stopped reading (| head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as err:  # a bug, not bad input: still one line, the traceback on request
        if os.environ.get("TA40_CALIB_DEBUG"):
            raise
        print(f"ta40-calib {args.command}: internal error: {err.__class__.__name__}: {err} "
              "(set TA40_CALIB_DEBUG=1 to see the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
