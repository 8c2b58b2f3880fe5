"""``ta40-calib validate CALIBRATED HELDOUT``: errors on held-out data, before and after
(:func:`identification.validation.validate`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from ta40_pin.errors import CalibrationError, URDFError

from .args import check_input, robot_args, strict_arg, unit_args
from .summaries import print_validation

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

    from ..kinematic_errors import ErrorModel

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``validate`` to the command line's subcommands."""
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
    robot_args(p, urdf_default="nominal.urdf beside CALIBRATED",
                tool_frame_default="the one in report.json beside CALIBRATED, else tool")
    unit_args(p)
    strict_arg(p)
    p.set_defaults(run=run)


def _nominal_for(calibrated: Path, urdf: str | None, tool_frame: str | None) -> Robot:
    """The nominal robot of a calibration: --urdf, else nominal.urdf and report.json beside it."""
    from ..validation import nominal_beside
    from ..workflow import load_robot

    if urdf is not None:
        return load_robot(urdf, tool_frame)
    return nominal_beside(calibrated, tool_frame)  # report.json read as every command reads it


def _same_chain(calibrated: Path, em: ErrorModel) -> bool:
    """Whether the calibrated URDF's chain to the tool frame is the nominal robot's (``em``)."""
    from ta40_pin.robot import Robot

    from ..kinematic_errors import ErrorModel

    try:
        return ErrorModel(Robot.from_urdf(calibrated, em.robot.tool_frame)).joint_names == em.joint_names
    except CalibrationError:  # a file that cannot be read: validate says so
        return False


def run(args: argparse.Namespace) -> int:
    from ..data import read_measurements
    from ..instruments import read_camera_info
    from ..kinematic_errors import ErrorModel
    from ..record import REPORT_JSON, check_directory
    from ..validation import validate

    calibrated = Path(args.calibrated)
    if not calibrated.exists():  # named before what is looked for beside it (nominal.urdf)
        raise URDFError(str(calibrated), "not found: give a calibration directory, or its calibrated.urdf")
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
        print_validation(check)
    return 0
