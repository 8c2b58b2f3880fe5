"""``ta40-calib compensate CALIBRATED TARGETS.csv --out COMMANDS.csv``: :mod:`identification.compensation`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..spelling import plural
from .args import FORCE_FILE, PAYLOAD_RANGE_KG, check_input, force_arg, in_range, joint_columns, whole_number

if TYPE_CHECKING:
    from ..calibrated_model import CalibratedModel

__all__ = ["register", "run", "TARGET_COLUMNS", "PARALLEL_FROM"]

TARGET_COLUMNS = ["x", "y", "z"]

PARALLEL_FROM = 64
"""identification.compensation.PARALLEL_FROM, spelled out so that ``--help`` loads neither numpy nor
Pinocchio (a test checks they are the same)."""


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ta40_pin.errors import CalibrationError
    from ta40_pin.robot import Robot

    from ..checks import TargetSet
    from ..compensation import (
        TOLERANCE_MM,
        ModelPredictor,
        PinocchioPredictor,
        compensate,
        require_tool_point,
    )
    from ..data import LENGTH_UNITS, read_columns
    from ..kinematic_errors import ErrorModel
    from ..number_rows import csv_table
    from ..outputs import check_output_file, write_output_file
    from ..record import CalibrationRecord
    from ..workspace import extrapolation

    calibrated_path = Path(args.calibrated)
    directory = calibrated_path if calibrated_path.is_dir() else calibrated_path.parent
    inputs = (args.targets, args.calibrated, directory)  # nothing in the calibration directory
    out = check_output_file(args.out, inputs, args.force)
    record = CalibrationRecord.read(directory, args.accept_modified)
    require_tool_point(record)
    robot = (record.calibrated_robot() if calibrated_path.is_dir()
             else Robot.from_urdf(calibrated_path, record.robot.tool_frame))
    values, lines = read_columns(args.targets, TARGET_COLUMNS, "targets")
    targets = values * LENGTH_UNITS[args.length_unit]
    base_mm = record.registration.transform().apply(np.zeros((1, 3)))[0]
    check_input(ErrorModel(record.nominal_robot()), TargetSet(targets, base_mm, args.targets, lines))
    geometric = PinocchioPredictor(robot)
    model = _complete_model(directory)
    calibrated = (geometric if model is None
                  else ModelPredictor(model, geometric.n_joints, args.payload_kg, geometric=geometric))
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    result = compensate(calibrated, nominal, targets, geometric.lower_rad, geometric.upper_rad,
                        workers=args.workers or os.cpu_count() or 1)
    missed = np.flatnonzero(~result.reachable)
    if len(missed) and args.strict:
        i = int(missed[0])
        raise CalibrationError(f"{args.targets}, line {lines[i]} (target {i + 1}): not reachable within the "
                               f"joint limits (closest {result.residual_mm[i]:.4g} mm); "
                               f"{plural(len(missed), 'target')} unreachable, nothing written")
    beyond = None if model is None else extrapolation(model, directory, result.q_rad)
    if beyond is not None and len(beyond.rows) and args.strict:
        i = int(beyond.rows[0])
        raise CalibrationError(f"{args.targets}, line {lines[i]} (target {i + 1}, the first): joint commands "
                               f"for {beyond.message(len(targets), 'targets')}; nothing written (--strict)")
    header = joint_columns(geometric.n_joints) + ["residual_mm", "reachable"]
    used = (robot.source if model is None
            else f"{directory / 'model.json'} ({getattr(model, 'name', '')} model)")
    note = (f"compensated joint commands (rad) from ta40-calib compensate: {used}, targets "
            f"{args.targets}; residual_mm on the calibrated model, reachable 1 below {TOLERANCE_MM:g} mm")
    text = csv_table(header, result.q_rad, result.residual_mm, result.reachable, comments=[note])
    write_output_file(out, text, inputs, args.force)
    for i in missed.tolist():
        print(f"warning: {args.targets}, line {lines[i]} (target {i + 1}): not reachable within the joint "
              f"limits; closest {result.residual_mm[i]:.4g} mm (reachable 0 in {out})", file=sys.stderr)
    if beyond is not None and len(beyond.rows):
        print(f"warning: {args.targets}: {beyond.message(len(targets), 'targets')}", file=sys.stderr)
    reached = result.residual_mm[result.reachable]
    print(f"compensated on {'the geometric calibrated URDF' if model is None else used}")
    print(f"wrote {out}: {len(targets)} targets, {len(reached)} reachable"
          + (f" (largest residual {reached.max():.2g} mm)" if len(reached) else "")
          + (f", {len(missed)} not reachable (flagged reachable 0)" if len(missed) else ""))
    return 0


def _complete_model(directory: Path) -> CalibratedModel | None:
    """The complete calibrated model of ``directory`` (model.json) when it holds more than its
    calibrated.urdf (joint terms or a residual GP: ``CalibratedModel.beyond_geometry``), else
    None: a geometric model is calibrated.urdf itself, whose Jacobian is exact."""
    from ..calibrated_model import CalibratedModel

    if not (directory / "model.json").exists():
        return None
    model = CalibratedModel.load(directory)
    return model if model.beyond_geometry else None


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``compensate`` to the command line's subcommands."""
    p = sub.add_parser("compensate", help="joint commands that reach targets on the calibrated arm")
    p.add_argument("calibrated", help="calibrated.urdf written by calibrate, or its directory (report.json "
                                      "beside it gives the nominal arm and the instrument frame; "
                                      "model.json, where there is one, the non-geometric terms)")
    p.add_argument("targets", help="CSV with header x,y,z: target points, mm, in the instrument frame")
    p.add_argument("--length-unit", choices=("mm", "cm", "dm", "m", "in"), default="mm",
                   help="unit of the x, y, z columns (default mm)")
    p.add_argument("--out", required=True, help="CSV to write: q1..qn (rad),residual_mm,reachable (1/0), "
                                                "one row per target in input order")
    force_arg(p, FORCE_FILE)
    p.add_argument("--payload-kg", type=in_range(*PAYLOAD_RANGE_KG, "kg"), metavar="KG",
                   help="payload for a calibration with a compliance model, 0 to 1e5 (default: the "
                        "model's own)")
    p.add_argument("--workers", type=whole_number(1, 256), metavar="N",
                   help="processes solving the targets, 1 to 256 (default: every core; under "
                        f"{PARALLEL_FROM} targets always one)")
    p.add_argument("--strict", action="store_true",
                   help="refuse (exit 2, nothing written) when a target is not reachable, or when its "
                        "joint command is beyond the calibrated range of a joint that carries a joint term "
                        "(default: write every row, unreachable ones flagged reachable 0, with warnings "
                        "that count both)")
    p.set_defaults(run=run)
