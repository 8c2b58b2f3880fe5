"""``ta40-calib predict DIR POSES.csv --out OUT.csv``: tool positions from the complete model.

Input: a CSV with the header ``q1,...,qn`` (rad by default), optionally ``payload_kg``.
Output: ``q1,...,qn,x,y,z,std_mm``, one row per input row in input order: the joints as
given (rad, a prismatic joint in mm), the predicted tool position in mm in the instrument
frame, from ``model.json`` (:class:`identification.calibrated_model.CalibratedModel`: geometric errors
and joint terms), and its 1-sigma position uncertainty in mm. A calibration with reflectors
or camera targets gives each one instead: ``q1..qn,x1,y1,z1,std1_mm,x2,...`` (for a camera
in camera 1's optical frame: x right, y down, z forward). Written atomically.

``std_mm`` is the model's error against the true arm (the parameters' covariance);
``--interval P`` adds ``bound_mm``, the radius within which a new *measurement* at the pose
falls with probability P: that covariance plus the fit's position scatter s^2 I per coordinate
(:meth:`identification.calibrated_model.CalibratedModel.bound_mm`; with reflectors ``bound1_mm``... after
each ``std1_mm``). A camera calibration with ``--camera CAMERA_INFO.yaml`` (its intrinsics, as
given to calibrate) gives each target's predicted pixel in camera 1 instead,
``u1,v1,std1_px[,bound1_px],u2,...`` (px; NaN where the camera would not see the target):
std the model's error against the true arm's pixel, bound the radius within which a new
reading falls with probability P, from J C J^T + sigma^2 I (2 x 2, px^2; sigma the fit's
scatter per pixel coordinate: :meth:`identification.calibrated_model.CalibratedModel.target_pixel_bound_px`);
without ``--camera`` its targets' positions in mm, and ``--interval`` is refused (its
scatter is in px). With the intrinsics estimated with the arm (calibrate without ``--camera``:
pass its camera_info.yaml) std includes their uncertainty, and the header says so; a camera on
the tool gives its board points' pixels (``target1``...) from model.json's ``hand_eye``. A
pose beyond the calibrated range of a joint that carries a joint term is counted in a warning
(the term is extrapolated there; :mod:`identification.workspace`); ``--strict`` refuses it, nothing written.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from .args import FORCE_FILE, check_input, force_arg, joint_columns

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from ..calibrated_model import CalibratedModel
    from ..data import JointTable

    Array = NDArray[np.float64]

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``predict`` to the command line's subcommands."""
    p = sub.add_parser("predict", help="tool positions at given joints, from a calibration's complete model")
    p.add_argument("dir", help="a directory written by calibrate (model.json, nominal.urdf)")
    p.add_argument("poses", help="CSV: q1..qn (rad by default), optionally payload_kg")
    p.add_argument("--out", required=True,
                   help="CSV to write: q1..qn,x,y,z,std_mm[,bound_mm] (mm, instrument frame); with "
                        "reflectors or camera targets x1,y1,z1,std1_mm,...; with --camera u1,v1,std1_px,...")
    force_arg(p, FORCE_FILE)
    p.add_argument("--angle-unit", choices=("rad", "deg"), default="rad",
                   help="unit of the revolute joint columns (default rad; the output keeps it)")
    p.add_argument("--interval", type=_probability, metavar="P",
                   help="add bound_mm: the radius (mm) within which a new measurement at the pose falls "
                        "with probability P, e.g. 0.95 (model covariance plus the fit's scatter)")
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml",
                   help="for a camera calibration: the camera's intrinsics; write each target's pixel "
                        "u<j>,v<j>,std<j>_px[,bound<j>_px] (px) instead of its position in mm")
    p.add_argument("--strict", action="store_true",
                   help="refuse (exit 2, nothing written) a pose outside the robot's joint limits, or "
                        "beyond the calibrated range of a joint that carries a joint term (default: predict "
                        "it, with a warning that counts them)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability between 0 and 1 (e.g. 0.95), not {text!r}")
    return value


def run(args: argparse.Namespace) -> int:
    import sys

    from ta40_pin.errors import CalibrationError

    from ..calibrated_model import CalibratedModel
    from ..data import joint_factors, read_joint_table
    from ..number_rows import csv_table
    from ..outputs import check_output_file, write_output_file
    from ..record import check_directory
    from ..workspace import extrapolation

    inputs = (args.poses, args.dir, *([args.camera] if args.camera else []))  # none of them is written
    out = check_output_file(args.out, inputs, args.force)
    check_directory(args.dir, args.accept_modified)  # its files belong together
    model = CalibratedModel.load(args.dir)
    em = model.error_model
    table = read_joint_table(args.poses, em.n_joints, args.angle_unit, em.joint_types)
    check_input(em, table, args.strict)
    q_file = table.q_rad / joint_factors(em.joint_types, args.angle_unit)
    beyond = extrapolation(model, Path(args.dir), table.q_rad)
    n_beyond = 0 if beyond is None else len(beyond.rows)
    if beyond is not None and n_beyond and args.strict:
        line = table.lines[int(beyond.rows[0])] if table.lines else int(beyond.rows[0]) + 2
        raise CalibrationError(f"{args.poses}, line {line} (the first): {beyond.message(len(table.q_rad))}; "
                               "nothing written (--strict)")
    names, columns, what = _columns_in_blocks(model, table, args, Path(args.dir) / "model.json")
    note = f"predicted by ta40-calib from {Path(args.dir) / 'model.json'} ({model.name} model); {what}"
    text = csv_table(joint_columns(em.n_joints) + names, q_file, columns, comments=[note])
    write_output_file(out, text, inputs, args.force)
    if beyond is not None and n_beyond:
        print(f"warning: {args.poses}: {beyond.message(len(table.q_rad))}", file=sys.stderr)
    if args.json:
        print(json.dumps({"out": str(out), "n_rows": len(columns), "model": model.name,
                          "targets": list(model.pixel_target_names if args.camera else model.target_names),
                          "beyond_calibrated_range": n_beyond}))
    else:
        print(f"wrote {out} ({len(columns)} rows, {model.name} model)")
    return 0


BLOCK_POSES = 20_000
"""Poses predicted together: the Jacobians and covariances of a block (tens of MB), so the
memory does not grow with the file."""


def _columns_in_blocks(model: CalibratedModel, table: JointTable, args: argparse.Namespace,
                       source: Path) -> tuple[list[str], Array, str]:
    """:func:`_columns`, :data:`BLOCK_POSES` poses at a time (every pose is predicted alone)."""
    import dataclasses

    import numpy as np

    parts = []
    for start in range(0, max(len(table.q_rad), 1), BLOCK_POSES):
        rows = slice(start, start + BLOCK_POSES)
        block = dataclasses.replace(table, q_rad=table.q_rad[rows],
                                    payload_kg=None if table.payload_kg is None else table.payload_kg[rows],
                                    lines=table.lines[rows])
        names, columns, what = _columns(model, block, args, source)
        parts.append(columns)
    return names, np.concatenate(parts), what


STD_NOTE = "std the 1-sigma position uncertainty in mm (the model's error against the true arm)"


def _columns(model: CalibratedModel, table: JointTable, args: argparse.Namespace,
             source: Path) -> tuple[list[str], Array, str]:
    """(column names, columns, what they are): pixels for a camera given ``--camera``, else the
    targets' or the tool point's positions; a camera's --interval without --camera, and
    --camera for another instrument, refused naming the option."""
    from ta40_pin.errors import ParameterError

    camera = model.sigma_unit == "px"
    if args.camera is not None and not camera:
        raise ParameterError(f"--camera {args.camera}: {source} is not a camera calibration (its scatter is "
                             f"in {model.sigma_unit}): leave --camera out")
    if args.camera is not None:
        return _pixel_columns(model, table, args.camera, args.interval)
    if args.interval is not None and camera:
        raise ParameterError(f"{source}: a camera calibration: its --interval is in px and needs the "
                             "camera's intrinsics: pass --camera camera_info.yaml")
    return (_target_columns(model, table, args.interval) if model.target_names
            else _tool_point_columns(model, table, args.interval))


def _pixel_columns(model: CalibratedModel, table: JointTable, camera_info: str,
                   interval: float | None) -> tuple[list[str], Array, str]:
    """(column names, columns (N, 3k or 4k), what they are) of each camera target's pixel, px."""
    import numpy as np

    from ..instruments import read_camera_info

    camera = read_camera_info(camera_info)
    predicted = model.target_pixels(table.q_rad, camera, table.payload_kg)  # one projection for every column
    covariance = model.pixel_covariance_px2(predicted.jacobian)
    parts = [predicted.pixels, np.sqrt(np.trace(covariance, axis1=2, axis2=3))[..., None]]
    kinds = ["u", "v", "std"]
    if interval is not None:
        parts.append(model.pixel_bound_px(covariance, interval)[..., None])
        kinds.append("bound")
    columns = np.where(predicted.seen[..., None], np.concatenate(parts, axis=2), np.nan).reshape(
        len(table.q_rad), -1)
    names = [f"{c}{j + 1}" + ("_px" if c in ("std", "bound") else "")
             for j in range(len(model.pixel_target_names)) for c in kinds]
    seen_by = "the camera on the tool" if model.hand_eye is not None else "camera 1"
    what = (f"{', '.join(model.pixel_target_names)}: u, v the predicted pixel (px) in {seen_by} "
            f"({camera_info}), "
            "std the model's 1-sigma error against the true arm's pixel (px), NaN where the camera would "
            "not see the target")
    if model.target_intrinsics is not None:
        what += "; std includes the uncertainty of the camera's intrinsics, estimated with the arm"
    if interval is not None:
        what += (f"; bound<j>_px the radius (px) within which a new reading falls with probability "
                 f"{interval:g} (std plus the fit's scatter {model.sigma:.4g} px per pixel coordinate)")
    return names, columns, what


def _tool_point_columns(model: CalibratedModel, table: JointTable,
                        interval: float | None) -> tuple[list[str], Array, str]:
    """(column names, columns (N, 4 or 5), what they are) of the tool point."""
    import numpy as np

    positions = model.positions_mm(table.q_rad, table.payload_kg)
    columns = np.column_stack([positions, model.position_std_mm(table.q_rad, table.payload_kg)])
    what = f"x, y, z in mm in the instrument frame, {STD_NOTE}"
    if interval is None:
        return ["x", "y", "z", "std_mm"], columns, what
    bound = model.bound_mm(table.q_rad, interval, table.payload_kg)
    names = ["x", "y", "z", "std_mm", "bound_mm"]
    return names, np.column_stack([columns, bound]), what + _bound_note(model, interval)


def _bound_note(model: CalibratedModel, interval: float) -> str:
    return (f"; bound_mm the radius (mm) within which a new measurement falls with probability {interval:g} "
            f"(std plus the fit's position scatter {model.measured_scatter_mm:.4g} mm per coordinate)")


def _target_columns(model: CalibratedModel, table: JointTable,
                    interval: float | None) -> tuple[list[str], Array, str]:
    """(column names, columns (N, 4k or 5k), what they are) of each reflector or target."""
    import numpy as np

    parts, kinds = [model.target_positions_mm(table.q_rad, table.payload_kg),
                    model.target_std_mm(table.q_rad, table.payload_kg)[..., None]], ["x", "y", "z", "std"]
    if interval is not None:
        parts.append(model.target_bound_mm(table.q_rad, interval, table.payload_kg)[..., None])
        kinds.append("bound")
    columns = np.concatenate(parts, axis=2).reshape(len(table.q_rad), -1)
    names = [f"{c}{j + 1}" for j in range(len(model.target_names)) for c in kinds]
    what = f"{', '.join(model.target_names)}: x, y, z in mm in the instrument frame, {STD_NOTE}"
    if interval is not None:
        what += _bound_note(model, interval).replace("bound_mm", "bound<j>_mm")
    return [n + "_mm" if n.startswith(("std", "bound")) else n for n in names], columns, what
