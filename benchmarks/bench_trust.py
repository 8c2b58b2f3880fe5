"""Does every claim of the default hold? The shared UR5 and the twins of issue 18, in one table.

    python benchmarks/bench_trust.py [--seeds 1] [--json-out PATH]

Everything runs with the defaults a user gets (``calibrate_measurements`` as ``ta40-calib
calibrate``: ``model="auto"``, outlier rejection on, the post-fit guard on):

* **stated vs measured**: the expected held-out measured RMS the calibration states
  (``accuracy --calibration``'s ``heldout_measured_rms_mm``, over the calibrated range) against
  the RMS of |measured - predicted| on held-out poses, and the share of held-out points within
  the 95% ``bound_mm`` (``predict --interval 0.95``). The shared UR5 both ways (calib.csv ->
  valid.csv and valid.csv -> calib.csv) and TA-40 twins for every physical model ``auto`` can
  choose, point and pose data (``bench_stated_accuracy.TWINS``). **Targets: ratio 0.8-1.25,
  coverage 90-99%.**
* **refusals**: the twins of the real calibrations the old guard refused (a fixed camera on a
  TA-40, a 7R arm at commanded angles with its tool point 3 mm off the last axis;
  ``bench_refusals.refusals``): refused by default or not, held-out error by default and with
  ``force``. **Target: none refused, default no worse than force.**
* **against the best geometric fit**: on each held-out half of the UR5, the default's held-out
  RMS against the geometric model's. **Target: at least 10% below.**
* **the published comparison**: calibrated on calib.csv + valid.csv (the 1000 grid poses), the
  mean absolute position error on the 20 random test poses of ``data/ur5_gts3800/test.csv``,
  against the 0.1549 mm that P. Jacobi (master's thesis, Tsinghua University, 2025) reports
  for an MDH calibration plus an attention-based spatial-temporal graph network trained on the
  same grid. **Target: <= 0.080 mm.** Each calibration's wall and CPU time (target under 5 s).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit, environment, positive_int  # noqa: E402
from bench_refusals import refusals  # noqa: E402
from bench_stated_accuracy import TWINS, stated_and_measured, twin  # noqa: E402

from identification.data import MeasurementSet, read_measurements  # noqa: E402
from identification.record import CalibrationRecord  # noqa: E402
from identification.workflow import calibrate_measurements, load_robot  # noqa: E402

UR5 = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"
PUBLISHED_MEAN_MM = 0.1549
"""Jacobi 2025: MDH + attention-based spatial-temporal graph network, UR5, 20 test poses."""


def _timed_record(robot, data, **options) -> tuple[CalibrationRecord, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    calibration = calibrate_measurements(robot, data, **options)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return CalibrationRecord.from_calibration(robot, calibration), wall, cpu


def ur5_halves(robot, sets: dict) -> list[dict]:
    """Both held-out halves: the default's statements and errors, and the geometric fit's."""
    rows = []
    for train, held in (("calib", "valid"), ("valid", "calib")):
        record, wall, cpu = _timed_record(robot, sets[train])
        row = {"calibrated_on": train, "heldout": held, "wall_s": wall, "cpu_s": cpu,
               **stated_and_measured(record, robot, sets[held])}
        geometric, _, _ = _timed_record(robot, sets[train], model="geometric")
        geometric_row = stated_and_measured(geometric, robot, sets[held])
        row["geometric_measured_rms_mm"] = geometric_row["measured_rms_mm"]
        row["below_geometric"] = 1.0 - row["measured_rms_mm"] / row["geometric_measured_rms_mm"]
        rows.append(row)
    return rows


def ur5_test_poses(robot, sets: dict) -> dict:
    """Calibrated on every grid pose, the test poses' mean absolute error."""
    calib, valid, test = sets["calib"], sets["valid"], sets["test"]
    both = MeasurementSet(np.vstack([calib.q_rad, valid.q_rad]),
                          np.vstack([calib.positions_mm, valid.positions_mm]), "<calib.csv + valid.csv>")
    record, wall, cpu = _timed_record(robot, both)
    row = stated_and_measured(record, robot, test)
    from identification.calibrated_model import CalibratedModel

    model = CalibratedModel.from_text(record.model_json, robot)
    errors = np.linalg.norm(model.positions_mm(test.q_rad) - test.positions_mm, axis=1)
    return {**row, "mean_mm": float(errors.mean()), "max_mm": float(errors.max()),
            "published_mean_mm": PUBLISHED_MEAN_MM, "wall_s": wall, "cpu_s": cpu}


def _refusal_rows(cases: dict) -> list[dict]:
    rows = []
    for name, case in cases.items():
        default, force = case["default"], case["force"]
        first = next(iter(default.get("heldout") or force.get("heldout") or {}), None)
        rows.append({"case": name, "refused": default["refused"],
                     "kept_at_nominal": default.get("kept_at_nominal"),
                     "measure": first,
                     "default": None if default["refused"] else default["heldout"][first],
                     "force": None if force["refused"] else force["heldout"][first]})
    return rows


def table(report: dict) -> str:
    lines = ["stated vs measured held-out error (default model):",
             f"  {'case':<34} {'model':<13} {'stated':>8} {'measured':>9} {'ratio':>6} {'cover95':>8}"]
    for r in report["ur5_halves"]:
        lines.append(f"  {'UR5 ' + r['calibrated_on'] + ' -> ' + r['heldout']:<34} {r['model']:<13} "
                     f"{r['expected_rms_mm']:>8.4f} {r['measured_rms_mm']:>9.4f} {r['ratio']:>6.3f} "
                     f"{100 * r['coverage95']:>7.1f}%")
    t = report["ur5_test"]
    lines.append(f"  {'UR5 calib+valid -> test (20)':<34} {t['model']:<13} {t['expected_rms_mm']:>8.4f} "
                 f"{t['measured_rms_mm']:>9.4f} {t['ratio']:>6.3f} {100 * t['coverage95']:>7.1f}%")
    for r in report["twins"]:
        case = f"TA-40 twin {r['measurement']} seed {r['seed']}"
        lines.append(f"  {case:<34} {r['model']:<13} "
                     f"{r['expected_rms_mm']:>8.4f} {r['measured_rms_mm']:>9.4f} {r['ratio']:>6.3f} "
                     f"{100 * r['coverage95']:>7.1f}%")
    ratios = [r["ratio"] for r in report["ur5_halves"] + report["twins"]]
    covers = [r["coverage95"] for r in report["ur5_halves"] + report["twins"]]
    lines += [f"  ratio {min(ratios):.3f}-{max(ratios):.3f} (target 0.8-1.25), coverage "
              f"{100 * min(covers):.1f}-{100 * max(covers):.1f}% (target 90-99%; the 20 test poses aside)",
              "", "refusals by default (held-out error: default | force):"]
    for r in report["refusals"]:
        shown = (f"refused: {r['refused']}" if r["refused"] else
                 f"{r['default']:.4f} | {'refused' if r['force'] is None else format(r['force'], '.4f')} "
                 f"({r['measure']}); kept at nominal: {', '.join(r['kept_at_nominal']) or 'none'}")
        lines.append(f"  {r['case']:<28} {shown}")
    lines += ["", "against the best geometric fit (UR5 held-out halves):"]
    for r in report["ur5_halves"]:
        lines.append(f"  {r['calibrated_on']} -> {r['heldout']}: default ({r['model']}) "
                     f"{r['measured_rms_mm']:.4f} mm, geometric {r['geometric_measured_rms_mm']:.4f} mm: "
                     f"{100 * r['below_geometric']:.1f}% "
                     f"below (target >= 10%); {r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU")
    lines += ["", f"published comparison (UR5, 20 test poses, calibrated on the 1000 grid poses, "
                  f"{t['wall_s']:.2f} s wall, {t['cpu_s']:.2f} s CPU):",
              f"  mean absolute error {t['mean_mm']:.4f} mm (max {t['max_mm']:.4f}) with {t['model']}; "
              f"published MDH + graph network {PUBLISHED_MEAN_MM} mm (Jacobi 2025); target <= 0.080 mm"]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=1, help="twin seeds per model and data kind")
    parser.add_argument("--poses", type=positive_int, default=120)
    parser.add_argument("--heldout", type=positive_int, default=400)
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    robot = load_robot(UR5 / "robot.urdf")
    sets = {name: read_measurements(UR5 / f"{name}.csv", 6) for name in ("calib", "valid", "test")}
    report = {
        "benchmark": "trust", "environment": environment(),
        "ur5_halves": ur5_halves(robot, sets), "ur5_test": ur5_test_poses(robot, sets),
        "twins": [twin(name, measurement, seed, args.poses, args.heldout) for name in TWINS
                  for measurement in ("point", "pose") for seed in range(1, args.seeds + 1)],
        "refusals": _refusal_rows(refusals()),
    }
    emit(report, table(report), args.json_out)


if __name__ == "__main__":
    main()
