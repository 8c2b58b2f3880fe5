"""``ta40-calib plan --poses M --out poses.csv``: which poses to measure (:mod:`identification.planning`)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from .args import (
    FORCE_FILE,
    force_arg,
    joint_columns,
    pair,
    robot_args,
    seed_arg,
    stated_noise,
    triple,
    whole_number,
)

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray


__all__ = ["register", "run", "format_poses", "CRITERIA"]

CRITERIA = ("heldout", "d-optimal", "o1", "o4", "o5")
"""identification.planning.CRITERIA, spelled out so that ``--help`` imports neither numpy nor
Pinocchio (a test checks they are the same)."""


def format_poses(q_rad: NDArray[np.float64], comment: str) -> str:
    from ..number_rows import csv_table

    return csv_table(joint_columns(q_rad.shape[1]), q_rad, comments=[comment])


MAX_PLANNED = 10_000
"""The most poses plan chooses."""

MAX_CANDIDATES = 100_000
"""The most candidate poses plan draws (their Jacobians: 100 MB at 42 parameters)."""


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..instruments import measurement_model
    from ..kinematic_errors import ErrorModel
    from ..observability import INDEX_NAMES
    from ..outputs import check_output_file, write_output_file
    from ..planning import Constraints, plan_poses
    from ..workflow import load_robot

    out = check_output_file(args.out, (args.urdf,), args.force)
    constraints = Constraints(args.min_z, args.instrument_position, args.instrument_range)
    em = ErrorModel(load_robot(args.urdf, args.tool_frame))
    model = (measurement_model("pose", position_noise_mm=args.noise_mm) if args.measurement == "pose"
             else measurement_model("point"))
    plan = plan_poses(em, args.poses, args.criterion, args.candidates, model, args.seed, constraints,
                      args.noise_mm)
    write_output_file(out, format_poses(plan.q_rad, (
        f"{args.poses} poses planned by ta40-calib plan ({args.criterion}, {args.candidates} candidates, "
        f"seed {args.seed}); joints in rad")), (args.urdf,), args.force)
    better = {k: float(np.mean(plan.random_indices[k] < v)) for k, v in plan.indices.items()}
    if args.json:
        print(json.dumps({
            "out": str(out), "poses": args.poses, "criterion": args.criterion,
            "identifiable": plan.identifiable.count,
            "predicted_heldout_rms_mm": plan.predicted_rms_mm,
            "random_median_predicted_heldout_rms_mm": plan.random_median_rms_mm,
            "improvement": plan.improvement,
            "indices": plan.indices,
            "random_median_indices": {k: float(np.median(v)) for k, v in plan.random_indices.items()},
            "fraction_of_random_sets_below": better,
        }, indent=1))
        return 0
    n_random = len(plan.random_rms_mm)
    print(f"wrote {out}: {args.poses} poses chosen from {args.candidates} candidates by {args.criterion} "
          f"({plan.identifiable.count} identifiable parameters, {args.measurement} measurement)")
    print(f"predicted held-out RMS at {args.noise_mm:g} mm noise (Cramer-Rao over a workspace sample): "
          f"{plan.predicted_rms_mm:.4g} mm; median of {n_random} random sets of {args.poses}: "
          f"{plan.random_median_rms_mm:.4g} mm ({100 * plan.improvement:.0f}% lower)")
    print(f"{'index':<5} {'plan':>10} {'random median':>14} {'random sets below':>18}  definition")
    for key, value in plan.indices.items():
        print(f"{key:<5} {value:10.4g} {np.median(plan.random_indices[key]):14.4g} "
              f"{100 * better[key]:17.0f}%  {INDEX_NAMES[key]}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``plan`` to the command line's subcommands."""

    p = sub.add_parser("plan", help="choose the poses to measure (an exchange algorithm on the Jacobian)")
    p.add_argument("--poses", type=whole_number(1, MAX_PLANNED), required=True, metavar="M",
                   help=f"poses to plan (at most {MAX_PLANNED:,}, and the candidates)")
    p.add_argument("--out", required=True, help="CSV to write: header q1,...,qn (rad), one pose a row")
    force_arg(p, FORCE_FILE)
    robot_args(p)
    p.add_argument("--criterion", choices=CRITERIA, default="heldout",
                   help="what the exchange maximises: d-optimal (log det of the information matrix), o1, o4 "
                        "or o5 (observability indices), or heldout: the predicted held-out error itself, the "
                        "lowest at every size measured (default heldout)")
    p.add_argument("--candidates", type=whole_number(1, MAX_CANDIDATES), default=5000, metavar="K",
                   help="random candidate poses within the joint limits to choose from (default 5000, "
                        f"at most {MAX_CANDIDATES:,})")
    p.add_argument("--measurement", choices=("point", "pose"), default="point",
                   help="what the instrument will measure (default point)")
    p.add_argument("--noise-mm", type=stated_noise("mm"), default=0.05,
                   help="instrument noise per coordinate, mm, for the predicted error (0.0001 to 100; "
                        "default 0.05)")
    p.add_argument("--min-z", type=float, metavar="MM",
                   help="keep the tool above this height, mm, in the robot's base frame")
    p.add_argument("--instrument-range", type=pair, metavar="MIN,MAX",
                   help="keep the tool within MIN..MAX mm of the instrument (needs --instrument-position)")
    p.add_argument("--instrument-position", type=triple, metavar="X,Y,Z",
                   help="where the instrument stands, mm, in the robot's base frame")
    seed_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)
