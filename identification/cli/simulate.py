"""``ta40-calib simulate --out DIR``: a synthetic data set from a randomly perturbed arm
(:mod:`identification.simulation`); demo runs the same simulation. ``simulate --images DIR
--camera cam.yaml``: images of a board on such an arm, for detect and calibrate
(:mod:`identification.images.simulated`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from .args import force_arg, in_range, json_arg, non_negative, simulation_args, whole_number

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

    from ..simulation import SimulatedExperiment

__all__ = ["register", "run", "simulated", "write_simulation"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` to the command line's subcommands."""
    p = sub.add_parser("simulate", help="a synthetic data set from a randomly perturbed arm")
    simulation_args(p, images=True)
    p.add_argument("--deflection-mm", type=non_negative, default=0.0,
                   help="RMS tool deflection of a gravity-compliant true arm (lumped unit masses; default 0)")
    p.add_argument("--harmonic-mrad", type=non_negative, default=0.0,
                   help="spread of the true arm's joint transmission errors, first and second harmonics "
                        "of each joint angle, mrad (default 0)")
    p.add_argument("--circle-points", type=whole_number(0, 10_000), default=0, metavar="N",
                   help="also write circles.csv: N points per joint, one joint moving at a time through "
                        "+-1 rad, for circle point analysis (ta40-calib axes, calibrate --initial axes; "
                        "default 0: none; at most 10,000)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="directory to create for calibration.csv, heldout.csv, truth.json")
    where.add_argument("--images", metavar="DIR",
                       help="instead: directory to create for images of a board on the tool seen by a camera "
                            "fixed in the cell (images.csv, heldout_images.csv, target.txt, render.json, "
                            "truth.json): detect, then calibrate --target; needs --camera")
    image_args(p)
    force_arg(p, "replace --out (--images) if it holds a previous output of ta40-calib")
    json_arg(p)
    p.set_defaults(run=run)


def image_args(p: argparse.ArgumentParser) -> None:
    """The options of ``simulate --images``."""
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml",
                   help="with --images: the camera's intrinsics (OpenCV / ROS camera_info YAML)")
    p.add_argument("--board", metavar="SPEC", default=None,
                   help="with --images: the board (default charuco:squares=7x5,square_mm=30,marker_mm=22,"
                        "dictionary=5X5_100)")
    p.add_argument("--blur-px", type=in_range(0.0, 10.0, "px"), default=0.5,
                   help="with --images: Gaussian blur of the images, its sigma in px (0 to 10; default 0.5)")
    p.add_argument("--image-noise", type=in_range(0.0, 50.0, "grey levels"), default=2.0,
                   help="with --images: Gaussian image noise, grey levels of 255 (0 to 50; default 2)")
    p.add_argument("--distance-mm", type=in_range(*DISTANCE_RANGE_MM, "mm"), default=None,
                   help="with --images: the camera's distance from the flange (200 to 10,000; default: where "
                        f"a square of the board is {SQUARE_PX:g} px wide, f square_mm / {SQUARE_PX:g})")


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


SQUARE_PX = 32.0
"""simulate --images's default distance puts the camera where a board square is this wide."""

IMAGE_POSES = (30, 20)
"""simulate --images's default numbers of calibration and held-out images (--poses, --heldout)."""

MAX_IMAGE_PX = 25_000_000
"""The largest camera simulate --images renders, pixels per image (its rays, 2 x 2 samples a
pixel in float32, take about 40 times that in bytes)."""

MAX_RENDERED_PX = 1_000_000_000
"""The pixels of all the images simulate --images renders (held in memory, 8 bits each, until
they are written: 1 GB; 2,500 images of 800 x 500 px)."""


DISTANCE_RANGE_MM = (200.0, 10_000.0)
"""simulate --images's camera distances from the flange (--distance-mm)."""


def _default_distance_mm(focal_px: float, spacing_mm: float, board: str) -> float:
    """Where a board square is :data:`SQUARE_PX` wide, inside :data:`DISTANCE_RANGE_MM`."""
    from ta40_pin.errors import ParameterError

    distance_mm = focal_px * spacing_mm / SQUARE_PX
    low, high = DISTANCE_RANGE_MM
    if not low <= distance_mm <= high:
        raise ParameterError(f"--board {board}: its {spacing_mm:g} mm squares put the camera "
                             f"{distance_mm:,.0f} mm from the flange (f square_mm / {SQUARE_PX:g} px), "
                             f"outside {low:,.0f} to {high:,.0f} mm: pass --distance-mm")
    return distance_mm


def _check_image_budget(n_images: int, width: int, height: int, camera: str) -> None:
    """Refuse, before rendering, a set of images too large to hold: ``--poses 1000000`` would
    need 400 GB of 800 x 500 px images, and a 10^10 px camera 160 GB for one image's rays."""
    from ta40_pin.errors import ParameterError

    size = f"{width} x {height} px"
    if width * height > MAX_IMAGE_PX:
        raise ParameterError(f"--camera {camera}: images of {size} are more than simulate --images renders "
                             f"({MAX_IMAGE_PX:,} px each); use a smaller camera_info")
    if n_images * width * height > MAX_RENDERED_PX:
        most = MAX_RENDERED_PX // (width * height)
        raise ParameterError(f"--poses + --heldout: {n_images:,} images of {size} are more than simulate "
                             f"--images holds ({MAX_RENDERED_PX:.0e} px in all): at most {most:,} with "
                             "this camera")


def _refuse_point_options(args: argparse.Namespace) -> None:
    from ta40_pin.errors import ParameterError

    given = [f"--{name.replace('_', '-')}" for name in ("deflection_mm", "harmonic_mrad", "circle_points")
             if getattr(args, name)] + (["--measurement pose"] if args.measurement == "pose" else [])
    if args.images is None and args.camera is not None:
        raise ParameterError("--camera is for --images (a rendered image set); leave it out with --out")
    if args.images is not None and args.camera is None:
        raise ParameterError("--images renders through a camera: pass --camera camera_info.yaml")
    if args.images is not None and given:
        raise ParameterError(f"{', '.join(given)}: not simulated with --images (a rigid arm, a board seen "
                             "by a camera); leave it out or use --out")


def run_images(args: argparse.Namespace) -> int:
    """simulate --images: the output refusals name --images, not --out."""
    from ..spelling import output_named

    with output_named("--images"):
        return _run_images(args)


def _run_images(args: argparse.Namespace) -> int:
    """``simulate --images DIR --camera cam.yaml``."""
    import numpy as np

    from ta40_pin.errors import ParameterError

    from ..images import parse_target_spec
    from ..images.render import RenderOptions
    from ..images.simulated import BOARD_SPEC, write_board_simulation
    from ..instruments import read_camera_info
    from ..kinematic_errors import ErrorModel
    from ..outputs import check_output_dir
    from ..simulation import simulate_board
    from ..workflow import load_robot

    out = check_output_dir(args.images, args.force, inputs=(args.urdf, args.camera))
    intrinsics = read_camera_info(args.camera)
    target = parse_target_spec(args.board or BOARD_SPEC)
    if len(target.ids) < 4:
        raise ParameterError(f"--board {target.spec}: {len(target.ids)} point(s); a board's pose on the tool "
                             "needs a ChArUco board or an image target (a grid of points)")
    given = (args.poses, args.heldout)
    n_poses, n_heldout = (default if n is None else n for default, n in zip(IMAGE_POSES, given))
    _check_image_budget(n_poses + n_heldout, intrinsics.width, intrinsics.height, args.camera)
    robot = load_robot(args.urdf, args.tool_frame)
    focal_px = float(np.sqrt(intrinsics.matrix[0, 0] * intrinsics.matrix[1, 1]))
    distance_mm = args.distance_mm or _default_distance_mm(focal_px, target.spacing_mm, target.spec)
    experiment = simulate_board(ErrorModel(robot), target.points_mm(), n_poses, n_heldout, args.seed,
                                distance_mm=distance_mm, intrinsics=intrinsics)
    options = RenderOptions(blur_px=args.blur_px, noise=args.image_noise, light=0.2, seed=args.seed)
    write_board_simulation(out, robot, experiment, target, intrinsics, options, args.force)
    if args.json:
        print(json.dumps({"out": str(out), "images": n_poses, "heldout_images": n_heldout,
                          "target": target.spec, "camera": args.camera, "seed": args.seed,
                          "robot": {"urdf": robot.source, "tool_frame": robot.tool_frame}}, indent=1))
        return 0
    print(f"wrote {out}: {n_poses} images (images.csv), {n_heldout} held-out (heldout_images.csv), "
          f"target.txt, render.json and truth.json; next: ta40-calib detect {out / 'images.csv'} "
          f"--target {target.spec} --out DIR")
    return 0


def run(args: argparse.Namespace) -> int:
    from ..outputs import check_output_dir
    from ..simulation import CIRCLES_FILE

    _refuse_point_options(args)
    if args.images is not None:
        return run_images(args)
    args.poses, args.heldout = (100 if n is None else n for n in (args.poses, args.heldout))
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
