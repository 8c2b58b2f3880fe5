"""``ta40-calib import-bag BAG --joints TOPIC --measurement TOPIC --out data.csv``: a ROS bag
to a measurement CSV (:mod:`identification.bags`)."""

from __future__ import annotations

import argparse

from .args import FORCE_FILE, force_arg, positive_float, robot_args

__all__ = ["register", "run", "DEFAULT_STILL_RAD_S", "DEFAULT_SETTLE_S"]

DEFAULT_STILL_RAD_S, DEFAULT_SETTLE_S = 0.002, 0.5
"""identification.bags's defaults, spelled out so that ``--help`` loads no numpy (a test ties them)."""


def run(args: argparse.Namespace) -> int:
    """Import the bag, print what was kept and what was left out (with why)."""
    from ta40_pin.errors import ParameterError

    from ..bags import import_bag
    from ..workflow import load_robot

    if (args.measurement is None) == (args.images is None):
        raise ParameterError("import-bag takes one of --measurement TOPIC (a CSV) and --images TOPIC "
                             "(a folder)")
    if args.camera_info is not None and args.images is None:
        raise ParameterError("--camera-info goes with --images")
    robot = load_robot(args.urdf, args.tool_frame)
    if args.images is not None:
        from ..bag_images import import_bag_images

        images = import_bag_images(args.bag, args.joints, args.images, robot, args.out, args.camera_info,
                                   args.still_rad_s, args.settle_s, args.force)
        print("\n".join(images.summary()))
        return 0
    result = import_bag(args.bag, args.joints, args.measurement, robot, args.out,
                        child_frame=args.child_frame, still_rad_s=args.still_rad_s,
                        settle_s=args.settle_s, clock_offset_s=args.clock_offset_s,
                        position_only=args.position_only, force=args.force)
    print("\n".join(result.summary()))
    return 0


def _seconds(text: str) -> float:
    value = float(text)
    if not abs(value) < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds, got {text}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``import-bag`` to the command line's subcommands."""
    p = sub.add_parser("import-bag", help="a ROS 1 or ROS 2 bag (joint states and an instrument's "
                                          "points or poses) to a measurement CSV")
    p.add_argument("bag", help="a ROS 2 bag directory (sqlite3 or mcap) or a ROS 1 .bag file")
    p.add_argument("--joints", required=True, metavar="TOPIC", help="the sensor_msgs/JointState topic")
    p.add_argument("--measurement", metavar="TOPIC",
                   help="a geometry_msgs PointStamped, PoseStamped or TransformStamped topic, or /tf: "
                        "--out is then a measurement CSV")
    p.add_argument("--images", metavar="TOPIC",
                   help="a sensor_msgs/Image topic instead: --out is then a folder of one PNG per still "
                        "window and images.csv (image,q1..qn) for ta40-calib detect")
    p.add_argument("--camera-info", metavar="TOPIC",
                   help="with --images, a sensor_msgs/CameraInfo topic written as camera_info.yaml")
    p.add_argument("--child-frame", metavar="FRAME",
                   help="the child frame of the transforms to use (/tf, or several in one topic)")
    robot_args(p)  # its chain's joint names are looked up in the joint states
    p.add_argument("--out", required=True, help="the CSV to write (data.csv); with --images, the folder")
    p.add_argument("--still-rad-s", type=positive_float, default=DEFAULT_STILL_RAD_S, metavar="RAD_S",
                   help=f"joint speed below which the arm stands still, rad/s (m/s for a prismatic "
                        f"joint; default {DEFAULT_STILL_RAD_S:g})")
    p.add_argument("--settle-s", type=positive_float, default=DEFAULT_SETTLE_S, metavar="S",
                   help=f"how long the arm stands still before its measurements count, s "
                        f"(default {DEFAULT_SETTLE_S:g})")
    p.add_argument("--clock-offset-s", type=_seconds, metavar="S",
                   help="the measurement topic's clock minus the joints', s (default: estimated from "
                        "header stamps against the bag's receive times)")
    p.add_argument("--position-only", action="store_true",
                   help="write points from pose messages (leave their orientation out)")
    force_arg(p, FORCE_FILE)
    p.set_defaults(run=run)
