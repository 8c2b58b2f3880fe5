"""``ta40-calib plan --poses M --out poses.csv``: which poses to measure (:mod:`identification.planning`)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from .data import JointTable

__all__ = ["register", "joint_columns", "read_poses", "format_poses", "CRITERIA"]

CRITERIA = ("heldout", "d-optimal", "o1", "o4", "o5")
"""identification.planning.CRITERIA, spelled out so that ``--help`` imports neither numpy nor
Pinocchio (a test checks they are the same)."""


def joint_columns(n_joints: int) -> list[str]:
    """The header of a pose file: q1..qn (rad)."""
    return [f"q{j + 1}" for j in range(n_joints)]


def format_poses(q_rad: NDArray[np.float64], comment: str) -> str:
    lines = [f"# {comment}", ",".join(joint_columns(q_rad.shape[1]))]
    lines += [",".join(repr(float(v)) for v in q) for q in q_rad]
    return "\n".join(lines) + "\n"


def read_poses(path: str, n_joints: int, angle_unit: str = "rad",
               joint_types: tuple[str, ...] | None = None) -> JointTable:
    """The configurations of a pose file (header q1..qn, rad or ``angle_unit``), with its
    lines; at most :data:`MAX_POSE_ROWS` of them."""
    from ta40_pin.errors import CalibrationError

    from .data import JointTable, joint_factors, read_columns

    values, lines = read_columns(path, joint_columns(n_joints), "poses")
    if len(values) > MAX_POSE_ROWS:
        raise CalibrationError(f"{path}: {len(values):,} poses; at most {MAX_POSE_ROWS:,} are read")
    q = values * joint_factors(joint_types or ("revolute",) * n_joints, angle_unit)
    return JointTable(q, None, str(path), lines)


MAX_PLANNED = 10_000
"""The most poses plan chooses."""

MAX_CANDIDATES = 100_000
"""The most candidate poses plan draws (their Jacobians: 100 MB at 42 parameters)."""

MAX_POSE_ROWS = 100_000
"""The most poses a pose file holds for accuracy and rehearse (each is a block of the
information matrix; 100,000 take 100 MB)."""


def _pair(text: str) -> tuple[float, float]:
    values = _numbers(text, 2)
    return values[0], values[1]


def _triple(text: str) -> tuple[float, float, float]:
    values = _numbers(text, 3)
    return values[0], values[1], values[2]


def _numbers(text: str, count: int) -> list[float]:
    import math

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be {count} comma-separated finite numbers, got {text!r}")
    return values


def _cmd_plan(args: argparse.Namespace) -> int:
    import numpy as np

    from .error_model import ErrorModel
    from .measurements import measurement_model
    from .observability import INDEX_NAMES
    from .outputs import check_output_file, write_output_file
    from .planning import Constraints, plan_poses
    from .workflow import load_robot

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
    from .cli import FORCE_FILE, _force_arg, _noise, _robot_args, _seed_arg, _whole_number

    p = sub.add_parser("plan", help="choose the poses to measure (an exchange algorithm on the Jacobian)")
    p.add_argument("--poses", type=_whole_number(1, MAX_PLANNED), required=True, metavar="M",
                   help=f"poses to plan (at most {MAX_PLANNED:,}, and the candidates)")
    p.add_argument("--out", required=True, help="CSV to write: header q1,...,qn (rad), one pose a row")
    _force_arg(p, FORCE_FILE)
    _robot_args(p)
    p.add_argument("--criterion", choices=CRITERIA, default="heldout",
                   help="what the exchange maximises: d-optimal (log det of the information matrix), o1, o4 "
                        "or o5 (observability indices), or heldout: the predicted held-out error itself, the "
                        "lowest at every size measured (default heldout)")
    p.add_argument("--candidates", type=_whole_number(1, MAX_CANDIDATES), default=5000, metavar="K",
                   help="random candidate poses within the joint limits to choose from (default 5000, "
                        f"at most {MAX_CANDIDATES:,})")
    p.add_argument("--measurement", choices=("point", "pose"), default="point",
                   help="what the instrument will measure (default point)")
    p.add_argument("--noise-mm", type=_noise("mm"), default=0.05,
                   help="instrument noise per coordinate, mm, for the predicted error (0.0001 to 100; "
                        "default 0.05)")
    p.add_argument("--min-z", type=float, metavar="MM",
                   help="keep the tool above this height, mm, in the robot's base frame")
    p.add_argument("--instrument-range", type=_pair, metavar="MIN,MAX",
                   help="keep the tool within MIN..MAX mm of the instrument (needs --instrument-position)")
    p.add_argument("--instrument-position", type=_triple, metavar="X,Y,Z",
                   help="where the instrument stands, mm, in the robot's base frame")
    _seed_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_plan)
