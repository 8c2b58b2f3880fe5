"""``ta40-calib report DIR``: an HTML page with figures from a calibration directory
(:mod:`identification.report`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from .args import MAX_TOLERANCE_MM, force_arg, tolerance_mm
from .history import DEFAULT_TOLERANCE_MM

if TYPE_CHECKING:
    from ..report import HistoryTrend

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``report`` to the command line's subcommands."""
    p = sub.add_parser("report", help="an HTML page with figures from a calibration directory")
    p.add_argument("dir", help="a directory written by calibrate (holds report.json)")
    force_arg(p, "replace DIR/report if it holds a previous report")
    p.add_argument("--history", metavar="DB",
                   help="draw the robot's calibrations over time from this history (calibrate --history "
                        "writes it; opened read-only)")
    p.add_argument("--robot", metavar="ID",
                   help="with --history: the arm whose calibrations to draw (default: the one this "
                        "calibration is stored under)")
    p.add_argument("--tolerance-mm", type=tolerance_mm, default=DEFAULT_TOLERANCE_MM, metavar="MM",
                   help="with --history: the RMS tool-position change accepted between two calibrations, "
                        f"mm (default {DEFAULT_TOLERANCE_MM:g}, as history --diff; at most "
                        f"{MAX_TOLERANCE_MM:g})")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..outputs import check_output_dir, check_output_file
    from ..record import CalibrationRecord
    from ..report import REPORT_DIR, SCENE, write_report

    out = check_output_dir(Path(args.dir) / REPORT_DIR, args.force)
    scene = check_output_file(Path(args.dir) / SCENE, force=True, own=(Path(args.dir) / SCENE,))
    record = CalibrationRecord.read(args.dir, args.accept_modified)  # a bad directory fails before any write
    trend = _trend(args)
    if args.force or not scene.exists():  # the report embeds the 3D scene: export it first
        from ..scene import write_scene_html

        write_scene_html(record, scene)
        print(f"wrote {scene} (the 3D scene)")
    page = write_report(record, out, force=args.force, scene=scene, history=trend)
    print(f"wrote {page} (open it in a browser)")
    return 0


def _trend(args: argparse.Namespace) -> HistoryTrend | None:
    """The robot's calibrations from ``--history`` (None without it), before anything is written."""
    from ta40_pin.errors import ParameterError

    if args.history is None:
        if args.robot is not None:
            raise ParameterError("--robot ID goes with --history DB")
        return None
    from ..report import history_trend

    report_json = (Path(args.dir) / "report.json").read_text(encoding="utf-8")
    return history_trend(args.history, report_json, args.robot, args.tolerance_mm)
