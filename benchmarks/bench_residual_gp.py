"""The real UR5 with every model and the residual GP: held-out halves, the test poses, time.

``data/ur5_gts3800`` (Jacobi 2025, laser tracker). For each direction of the held-out
halves (calibrated on calib.csv, validated on valid.csv, and the reverse) it prints each
candidate's 5-fold CV RMS, its held-out RMS through ``validate`` (the complete model of
model.json) and what ``auto`` chose; then the calibration on calib.csv + valid.csv (1000
grid poses) and the mean absolute position error on the 20 random test poses, against
the published MDH + attention-based graph network (0.1549 mm). Times are wall seconds of
``calibrate_measurements`` and its CPU seconds (one BLAS thread: the time on an idle core;
the first call includes importing scikit-learn).

**Targets (issue 18): held-out at least 10% below the best geometric fit; test.csv mean
<= 0.080 mm; each calibration under 5 s.**

    python benchmarks/bench_residual_gp.py [--json-out benchmarks/results/residual_gp.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit, environment  # noqa: E402

from identification.calibrated_model import CalibratedModel  # noqa: E402
from identification.data import MeasurementSet, read_measurements  # noqa: E402
from identification.metrics import rms  # noqa: E402
from identification.record import CalibrationRecord  # noqa: E402
from identification.terms import MODELS  # noqa: E402
from identification.validation import validate  # noqa: E402
from identification.workflow import calibrate_measurements, load_robot  # noqa: E402

DATA = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"
PUBLISHED_MEAN_MM = 0.1549


def _calibrate(robot, data, model):
    """(calibration, (wall s, CPU s)): on a busy machine the CPU time is the one to compare."""
    t0, c0 = time.perf_counter(), time.process_time()
    calibration = calibrate_measurements(robot, data, model=model)
    return calibration, (time.perf_counter() - t0, time.process_time() - c0)


def halves(robot, sets):
    """Per direction: {model: held-out RMS mm}, auto's candidates and choice, seconds."""
    out = []
    for train, held in (("calib", "valid"), ("valid", "calib")):
        auto, seconds = _calibrate(robot, sets[train], "auto")
        record = CalibrationRecord.from_calibration(robot, auto)
        heldout = {"auto": validate(record, sets[held]).after["rms_mm"]}
        for name in (*MODELS, auto.selection.chosen.removesuffix("+gp") + "+gp"):
            calibration, _ = _calibrate(robot, sets[train], name)
            record = CalibrationRecord.from_calibration(robot, calibration)
            heldout[name] = validate(record, sets[held]).after["rms_mm"]
        out.append({"calibrated_on": train, "heldout": held, "auto_chose": auto.selection.chosen,
                    "auto_s": seconds, "heldout_rms_mm": heldout,
                    "cv_rms_mm": {c.name: c.cv_rms for c in auto.selection.candidates}})
    return out


def test_poses(robot, sets):
    calib, valid = sets["calib"], sets["valid"]
    both = MeasurementSet(np.vstack([calib.q_rad, valid.q_rad]),
                          np.vstack([calib.positions_mm, valid.positions_mm]), "<calib+valid>")
    calibration, seconds = _calibrate(robot, both, "auto")
    record = CalibrationRecord.from_calibration(robot, calibration)
    model = CalibratedModel.from_text(record.model_json, robot)
    physical = CalibratedModel.from_result(calibration.result)
    test, gp = sets["test"], model.residual_gp
    errors = np.linalg.norm(model.positions_mm(test.q_rad) - test.positions_mm, axis=1)
    without = np.linalg.norm(physical.positions_mm(test.q_rad) - test.positions_mm, axis=1)
    return {"chosen": model.name, "seconds": seconds, "mean_mm": float(errors.mean()),
            "rms_mm": rms(errors), "mean_without_gp_mm": float(without.mean()),
            "published_mean_mm": PUBLISHED_MEAN_MM,
            "std_mm_mean": float(model.position_std_mm(test.q_rad).mean()),
            "length_scales_rad": None if gp is None else gp.length_scales_rad.tolist()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json-out", type=Path)
    args = p.parse_args(argv)
    robot = load_robot(DATA / "robot.urdf")
    sets = {name: read_measurements(DATA / f"{name}.csv", 6) for name in ("calib", "valid", "test")}
    rows, test = halves(robot, sets), test_poses(robot, sets)
    lines = []
    for r in rows:
        wall, cpu = r["auto_s"]
        lines.append(f"calibrated on {r['calibrated_on']}.csv, held out {r['heldout']}.csv: auto chose "
                     f"{r['auto_chose']} ({wall:.2f} s wall, {cpu:.2f} s CPU)")
        lines += [f"  {name:14s} CV {r['cv_rms_mm'].get(name, float('nan')):.4f}  held-out {rms:.4f} mm"
                  for name, rms in r["heldout_rms_mm"].items()]
    wall, cpu = test["seconds"]
    lines.append(f"calib+valid -> test.csv: {test['chosen']}, mean {test['mean_mm']:.4f} mm (without the GP "
                 f"{test['mean_without_gp_mm']:.4f}; published {PUBLISHED_MEAN_MM} mm), RMS "
                 f"{test['rms_mm']:.4f} mm, mean std {test['std_mm_mean']:.4f} mm, {wall:.2f} s wall, "
                 f"{cpu:.2f} s CPU")
    if test["length_scales_rad"]:  # which joints carry the residual (100 rad: none)
        lines.append("  GP length scales, rad: " + ", ".join(f"q{i + 1} {v:.3g}"
                                                          for i, v in enumerate(test["length_scales_rad"])))
    emit({"benchmark": "residual_gp", "halves": rows, "test": test, "environment": environment()},
         "\n".join(lines), args.json_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
