"""``ta40-calib make-urdf``: regenerate urdf/ta40.urdf from the DH table (:mod:`ta40_pin.urdf_gen`)."""

from __future__ import annotations

import argparse

from .args import FORCE_FILE, force_arg

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``make-urdf`` to the command line's subcommands."""
    p = sub.add_parser("make-urdf", help="regenerate urdf/ta40.urdf from the DH table")
    p.add_argument("--out", help="where to write (default: the bundled urdf/ta40.urdf, rewritten each run)")
    force_arg(p, FORCE_FILE)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ta40_pin.dh import TA40_DH
    from ta40_pin.urdf_gen import TA40_URDF_PATH, dh_to_urdf

    from ..outputs import write_output_file

    out = write_output_file(args.out or TA40_URDF_PATH, dh_to_urdf(TA40_DH), force=args.force,
                            own=(TA40_URDF_PATH,))
    print(f"wrote {out}")
    return 0
