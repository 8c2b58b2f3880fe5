"""``ta40-calib demo``: simulate, calibrate and validate a TA-40, with a summary."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .args import force_arg, json_arg, simulation_args
from .simulate import simulated, write_simulation
from .summaries import calibration_summary, print_calibration, print_validation, warn

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``demo`` to the command line's subcommands."""
    p = sub.add_parser("demo", help="simulate, calibrate and validate a TA-40, with a summary")
    simulation_args(p)
    p.add_argument("--out", help="directory to keep the demo's files in, as data/ and calibration/ "
                                 "(default: a temporary directory, removed at the end)")
    force_arg(p, "replace data/ and calibration/ in --out if they hold a previous output of ta40-calib")
    json_arg(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ta40_pin.files import parents_made_for

    from ..outputs import check_output_dir

    if args.out is None:  # the files live as long as the command: no folder left per run
        with tempfile.TemporaryDirectory(prefix="ta40-demo-") as scratch:
            summary = _run_demo(args, Path(scratch), keep=False)
        if not args.json:
            print("the demo's files were in a temporary directory, now removed; "
                  "pass --out DIR to keep them")
    else:
        out = Path(args.out)
        for part in ("data", "calibration"):
            check_output_dir(out / part, args.force, inputs=(args.urdf,))
        with parents_made_for(out / "data"):  # stopped before its calibration is written: nothing left
            summary = _run_demo(args, out, keep=True)
    if args.json:
        print(json.dumps(summary, indent=1))
    return 0


def _run_demo(args: argparse.Namespace, out: Path, keep: bool) -> dict:
    """Simulate into out/data, calibrate into out/calibration, validate; print (unless --json)
    and return the summary."""
    import numpy as np

    from ..data import read_measurements
    from ..metrics import rms
    from ..record import CalibrationRecord
    from ..validation import validate
    from ..workflow import calibrate_measurements

    robot, experiment = simulated(args)
    distance_m = float(np.linalg.norm(experiment.instrument.translation_mm) / 1e3)
    if not args.json:
        print(f"{robot.source} ({robot.tool_frame}): a random arm with errors of about 1 mm and 0.2 deg "
              f"on every frame, seen by an instrument {distance_m:.2f} m away, noise {args.noise_mm} mm")
    with _replaced_together(out / "data") if keep else contextlib.nullcontext():
        simulation = write_simulation(out / "data", robot, experiment, args.force)
        data = read_measurements(out / "data" / "calibration.csv", experiment.calibration.n_joints)
        calibration = calibrate_measurements(robot, data, model="geometric")  # the demo's arm is geometric
        record = CalibrationRecord.from_calibration(robot, calibration)
        record.write(out / "calibration", force=args.force)
    warn(calibration)
    result = calibration.result
    heldout = read_measurements(out / "data" / "heldout.csv", experiment.heldout.n_joints)
    check = validate(record, heldout, robot)
    truth_rms_mm = rms(result.predict_mm(heldout.q_rad) - experiment.heldout_true_mm)
    predicted_rms_mm = result.predicted_rms_mm(heldout.q_rad, args.noise_mm)
    if not args.json:
        print_calibration(calibration, out / "calibration" if keep else None)
        print_validation(check)
        print(f"against the true arm: RMS {truth_rms_mm:.4f} mm; Cramer-Rao "
              f"prediction {predicted_rms_mm:.4f} mm")
    return {
        "out": str(out) if keep else None,
        "instrument_distance_m": distance_m,
        "simulation": {**simulation, "files": simulation["files"] if keep else []},
        "calibration": calibration_summary(record, out / "calibration" if keep else None),
        "validation": {"n_poses": check.n_poses, "before": check.before, "after": check.after},
        "true_arm_rms_mm": truth_rms_mm,
        "cramer_rao_rms_mm": predicted_rms_mm,
    }


@contextlib.contextmanager
def _replaced_together(data_dir: Path) -> Iterator[None]:
    """data/ and calibration/ are one output: a previous data/ is moved aside while the block
    writes both, and put back should it fail (the new data/ removed; calibration/ is written
    last, atomically); dropped once it succeeds."""
    from ..outputs import signals_held

    aside = None
    with signals_held():  # named as atomic_output_dir's: a killed run's is removed by the next
        if data_dir.exists():
            aside = Path(tempfile.mkdtemp(prefix=f".{data_dir.name}.old-{os.getpid()}-", dir=data_dir.parent))
            data_dir.rename(aside / data_dir.name)
    try:
        yield
    except BaseException:
        with signals_held():  # a second Ctrl-C waits until the previous data/ is back
            shutil.rmtree(data_dir, ignore_errors=True)
            if aside is not None:
                (aside / data_dir.name).rename(data_dir)
                aside.rmdir()
        raise
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)
