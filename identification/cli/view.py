"""``ta40-calib view DIR``: a calibration in 3D (meshcat), written as one HTML file
(:mod:`identification.scene`)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .args import FORCE_FILE, force_arg

if TYPE_CHECKING:
    from ..scene import SceneHTML

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``view`` to the command line's subcommands."""
    p = sub.add_parser("view", help="see a calibration in 3D (meshcat), and write it as one HTML file")
    p.add_argument("directory", help="directory written by calibrate (calibrated.urdf, report.json)")
    p.add_argument("--out", help="where to write the static HTML (default: DIRECTORY/scene.html, "
                                 "rewritten each run)")
    force_arg(p, FORCE_FILE)
    p.add_argument("--no-serve", action="store_true",
                   help="only write the HTML, do not serve the live scene")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ta40_pin.viewer import MeshcatServer, ViewerError

    from ..outputs import check_output_file, interrupt_answered
    from ..record import CalibrationRecord
    from ..scene import write_scene_html

    directory = Path(args.directory)
    inputs = [directory / name for name in ("calibrated.urdf", "nominal.urdf", "report.json", "poses.csv")]
    own = (directory / "scene.html",)  # rewritten by each run
    out = check_output_file(Path(args.out) if args.out else own[0], inputs, args.force, own)
    record = CalibrationRecord.read(directory, args.accept_modified)
    if args.no_serve:  # the file alone: built in this process, no server
        _print_written(write_scene_html(record, out))
        return 0
    with MeshcatServer() as server:
        _print_written(write_scene_html(record, out, server))
        args.progress.idle()  # serving: no stage under way
        try:  # from the moment the URL is out, Ctrl-C stops the server (and is no error)
            print(f"meshcat is serving the scene at {server.web_url} (this machine only); "
                  "Ctrl-C to stop", flush=True)
            while server.running:
                time.sleep(0.5)
        except KeyboardInterrupt:
            interrupt_answered()  # the end asked for: not raised again while the server stops
            print("stopped")
            return 0
    raise ViewerError("the meshcat server stopped unexpectedly")


def _print_written(written: SceneHTML) -> None:
    scene = written.scene
    outliers = f", {scene.n_outliers} outliers" if scene.n_outliers else ""
    drawn = "" if scene.n_measured == scene.n_poses else f" ({scene.n_measured} drawn)"
    print(f"wrote {written.path} ({written.size_bytes / 1e6:.1f} MB): {scene.n_poses} poses{drawn}, "
          f"residuals drawn x{scene.residual_scale:g}{outliers}")
