"""Benchmark: the px accuracy a camera calibration states against the px error it has held out.

    python benchmarks/bench_camera_accuracy.py [--seeds 3] [--poses 100] [--heldout 400]
                                               [--json-out PATH]

TA-40 camera twins (``simulate_camera``, 0.3 px noise): two targets (tests.test_instruments'
TARGETS_MM) seen through a distorting camera (its CAMERA_INFO's K and D), on a rigid arm (geometric)
and on an arm that sags 1.5 mm RMS at the tool (compliance, and geometric with the sag left
in its scatter); and one target on the last axis through an ideal camera (the twin of
tests/test_no_false_refusals.py). For each it prints:

* **model error**: ``accuracy --calibration --camera``'s ``model_error_rms_px`` (the
  covariance of the parameters and offsets through the pixel Jacobian, over the readings the
  camera sees in the calibrated range);
* **expected**: ``heldout_measured_rms_px`` (plus the fit's scatter sigma px per coordinate);
* **measured**: the RMS over the seen held-out readings of |measured - predicted| pixel,
  computed here from cv2's projection of ``CalibratedModel.target_positions_mm``;
* **ratio** expected / measured (target 0.8-1.25) and **coverage**: the share of held-out
  readings within the 95% ``target_pixel_bound_px`` (target 90-99%).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import emit, environment, positive_int

from identification.calibrated_model import CalibratedModel
from identification.camera_accuracy import record_pixel_prediction
from identification.instruments import CameraIntrinsics, CameraMeasurement
from identification.instruments.camera import project
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import simulate_camera
from identification.workflow import calibrate_measurements, load_robot

TARGETS_MM = [[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0]]
DISTORTING = CameraIntrinsics(np.array([[1200.0, 0.0, 640.0], [0.0, 1210.0, 480.0], [0.0, 0.0, 1.0]]),
                              np.array([0.05, -0.02, 0.001, -0.001, 0.003]), 1280, 960)
"""tests.test_instruments' TARGETS_MM and CAMERA_INFO."""
TWINS = {
    "rigid-geometric": ("geometric", 0.0, TARGETS_MM, False),
    "sagging-geometric": ("geometric", 1.5, TARGETS_MM, False),
    "sagging-compliance": ("compliance", 1.5, TARGETS_MM, False),
    "last-axis-target": ("geometric", 0.0, [[0.0, 0.0, 0.0]], True),
}
"""name -> (model, tool sag mm RMS, targets mm, ideal camera)."""


def twin(name: str, seed: int, n_poses: int, n_heldout: int) -> dict:
    model_name, sag_mm, targets, ideal = TWINS[name]
    robot, camera = load_robot(), CameraIntrinsics.ideal() if ideal else DISTORTING
    ex = simulate_camera(ErrorModel(robot), targets, camera, n_poses, n_heldout, pixel_noise_px=0.3,
                         seed=seed, deflection_mm=sag_mm)
    reading = CameraMeasurement(camera, len(targets), 0.3)
    fit = calibrate_measurements(robot, ex.calibration, measurement=reading, model=model_name)
    record = CalibrationRecord.from_calibration(robot, fit)
    stated, _ = record_pixel_prediction(record, camera)
    model = CalibratedModel.from_text(record.model_json, robot)
    q = ex.heldout.q_rad
    pixels = project(model.target_positions_mm(q).reshape(-1, 3), camera)[0].reshape(len(q), -1, 2)
    errors = np.linalg.norm(ex.heldout.readings.reshape(len(q), -1, 2) - pixels, axis=2)
    seen = np.isfinite(errors)
    measured = rms(errors[seen])
    bound = model.target_pixel_bound_px(q, 0.95, camera)
    return {"twin": name, "model": model_name, "seed": seed, "readings": int(seen.sum()),
            "model_error_rms_px": stated.model_error_rms_px,
            "expected_rms_px": stated.heldout_measured_rms_px,
            "measured_rms_px": measured, "ratio": stated.heldout_measured_rms_px / measured,
            "coverage95": float(np.mean(errors[seen] <= bound[seen]))}


def table(rows: list[dict]) -> str:
    lines = [f"{'twin':<19} {'seed':>4} {'readings':>8} {'model err':>10} {'expected':>9} {'measured':>9} "
             f"{'ratio':>6} {'cover95':>8}   (px)"]
    for r in rows:
        lines.append(f"{r['twin']:<19} {r['seed']:>4} {r['readings']:>8} {r['model_error_rms_px']:>10.4f} "
                     f"{r['expected_rms_px']:>9.4f} {r['measured_rms_px']:>9.4f} {r['ratio']:>6.3f} "
                     f"{100 * r['coverage95']:>7.1f}%")
    ratios, covers = [r["ratio"] for r in rows], [r["coverage95"] for r in rows]
    lines.append(f"over the camera twins: ratio {min(ratios):.3f}-{max(ratios):.3f} (target 0.8-1.25), "
                 f"coverage {100 * min(covers):.1f}-{100 * max(covers):.1f}% (target 90-99%)")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=3)
    parser.add_argument("--poses", type=positive_int, default=100)
    parser.add_argument("--heldout", type=positive_int, default=400)
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    rows = [twin(name, seed, args.poses, args.heldout) for name in TWINS for seed in range(args.seeds)]
    emit({"benchmark": "camera_accuracy", "environment": environment(), "twins": rows}, table(rows),
         args.json_out)


if __name__ == "__main__":
    main()
