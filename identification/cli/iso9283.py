"""``ta40-calib iso9283 DIR``: ISO 9283 pose accuracy and repeatability (:mod:`identification.iso9283`)."""

from __future__ import annotations

import argparse
import sys

from .args import positive_float, seed_arg, stated_noise, strict_arg, triple, unit_args, whole_number

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ta40_pin.errors import ParameterError

    from .. import iso9283 as iso
    from ..compensation import PinocchioPredictor, record_predictor
    from ..kinematic_errors import ErrorModel
    from ..record import CalibrationRecord

    if (args.measurements is None) == (args.truth is None):
        raise ParameterError("give --measurements CSV (repeated measurements) or --truth truth.json "
                             "(a simulated true arm), not both or neither")
    record = CalibrationRecord.read(args.dir, args.accept_modified)
    nominal_robot = record.nominal_robot()
    em = ErrorModel(nominal_robot)
    registration = record.registration.transform()
    calibrated = record_predictor(record)  # the complete model: joint terms included
    nominal = PinocchioPredictor(nominal_robot, registration)
    rows = []
    if args.measurements is not None:
        measured = iso.read_repeated_measurements(args.measurements, em, args.strict, args.angle_unit,
                                                  args.length_unit)
        for warning in measured.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        data = measured.data
        poses = iso.measured_iso9283(calibrated, nominal, data.q_rad, data.positions_mm, measured.cycles)
        print(f"{args.measurements}: {len(poses)} poses, numbered in file order; commanded position = each "
              "model's at the joint values")
        rows = [(f"pose {k + 1}", p.before, p.after, p.q_rad) for k, p in enumerate(poses)]
    else:
        truth = iso.read_truth(args.truth, record)
        centre = (np.array(args.cube_centre) if args.cube_centre is not None
                  else np.array([0.55 * em.reach_mm, 0.0, 0.0]))
        base = PinocchioPredictor(nominal_robot)
        cube = (iso.Cube(centre, args.cube_side) if args.cube_side is not None
                else iso.largest_cube(base, em.lower_rad, em.upper_rad, centre, em.reach_mm))
        result = iso.simulated_iso9283(calibrated, nominal,
                                       lambda q: truth.positions_mm(em, q),
                                       registration, cube, em.lower_rad, em.upper_rad, args.cycles,
                                       args.repeatability_mm, args.seed)
        print(f"cube: centre {np.round(cube.centre_mm, 1).tolist()} mm (base frame), side "
              f"{cube.side_mm:.1f} mm; {args.cycles} simulated cycles, repeatability noise "
              f"{args.repeatability_mm:g} mm")
        commands = result.commands.q_rad
        rows = [(f"P{j + 1}", b, a, commands[j]) for j, (b, a) in enumerate(zip(result.before, result.after))]
    joints = "q (rad)" if args.measurements is not None else "compensated command q (rad)"
    print(f"{'pose':<8} {'AP before mm':>13} {'AP after mm':>12} {'RP before mm':>13} {'RP after mm':>12}  "
          + joints)
    for name, before, after, q in rows:
        print(f"{name:<8} {before.ap_mm:13.4f} {after.ap_mm:12.4f} {before.rp_mm:13.4f} {after.rp_mm:12.4f}  "
              + ",".join(f"{v:.6g}" for v in q))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``iso9283`` to the command line's subcommands."""

    p = sub.add_parser("iso9283", help="ISO 9283 pose accuracy AP and repeatability RP, before and after")
    p.add_argument("dir", help="a directory written by calibrate")
    p.add_argument("--measurements", metavar="CSV",
                   help="repeated measurements: header q1,...,qn,x,y,z,cycle (rad, mm in the instrument "
                        "frame); rows with the same joint values are one pose")
    p.add_argument("--truth", metavar="JSON", help="instead: truth.json of ta40-calib simulate, the true arm "
                                                   "to simulate the cycles on at the cube's P1..P5")
    p.add_argument("--cycles", type=whole_number(2, 10_000), default=30,
                   help="simulated cycles per pose (default 30, at most 10,000)")
    p.add_argument("--repeatability-mm", type=stated_noise("mm"), default=0.02,
                   help="simulated noise of each attained position per coordinate, mm (0.0001 to 100; "
                        "default 0.02)")
    p.add_argument("--cube-centre", type=triple, metavar="X,Y,Z",
                   help="centre of the test cube, mm, robot base frame (default: 55%% of the reach along x)")
    p.add_argument("--cube-side", type=positive_float, metavar="MM",
                   help="side of the test cube, mm (default: the largest the arm reaches about the centre)")
    unit_args(p)
    strict_arg(p)
    seed_arg(p)
    p.set_defaults(run=run)
