"""``ta40-calib parameters``: which errors a robot and measurement can identify, and why
(:mod:`identification.redundancy`)."""

from __future__ import annotations

import argparse
import json

from .args import MEASUREMENT_KINDS, non_negative, robot_args, whole_number

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``parameters`` to the command line's subcommands."""
    p = sub.add_parser("parameters", help="which errors a robot and measurement can identify, and why")
    robot_args(p)
    p.add_argument("--measurement", choices=(MEASUREMENT_KINDS[0], "position", *MEASUREMENT_KINDS[1:]),
                   default="point",
                   help="what the instrument measures: the tool point's position (3 coordinates a "
                        "pose; 'position' is an old name for it), its full pose (6), several "
                        "reflectors on the tool with unknown offsets (3 each), or touches of planes of "
                        "unknown placement (1 each) (default point)")
    p.add_argument("--reflectors", type=whole_number(1, 100), default=3,
                   help="how many reflectors, with --measurement reflectors (default 3, at most 100)")
    p.add_argument("--planes", type=whole_number(3, 100), default=3,
                   help="how many planes, with --measurement planes (default 3; at least 3, at most 100)")
    p.add_argument("--axis-tolerance-mm", type=non_negative, default=1.0,
                   help="a tool point this close to the last joint axis counts as on it (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..instruments import instrument_class
    from ..kinematic_errors import ErrorModel
    from ..redundancy import analytical_elimination, numerical_elimination, rank_difference
    from ..workflow import load_robot

    em = ErrorModel(load_robot(args.urdf, args.tool_frame))
    model = instrument_class(args.measurement).for_design(args.planes if args.measurement == "planes"
                                                          else args.reflectors)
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
