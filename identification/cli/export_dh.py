"""``ta40-calib export-dh DIR --out dh.json``: the calibrated DH table (:mod:`identification.dh_export`)."""

from __future__ import annotations

import argparse

from .args import FORCE_FILE, MAX_CONFIGURATIONS, force_arg, whole_number

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    import sys

    from ..dh_export import PARALLEL_DEG, export_calibration, max_difference_mm
    from ..outputs import check_output_file, write_output_file
    from ..record import CalibrationRecord
    from ..urdf_gap import urdf_gap, urdf_gap_warning

    out = check_output_file(args.out, (args.dir,), args.force)
    record = CalibrationRecord.read(args.dir, args.accept_modified)
    table = export_calibration(record)
    difference = max_difference_mm(table, record.calibrated_robot(), args.configurations)
    gap = urdf_gap(record)
    write_output_file(out, table.to_json(), (args.dir,), args.force)
    hayati = [row.name for row in table.joints if row.hayati]
    print(f"wrote {out}: {len(table.joints)} joints, Hayati beta on "
          f"{', '.join(hayati) if hayati else 'no joint'} (axes parallel to the next within "
          f"{PARALLEL_DEG:g} deg)")
    held = ("every error of the calibration is in the table" if gap is None else
            f"the table holds the geometric part of the {gap.model} model only: its joint terms "
            "and residual model are in model.json")
    print(f"largest tool-position difference to calibrated.urdf over {args.configurations} random "
          f"configurations: {difference:.3g} mm ({held})")
    warning = urdf_gap_warning(gap)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    elif gap is not None:
        print(gap.describe())
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``export-dh`` to the command line's subcommands."""

    p = sub.add_parser("export-dh", help="the calibrated arm as a DH table (JSON) for a controller")
    p.add_argument("dir", help="a directory written by calibrate (report.json, calibrated.urdf)")
    p.add_argument("--out", required=True, help="the JSON file to write (dh.json)")
    force_arg(p, FORCE_FILE)
    p.add_argument("--configurations", type=whole_number(1, MAX_CONFIGURATIONS), default=1000, metavar="N",
                   help="random configurations the table is checked at against calibrated.urdf "
                        f"(default 1000, at most {MAX_CONFIGURATIONS:,})")
    p.set_defaults(run=run)
