"""``ta40-calib rehearse POSES.csv --trials T``: Monte-Carlo rehearsal (:mod:`identification.rehearsal`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from .args import (
    angle_unit_arg,
    check_input,
    non_negative,
    read_poses,
    robot_args,
    seed_arg,
    stated_noise,
    strict_arg,
    whole_number,
)

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..kinematic_errors import ErrorModel
    from ..metrics import rms
    from ..rehearsal import RehearsalSetup, rehearse
    from ..workflow import load_robot

    # the trials' own stage-by-stage log is not this command's progress: the bar (on a terminal) is
    logging.getLogger("identification").setLevel(logging.WARNING)
    em = ErrorModel(load_robot(args.urdf, args.tool_frame))
    table = read_poses(args.poses, em.n_joints, args.angle_unit, em.joint_types)
    check_input(em, table, args.strict)
    q = table.q_rad
    setup = RehearsalSetup(q, args.urdf, args.tool_frame, args.noise_mm, args.outlier_fraction)
    bar = None
    if sys.stderr.isatty():  # a bar on a terminal only: never in a log or a pipe
        from tqdm import tqdm

        bar = tqdm(total=args.trials, desc="trials", unit="trial", file=sys.stderr, leave=False)
    try:
        result = rehearse(setup, args.trials, args.seed, args.workers, args.scheduler,
                          progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    values = result.heldout_rms_mm
    done = values[np.isfinite(values)]
    quantiles = np.percentile(done, [5, 50, 95]) if len(done) else np.full(3, np.nan)
    if args.json:
        print(json.dumps({
            "poses": len(q), "trials": args.trials, "seed": args.seed, "noise_mm": args.noise_mm,
            "outlier_fraction": args.outlier_fraction,
            "heldout_rms_mm": [None if not np.isfinite(v) else float(v) for v in values],
            "predicted_rms_mm": result.predicted_rms_mm, "predicted_bound95_mm": result.predicted_bound95_mm,
            "coverage": result.coverage, "failures": [t.failure for t in result.trials if t.failure],
        }, indent=1))
        return 0
    where = f"on {args.scheduler}" if args.scheduler else "locally"
    print(f"{args.trials} simulated calibrations of {len(q)} poses from {args.poses} ({where}; noise "
          f"{args.noise_mm:g} mm, {100 * args.outlier_fraction:g}% blunders, seed {args.seed})")
    print(f"held-out RMS: median {quantiles[1]:.4g} mm, 5-95% {quantiles[0]:.4g}-{quantiles[2]:.4g} mm, "
          f"root mean square {rms(done):.4g} mm; predicted "
          f"{result.predicted_rms_mm:.4g} mm (Cramer-Rao)")
    print(f"coverage: {100 * result.coverage:.0f}% of trials below their predicted 95% bound "
          f"({result.predicted_bound95_mm:.4g} mm for all {len(q)} poses; that of the poses kept where "
          "blunders were left out)"
          + (f"; {result.failures} failed" if result.failures else ""))
    return 0


def _scheduler(text: str) -> str:
    """An argparse type: tcp://HOST:PORT (identification.rehearsal.check_scheduler_address)."""
    from ta40_pin.errors import ParameterError

    from ..rehearsal import check_scheduler_address

    try:
        return check_scheduler_address(text)
    except ParameterError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--scheduler ")) from None


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rehearse`` to the command line's subcommands."""

    p = sub.add_parser("rehearse", help="simulate calibrations from a pose set: held-out accuracy, coverage")
    p.add_argument("poses", help="CSV with header q1,...,qn (rad): the poses to be measured")
    p.add_argument("--trials", type=whole_number(1, 10_000), default=100, metavar="T",
                   help="simulated arms (default 100, at most 10,000)")
    p.add_argument("--noise-mm", type=stated_noise("mm"), default=0.05,
                   help="instrument noise per coordinate, mm (0.0001 to 100; default 0.05)")
    p.add_argument("--outlier-fraction", type=non_negative, default=0.0, metavar="F",
                   help="fraction of rows displaced by 2-10 mm (blunders), below 0.5 (default 0)")
    p.add_argument("--scheduler", metavar="ADDRESS", type=_scheduler,
                   help="run the trials on this Dask cluster (tcp://HOST:PORT, tried for 5 s; needs the "
                        "cluster extra)")
    p.add_argument("--workers", type=whole_number(1, 256),
                   help="local worker processes (default: one per core, at most 256)")
    robot_args(p)
    angle_unit_arg(p)
    strict_arg(p)
    seed_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)
