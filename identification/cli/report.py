"""``ta40-calib report DIR``: an HTML page with figures from a calibration directory
(:mod:`identification.report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .args import force_arg

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``report`` to the command line's subcommands."""
    p = sub.add_parser("report", help="an HTML page with figures from a calibration directory")
    p.add_argument("dir", help="a directory written by calibrate (holds report.json)")
    force_arg(p, "replace DIR/report if it holds a previous report")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..outputs import check_output_dir, check_output_file
    from ..record import CalibrationRecord
    from ..report import REPORT_DIR, SCENE, write_report
    from ..scene import write_scene_html

    out = check_output_dir(Path(args.dir) / REPORT_DIR, args.force)
    scene = check_output_file(Path(args.dir) / SCENE, force=True, own=(Path(args.dir) / SCENE,))
    record = CalibrationRecord.read(args.dir, args.accept_modified)  # a bad directory fails before any write
    if args.force or not scene.exists():  # the report embeds the 3D scene: export it first
        written = write_scene_html(record, scene)
        print(f"wrote {written.path} (the 3D scene)")
    page = write_report(record, out, force=args.force, scene=scene)
    print(f"wrote {page} (open it in a browser)")
    return 0
