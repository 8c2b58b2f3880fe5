"""``ta40-calib export-ros DIR --out PKG/``: a ROS description folder (:mod:`identification.ros_export`)."""

from __future__ import annotations

import argparse

from .args import force_arg

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    import sys

    from ..ros_export import export_ros

    result = export_ros(args.dir, args.out, args.force, args.accept_modified)  # the directory checked
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"wrote {args.out}: " + ", ".join(str(path.relative_to(args.out)) for path in result.files))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``export-ros`` to the command line's subcommands."""
    p = sub.add_parser("export-ros", help="the calibrated arm as a ROS description folder (and UR's "
                                          "kinematics.yaml)")
    p.add_argument("dir", help="a calibration directory written by calibrate")
    p.add_argument("--out", required=True, help="the folder to write: urdf/calibrated.urdf (rooted at "
                                                "the robot's base), config/kinematics.yaml for a UR arm, "
                                                "README.md")
    force_arg(p, "replace --out if it is a previous output of export-ros (never an input or anything else)")
    p.set_defaults(run=run)
