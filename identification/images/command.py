"""``ta40-calib detect IMAGES.csv --target SPEC --out DIR``: targets found in images, written as
a camera measurement file (DIR/pixels.csv) and the target's geometry (DIR/target.json);
:mod:`identification.images.detect`. ``register(sub)`` adds the command, ``run(args)`` runs it."""

from __future__ import annotations

import argparse
import os

__all__ = ["register", "run"]


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of processes, got {text!r}") from None
    if not 1 <= value <= 1024:
        raise argparse.ArgumentTypeError(f"must be 1 to 1024, got {value}")
    return value


def run(args: argparse.Namespace) -> int:
    from .detect import detect_images

    result = detect_images(args.images, args.target, args.out, workers=args.workers, force=args.force)
    rejected = [r for r in result.reports if r.rejected is not None]
    found = sum(r.points_found for r in result.reports if r.rejected is None)
    width, height = result.image_size
    print(f"wrote {args.out}/pixels.csv and target.json: {len(result.reports)} images ({width} x {height} "
          f"px), {found} points found ({len(result.target.ids)} per image), {len(rejected)} image(s) skipped")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``detect`` to the command line's subcommands."""
    p = sub.add_parser("detect", help="find a target (ChArUco, image, circle) in images: pixels to calibrate")
    p.add_argument("images", help="IMAGES.csv: header image,q1,...,qn; image files relative to it")
    p.add_argument("--target", required=True, metavar="SPEC",
                   help="charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100, "
                        "image:FILE.png,width_mm=W or circle:diameter_mm=D")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="the directory to write (pixels.csv, target.json)")
    p.add_argument("--workers", type=_workers, default=os.cpu_count() or 1, metavar="N",
                   help="processes detecting images (default every core)")
    p.add_argument("--force", action="store_true", help="replace DIR if a previous detect wrote it")
    p.set_defaults(run=run)
