"""``ta40-calib predict DIR POSES.csv --out OUT.csv``: tool positions from the complete model.

Input: a CSV with the header ``q1,...,qn`` (rad by default), optionally ``payload_kg``.
Output: ``q1,...,qn,x,y,z,std_mm``, one row per input row in input order: the joints as
given (rad, a prismatic joint in mm), the predicted tool position in mm in the instrument
frame, from ``model.json`` (:class:`identification.model.CalibratedModel`: geometric errors
and joint terms), and its 1-sigma position uncertainty in mm. A calibration with reflectors
or camera targets gives each one instead: ``q1..qn,x1,y1,z1,std1_mm,x2,...`` (for a camera
in camera 1's optical frame: x right, y down, z forward). Written atomically.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="tool positions at given joints, from a calibration's complete model")
    p.add_argument("dir", help="a directory written by calibrate (model.json, nominal.urdf)")
    p.add_argument("poses", help="CSV: q1..qn (rad by default), optionally payload_kg")
    p.add_argument("--out", required=True, help="CSV to write: q1..qn,x,y,z,std_mm (mm, instrument frame); "
                                                "with reflectors or camera targets x1,y1,z1,std1_mm,...")
    p.add_argument("--angle-unit", choices=("rad", "deg"), default="rad",
                   help="unit of the revolute joint columns (default rad; the output keeps it)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ta40_pin.urdf_gen import write_text_atomic

    from .data import joint_factors, read_joint_table
    from .model import CalibratedModel
    from .outputs import check_output_file

    out = check_output_file(args.out, inputs=(args.poses, Path(args.dir) / "model.json"))
    model = CalibratedModel.load(args.dir)
    em = model.error_model
    table = read_joint_table(args.poses, em.n_joints, args.angle_unit, em.joint_types)
    q_file = table.q_rad / joint_factors(em.joint_types, args.angle_unit)
    header = [f"q{i + 1}" for i in range(em.n_joints)]
    if model.target_names:  # each reflector or target, with its uncertainty
        targets = model.target_positions_mm(table.q_rad, table.payload_kg)
        std = model.target_std_mm(table.q_rad, table.payload_kg)
        columns = np.concatenate([targets, std[..., None]], axis=2).reshape(len(targets), -1)
        header += [f"{c}{j + 1}" for j in range(len(model.target_names)) for c in ("x", "y", "z", "std")]
        header = [h + "_mm" if h.startswith("std") else h for h in header]
        what = f"{', '.join(model.target_names)}: x, y, z"
    else:
        positions = model.positions_mm(table.q_rad, table.payload_kg)
        columns = np.column_stack([positions, model.position_std_mm(table.q_rad, table.payload_kg)])
        header += ["x", "y", "z", "std_mm"]
        what = "x, y, z"
    lines = [f"# predicted by ta40-calib from {Path(args.dir) / 'model.json'} ({model.name} model); "
             f"{what} in mm in the instrument frame, std the 1-sigma position uncertainty in mm",
             ",".join(header)]
    for row in np.hstack([q_file, columns]):
        lines.append(",".join(repr(float(v)) for v in row))
    write_text_atomic(out, "\n".join(lines) + "\n")
    if args.json:
        print(json.dumps({"out": str(out), "n_rows": len(columns), "model": model.name,
                          "targets": list(model.target_names)}))
    else:
        print(f"wrote {out} ({len(columns)} rows, {model.name} model)")
    return 0
