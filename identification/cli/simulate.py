"""``ta40-calib simulate --out DIR``: a synthetic data set from a randomly perturbed arm
(:mod:`identification.simulation`); demo runs the same simulation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from .args import force_arg, json_arg, non_negative, simulation_args, whole_number

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

    from ..simulation import SimulatedExperiment

__all__ = ["register", "run", "simulated", "write_simulation"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` to the command line's subcommands."""
    p = sub.add_parser("simulate", help="a synthetic data set from a randomly perturbed arm")
    simulation_args(p)
    p.add_argument("--deflection-mm", type=non_negative, default=0.0,
                   help="RMS tool deflection of a gravity-compliant true arm (lumped unit masses; default 0)")
    p.add_argument("--harmonic-mrad", type=non_negative, default=0.0,
                   help="spread of the true arm's joint transmission errors, first and second harmonics "
                        "of each joint angle, mrad (default 0)")
    p.add_argument("--circle-points", type=whole_number(0, 10_000), default=0, metavar="N",
                   help="also write circles.csv: N points per joint, one joint moving at a time through "
                        "+-1 rad, for circle point analysis (ta40-calib axes, calibrate --initial axes; "
                        "default 0: none; at most 10,000)")
    p.add_argument("--out", required=True,
                   help="directory to create for calibration.csv, heldout.csv, truth.json")
    force_arg(p, "replace --out if it holds a previous output of ta40-calib")
    json_arg(p)
    p.set_defaults(run=run)


def write_simulation(out: Path, robot: Robot, experiment: SimulatedExperiment, force: bool) -> dict:
    """Write the simulation into ``out``; return what --json says."""
    from ..simulation import CIRCLES_FILE, SIMULATION_FILES

    experiment.write(out, robot, force)
    names = SIMULATION_FILES + ((CIRCLES_FILE,) if experiment.circles is not None else ())
    return {"files": [str(out / name) for name in names],
            "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame},
            "n_poses": len(experiment.calibration), "n_heldout": len(experiment.heldout),
            "noise_mm": experiment.noise_mm, "seed": experiment.seed}


def simulated(args: argparse.Namespace) -> tuple[Robot, SimulatedExperiment]:
    from ..kinematic_errors import ErrorModel
    from ..simulation import simulate
    from ..workflow import load_robot

    robot = load_robot(args.urdf, args.tool_frame)
    experiment = simulate(ErrorModel(robot), args.poses, args.heldout, args.noise_mm, args.seed,
                          measurement=args.measurement, rotation_noise_deg=args.rotation_noise_deg,
                          deflection_mm=getattr(args, "deflection_mm", 0.0),
                          harmonic_mrad=getattr(args, "harmonic_mrad", 0.0),
                          circle_points=getattr(args, "circle_points", 0))
    return robot, experiment


def run(args: argparse.Namespace) -> int:
    from ..outputs import check_output_dir
    from ..simulation import CIRCLES_FILE

    out = check_output_dir(args.out, args.force, inputs=(args.urdf,))
    robot, experiment = simulated(args)
    written = write_simulation(out, robot, experiment, args.force)
    if args.json:
        print(json.dumps({"out": str(out), **written}, indent=1))
        return 0
    circles = experiment.circles
    circles_text = "" if circles is None else f", {out / CIRCLES_FILE} ({len(circles)} points)"
    print(f"wrote {out / 'calibration.csv'} ({len(experiment.calibration)} poses), "
          f"{out / 'heldout.csv'} ({len(experiment.heldout)} poses){circles_text} and {out / 'truth.json'}")
    return 0
