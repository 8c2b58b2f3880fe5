"""Benchmark: the accuracy a calibration states against the accuracy it has on held-out data.

    python benchmarks/bench_stated_accuracy.py [--seeds 3] [--poses 120] [--heldout 400]
                                               [--json-out PATH]

For the shared UR5 (calibrated on ``data/ur5_gts3800/calib.csv`` with the default model,
held out ``valid.csv``) and for TA-40 twins, one per model ``auto`` can choose (point and
pose data, 0.05 mm noise), it prints:

* **model error**: the model's RMS error against the true arm over the calibrated range
  (``accuracy --calibration``'s ``model_error_rms_mm``); for the UR5 also over the URDF
  limits (``--workspace limits``), which extrapolates the joint terms;
* **expected**: the expected held-out measured RMS (``heldout_measured_rms_mm``: the model's
  error plus the fit's scatter, over the calibrated range);
* **measured**: the RMS of |measured - predicted| on the held-out poses, computed here from
  the measurements and ``CalibratedModel.positions_mm``;
* **ratio** expected / measured (target 0.8-1.25) and **coverage**: the share of held-out
  points within the 95% ``bound_mm`` (target 90-99%).

The twins: geometric errors (1 mm, 0.2 deg), plus gravity compliance (0.5 mm RMS tool
deflection) and/or transmission harmonics of orders 1 and 2 (0.2 mrad; 0.1 mrad for
``harmonic1``, whose second harmonics stay in its scatter as model error).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import emit, environment, positive_int

from identification.accuracy import record_prediction
from identification.calibrated_model import CalibratedModel
from identification.data import read_measurements
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.terms.nongeometric import MODELS
from identification.workflow import calibrate_measurements, load_robot

UR5 = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"
TWINS = {"geometric": {}, "compliance": {"deflection_mm": 0.5}, "harmonic1": {"harmonic_mrad": 0.1},
         "harmonic": {"harmonic_mrad": 0.2}, "full": {"deflection_mm": 0.5, "harmonic_mrad": 0.2},
         "coupled": {"harmonic_mrad": 0.2}}


def stated_and_measured(record: CalibrationRecord, robot, heldout) -> dict:
    """The record's statements over the calibrated range against its held-out errors."""
    prediction, _ = record_prediction(record)
    model = CalibratedModel.from_text(record.model_json, robot)
    errors = np.linalg.norm(model.positions_mm(heldout.q_rad) - heldout.positions_mm, axis=1)
    measured = rms(errors)
    return {"model": model.name, "model_error_rms_mm": prediction.rms_mm,
            "expected_rms_mm": prediction.heldout_measured_rms_mm, "measured_rms_mm": measured,
            "ratio": prediction.heldout_measured_rms_mm / measured,
            "coverage95": float(np.mean(errors <= model.bound_mm(heldout.q_rad, 0.95)))}


def ur5() -> dict:
    robot = load_robot(UR5 / "robot.urdf")
    calib, valid = (read_measurements(UR5 / name, 6) for name in ("calib.csv", "valid.csv"))
    record = CalibrationRecord.from_calibration(robot, calibrate_measurements(robot, calib, model="auto"))
    row = stated_and_measured(record, robot, valid)
    row["model_error_limits_rms_mm"] = record_prediction(record, "limits")[0].rms_mm
    row["model_error_at_valid_rms_mm"] = record_prediction(record, valid.q_rad)[0].rms_mm
    return row


def twin(name: str, measurement: str, seed: int, n_poses: int, n_heldout: int) -> dict:
    robot = load_robot()
    ex = simulate(ErrorModel(robot), n_poses, n_heldout, noise_mm=0.05, seed=seed,
                  measurement=measurement, **TWINS[name])
    fit = calibrate_measurements(robot, ex.calibration, model=name, measurement=measurement)
    return {"measurement": measurement, "seed": seed,
            **stated_and_measured(CalibrationRecord.from_calibration(robot, fit), robot, ex.heldout)}


def table(real: dict, rows: list[dict]) -> str:
    lines = ["shared UR5 (calib.csv -> valid.csv), model " + real["model"] + ":",
             f"  model error over the URDF limits {real['model_error_limits_rms_mm']:.4f} mm, over the "
             f"calibrated range {real['model_error_rms_mm']:.4f} mm, at the valid poses "
             f"{real['model_error_at_valid_rms_mm']:.4f} mm",
             f"  expected held-out measured {real['expected_rms_mm']:.4f} mm, validate "
             f"{real['measured_rms_mm']:.4f} mm, ratio {real['ratio']:.3f}; 95% bound covers "
             f"{100 * real['coverage95']:.1f}%",
             "",
             f"{'twin':<11} {'data':<6} {'seed':>4} {'model err':>10} {'expected':>9} {'measured':>9} "
             f"{'ratio':>6} {'cover95':>8}"]
    for r in rows:
        lines.append(f"{r['model']:<11} {r['measurement']:<6} {r['seed']:>4} "
                     f"{r['model_error_rms_mm']:>10.4f} {r['expected_rms_mm']:>9.4f} "
                     f"{r['measured_rms_mm']:>9.4f} {r['ratio']:>6.3f} {100 * r['coverage95']:>7.1f}%")
    ratios, covers = [r["ratio"] for r in rows], [r["coverage95"] for r in rows]
    lines.append(f"over the twins: ratio {min(ratios):.3f}-{max(ratios):.3f} (target 0.8-1.25), coverage "
                 f"{100 * min(covers):.1f}-{100 * max(covers):.1f}% (target 90-99%)")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=3)
    parser.add_argument("--poses", type=positive_int, default=120)
    parser.add_argument("--heldout", type=positive_int, default=400)
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    real = ur5()
    rows = [twin(name, measurement, seed, args.poses, args.heldout)
            for name in MODELS for measurement in ("point", "pose") for seed in range(1, args.seeds + 1)]
    report = {"benchmark": "stated_accuracy", "environment": environment(), "ur5": real, "twins": rows}
    emit(report, table(real, rows), args.json_out)


if __name__ == "__main__":
    main()
