"""``ta40-calib calibrate DATA --out DIR``: identify the arm from a measurement CSV
(:func:`identification.workflow.calibrate_measurements`), and write the calibration directory."""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING

from ta40_pin.errors import ParameterError

from .args import (
    HAND_EYE_METHODS,
    MEASUREMENT_KINDS,
    PAYLOAD_RANGE_KG,
    force_arg,
    in_range,
    json_arg,
    non_negative,
    positive_float,
    robot_args,
    stated_noise,
    unit_args,
    whole_number,
)
from .history import history_args
from .summaries import calibration_summary, print_calibration, warn

if TYPE_CHECKING:
    from pathlib import Path

    from ..data import MeasurementSet
    from ..instruments import MeasurementModel
    from ..kinematic_errors import ErrorModel
    from ..record import CalibrationRecord
    from ..terms import Payload
    from ..urdf_gap import UrdfGap
    from ..workflow import Calibration

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate`` to the command line's subcommands."""
    p = sub.add_parser("calibrate", help="identify the arm from a measurement CSV")
    p.add_argument("data", help="CSV: q1..qn,x,y,z (a point) or q1..qn,x,y,z,qx,qy,qz,qw (a pose); "
                                "rad and mm by default")
    p.add_argument("--out", required=True,
                   help="directory to create for calibrated.urdf, nominal.urdf, report.json")
    force_arg(p, "replace --out if it holds a previous output of ta40-calib; accept data and "
                  "estimates beyond any real arm's errors (another robot's data, implausible estimates)")
    robot_args(p)
    unit_args(p)
    _noise_args(p)
    json_arg(p)
    p.add_argument("--no-outlier-rejection", action="store_true",
                   help="use every row (default: leave out gross outliers, see report.json)")
    p.add_argument("--outlier-threshold", type=positive_float, default=4.5, metavar="K",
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
    history_args(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..data import read_measurements
    from ..kinematic_errors import ErrorModel
    from ..outputs import check_output_dir
    from ..record import CalibrationRecord
    from ..workflow import calibrate_measurements, load_robot

    inputs = (args.data, args.urdf, args.circles)
    out = check_output_dir(args.out, args.force, inputs=inputs)  # before any work
    _check_history(args)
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
    _write(record, out, args)
    gap, gap_warning = _urdf_gap(record, calibration)
    warn(calibration, gap_warning)
    if args.json:
        print(json.dumps({"out": str(out), **calibration_summary(record, out), "urdf_gap": _gap_json(gap)},
                         indent=1))
    else:
        print_calibration(calibration, out)
        if gap is not None and gap_warning is None:
            print(gap.describe())
    return 0


def _beyond_geometry(calibration: Calibration) -> bool:
    """Whether the fit's model holds more than calibrated.urdf (joint terms, a residual GP):
    :func:`identification.urdf_gap.urdf_gap` is None otherwise, known without reading
    model.json back (model.json holds terms only for such a model, issue 22)."""
    return calibration.result.error_model.has_joint_terms or calibration.residual_gp is not None


def _urdf_gap(record: CalibrationRecord, calibration: Calibration) -> tuple[UrdfGap | None, str | None]:
    """calibrated.urdf against the complete model (:func:`identification.urdf_gap.urdf_gap`) and
    its warning; (None, None) for a geometric fit, without importing that module."""
    if not _beyond_geometry(calibration):
        return None, None
    from ..urdf_gap import urdf_gap, urdf_gap_warning

    gap = urdf_gap(record)
    return gap, urdf_gap_warning(gap)


def _write(record: CalibrationRecord, out: Path, args: argparse.Namespace) -> None:
    """Write the calibration directory, and with --history append it: the row is inserted while
    the files are staged and committed once they are ``out``, so an append that fails leaves
    no directory (:func:`identification.history.appending`)."""
    if args.history is None:
        record.write(out, force=args.force)
        return
    from ..history import appending

    with appending(args.history, out, args.robot, data_file=args.data) as add:
        record.write(out, force=args.force, staged=add)
    print(f"added to {args.history} as calibration {add.id} of robot {args.robot}")


def _check_history(args: argparse.Namespace) -> None:
    """--history and --robot go together, and the database is usable: refused before any work."""
    from ta40_pin.errors import ParameterError

    if (args.history is None) != (args.robot is None):
        raise ParameterError("--history DB and --robot ID go together")
    if args.history is not None:
        from ..history import check_database

        check_database(args.history)


def _gap_json(gap: UrdfGap | None) -> dict | None:
    """calibrated.urdf against the complete model (identification.urdf_gap), for --json."""
    if gap is None:
        return None
    return {"model": gap.model, "rms_mm": gap.rms_mm, "max_mm": gap.max_mm, "n_poses": gap.n_poses,
            "noise_mm": gap.noise_mm, "beyond_noise": gap.beyond_noise}


def _payload(args: argparse.Namespace) -> Payload | None:
    """The payload of --payload-kg and --payload-com-m; None for a geometric model with neither
    given. There None and ``Payload()`` give the same calibration (the workflow reads the payload
    only for a model with joint terms), but ``Payload`` would import identification.terms, which
    a geometric calibration does not load (tests/test_imports.py). With either given the payload
    is checked (a NaN centre of mass refused) whatever the model."""
    if args.model == "geometric" and args.payload_kg == 0.0 and tuple(args.payload_com_m) == (0.0, 0.0, 0.0):
        return None
    from ..terms import Payload

    return Payload(args.payload_kg, tuple(args.payload_com_m))


MODEL_CHOICES = ("geometric", "compliance", "harmonic1", "harmonic", "full", "coupled", "generalized", "auto",
                 "geometric+gp", "compliance+gp", "harmonic1+gp", "harmonic+gp", "full+gp", "coupled+gp")
"""identification.terms.MODELS, OTHER_MODELS, auto and GP_MODELS, spelled out: importing the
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
    p.add_argument("--cv-folds", type=whole_number(2, 100), default=5, metavar="K",
                   help="folds of the cross-validation of --model auto (default 5, at most 100)")
    p.add_argument("--masses", choices=("auto", "urdf", "lumped"), default="auto",
                   help="masses behind the gravity torques: the URDF's inertias, or 1 kg at each link's "
                        "origin (lumped); auto: the URDF's when its chain weighs >= 1 kg")
    p.add_argument("--lumped-masses-kg", type=non_negative, nargs="+", metavar="KG",
                   help="with lumped masses: one mass per chain joint, at its link's origin (default 1 kg "
                        "each: the compliances absorb the scale, not the distribution)")
    p.add_argument("--payload-kg", type=in_range(*PAYLOAD_RANGE_KG, "kg"), default=0.0,
                   help="mass on the tool when the data have no payload_kg column (0 to 1e5; default 0)")
    p.add_argument("--payload-com-m", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="the payload's centre of mass in the tool frame, m (default 0 0 0)")


def _noise_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml", action="append",
                   help="the camera's intrinsics for pixel data (header u1,v1,...): an OpenCV / ROS "
                        "camera_info YAML (K, D with plumb_bob, width, height); twice for two cameras "
                        "(camera 2's columns u1_cam2,v1_cam2,...), camera 1's first")
    p.add_argument("--target", metavar="TARGET.json",
                   help="for pixel data of a board on the tool: detect's target.json (the board's points in "
                        "its own frame, in the order of u1,v1,...); the board's pose on the flange is "
                        "estimated (6 parameters board.trans_*, board.rot_*), started by hand-eye; without "
                        "--camera the camera's intrinsics too (camera.fx.., distortion terms by "
                        "cross-validation, started by calibrateCamera), written as camera_info.yaml")
    p.add_argument("--camera-on-tool", action="store_true",
                   help="with --target: the camera is on the tool and the board fixed in the cell "
                        "(eye-in-hand); the camera's pose on the flange is estimated (camera.trans_*, "
                        "camera.rot_*) and the board's in the cell, started by cv2.calibrateHandEye")
    p.add_argument("--hand-eye-method", choices=HAND_EYE_METHODS,
                   help="with --camera-on-tool: cv2.calibrateHandEye's method of the start (Tsai & Lenz, "
                        "Park & Martin, Daniilidis; default tsai); recorded in report.json")
    p.add_argument("--pixel-noise-px", type=stated_noise("px"), default=0.5,
                   help="stated pixel noise of a camera, px per coordinate: the weight of its rows "
                        "(0.001 to 100; default 0.5)")
    p.add_argument("--measurement", choices=MEASUREMENT_KINDS,
                   help="what the file measures (default: what its header says: x,y,z a point; "
                        "x,y,z,qx,qy,qz,qw a pose; x1,y1,z1,x2,... several reflectors; plane: touches "
                        "of planes); 'point' reads only the positions of a pose file")
    p.add_argument("--noise-model", metavar="SPEC",
                   help="per-reading noise of the tracker, e.g. tracker:radial_mm=0.01,angular_urad=5 "
                        "(radial noise along the beam, angular noise across it growing with range): "
                        "readings are weighted by it, in the fit, its uncertainty and the outlier "
                        "test (radial_mm 0.0001 to 100, angular_urad 0.01 to 1e5; default: equal weights, "
                        "the noise estimated from the residuals)")
    p.add_argument("--position-noise-mm", type=stated_noise("mm"), default=0.05,
                   help="stated position noise of a pose measurement, mm: the weight of its position "
                        "rows (0.0001 to 100; default 0.05; a point measurement estimates its own)")
    p.add_argument("--rotation-noise-deg", type=stated_noise("deg"), default=0.01,
                   help="stated orientation noise of a pose measurement, deg: the weight of its "
                        "orientation rows (0.0001 to 10; default 0.01)")


def _measurement_for(args: argparse.Namespace, em: ErrorModel, data: MeasurementSet) -> MeasurementModel:
    """The measurement model of ``data`` (its header, or --measurement), from the options given:
    each instrument takes its own (``MeasurementModel.from_options``) and refuses the others'."""
    from ..instruments import MeasurementOptions, measurement_for, parse_noise_model

    noise = None if args.noise_model is None else parse_noise_model(args.noise_model)
    kind = args.measurement or data.measurement_kind
    if args.hand_eye_method is not None and not (args.camera_on_tool or kind == "eye_in_hand"):
        raise ParameterError("--hand-eye-method starts a camera on the tool: pass it with --camera-on-tool")
    if args.target is not None:
        return _board_for(args, em, data, kind)
    if args.camera_on_tool:
        raise ParameterError("--camera-on-tool needs the board's points: pass --target target.json")
    cameras: tuple = ()
    if kind == "camera" and args.camera is not None:
        if len(args.camera) > 2:
            raise ParameterError(f"--camera is given {len(args.camera)} times: at most two cameras are read")
        from ..instruments import read_camera_info  # OpenCV's camera_info: camera data alone load it

        cameras = tuple(read_camera_info(path) for path in args.camera)
    options = MeasurementOptions(noise=noise, position_noise_mm=args.position_noise_mm,
                                 rotation_noise_rad=math.radians(args.rotation_noise_deg),
                                 cameras=cameras, pixel_noise_px=args.pixel_noise_px)
    return measurement_for(em, data, kind, options)


def _board_for(args: argparse.Namespace, em: ErrorModel, data: MeasurementSet, kind: str) -> MeasurementModel:
    """A board of known geometry on the tool (``--target``), seen by one camera (``--camera``):
    the camera_info's image size must be target.json's; without ``--camera``, the camera's
    intrinsics are estimated with the arm (:mod:`identification.instruments.board_intrinsics`)."""
    from ..images.targets import read_target_file
    from ..instruments import measurement_for, read_camera_info

    if kind not in ("camera", "eye_in_hand"):
        raise ParameterError(f"--target {args.target} is for pixel data (header u1,v1,...), not {kind} "
                             "readings")
    if args.camera is not None and len(args.camera) != 1:
        raise ParameterError(f"--target {args.target}: a board on the tool is seen by one camera: pass "
                             "--camera camera_info.yaml once (or not at all: its intrinsics are estimated)")
    if args.camera is None and (args.camera_on_tool or kind == "eye_in_hand"):
        raise ParameterError(f"--target {args.target} --camera-on-tool: a camera on the tool needs its "
                             "intrinsics (--camera camera_info.yaml); they are estimated with the arm only "
                             "for a board on the tool")
    target = read_target_file(args.target)
    if args.camera is None:  # the intrinsics estimated with the arm, their distortion terms cross-validated
        from ..images.intrinsics import choose_distortion

        return choose_distortion(em, data, target.points_mm, target.width, target.height, args.pixel_noise_px,
                                 args.cv_folds)
    camera = read_camera_info(args.camera[0])
    if (camera.width, camera.height) != (target.width, target.height):
        raise ParameterError(f"--camera {args.camera[0]} is of {camera.width} x {camera.height} px images, "
                             f"but --target {args.target} was detected in {target.width} x {target.height} "
                             "px images: give the camera_info of the camera that took them")
    if args.camera_on_tool or kind == "eye_in_hand":
        method = args.hand_eye_method or "tsai"
        return measurement_for(em, data, "eye_in_hand", intrinsics=camera, points_mm=target.points_mm,
                               pixel_noise_px=args.pixel_noise_px, hand_eye_method=method)
    return measurement_for(em, data, "board", intrinsics=camera, points_mm=target.points_mm,
                           pixel_noise_px=args.pixel_noise_px)
