"""False refusals and model choice on blunders: the twins of issue 18, parts 3 and 4.

* Refusals: the two real cases the post-fit guard refused, as twins
  (:mod:`identification.simulation`): a fixed camera seeing a TA-40 whose target is on the
  tool point (``simulate_camera``, 100 poses, 0.3 px, seeds 0 and 2), and a Panda measured
  at commanded angles on a 216-pose grid, 2 mm repeatability, its tool point 3 mm off the
  last axis (``simulate_commanded``, seed 6). For each, by default and with ``force``:
  refused or not, the parameters kept at nominal, the held-out error (camera: pixel RMS
  against the noise-free pixels; arm: RMS distance to the measured held-out points, and to
  the positions at the commanded angles), time. **Target: no refusal, default no worse
  than force.**
* Blunders: the real UR5 (``data/ur5_gts3800/calib.csv``) with three 8 mm blunders, and the
  file without those rows: each candidate's CV RMS, the model chosen, the rows left out,
  the calibration time; the clean file's held-out RMS on valid.csv. **Targets: CV within
  2% of the clean rows', the same choice; clean UR5 held-out 0.097 mm.**
* ``--outlier-threshold K`` on the real UR5: the threshold in robust sigmas for K = 2, 3,
  4.5, 6, candidates and rows left out.

    python benchmarks/bench_refusals.py [--json-out PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _common import emit, environment

from identification.checks import ImplausibleEstimateError
from identification.data import MeasurementSet, read_measurements
from identification.instruments import CameraIntrinsics, CameraMeasurement
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.simulation import grid_configurations, simulate_camera, simulate_commanded
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.robots import load_robot_by_name

UR5 = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"
BLUNDER_ROWS = (10, 200, 400)


def _run(robot, data, heldout_errors, **options) -> dict:
    """Calibrate by default and with force: refused, kept at nominal, held-out errors, time."""
    out = {}
    for label, force in (("default", False), ("force", True)):
        start = time.perf_counter()
        try:
            calibration = calibrate_measurements(robot, data, force=force, **options)
        except ImplausibleEstimateError as err:
            out[label] = {"refused": str(err)}
            continue
        out[label] = {"refused": None, "kept_at_nominal": list(calibration.fixed),
                      "heldout": heldout_errors(calibration), "time_s": time.perf_counter() - start}
    return out


def refusals() -> dict:
    robot = load_robot()
    intrinsics = CameraIntrinsics.ideal()
    cases = {}
    for seed in (0, 2):
        twin = simulate_camera(ErrorModel(robot), [[0.0, 0.0, 0.0]], intrinsics, 100, 200, pixel_noise_px=0.3,
                               seed=seed)

        def pixels(calibration, twin=twin) -> dict:
            d = calibration.result.predict_observations(twin.heldout) - twin.heldout_true
            return {"pixel_rms_px": float(np.sqrt(np.nanmean(np.sum(d.reshape(len(d), -1, 2) ** 2, axis=2))))}

        for model in ("geometric", "auto"):
            cases[f"camera seed {seed} {model}"] = _run(robot, twin.calibration, pixels, model=model,
                                                        measurement=CameraMeasurement(intrinsics, 1, 0.3))
    panda = load_robot_by_name("panda")
    panda = load_robot(panda.urdf, panda.tool_frame)
    twin = simulate_commanded(ErrorModel(panda), grid_configurations(ErrorModel(panda)), seed=6)

    def positions(calibration) -> dict:
        predicted = calibration.result.predict_observations(twin.heldout)
        return {"measured_rms_mm": rms(predicted - twin.heldout.positions_mm),
                "commanded_rms_mm": rms(predicted - twin.heldout_true_mm)}

    for model in ("geometric", "auto"):
        cases[f"7R commanded grid {model}"] = _run(panda, twin.calibration, positions, model=model)
    return cases


def blunders() -> dict:
    robot = load_robot(UR5 / "robot.urdf")
    data = read_measurements(UR5 / "calib.csv", 6)
    positions = data.positions_mm.copy()
    directions = np.random.default_rng(0).normal(size=(len(BLUNDER_ROWS), 3))
    positions[list(BLUNDER_ROWS)] += 8.0 * directions / np.linalg.norm(directions, axis=1)[:, None]
    files = {"with 3 blunders": MeasurementSet(data.q_rad, positions, "blunders"),
             "without those rows": data.subset(np.setdiff1d(np.arange(len(data)), BLUNDER_ROWS)),
             "clean file": data}
    valid = read_measurements(UR5 / "valid.csv", 6)
    out = {}
    for name, rows in files.items():
        start = time.perf_counter()
        calibration = calibrate_measurements(robot, rows, model="auto")
        elapsed = time.perf_counter() - start
        selection = calibration.selection
        assert selection is not None
        predicted = calibration.result.predict_observations(valid)
        out[name] = {"chosen": selection.chosen, "time_s": elapsed,
                     "cv_rms_mm": {c.name: c.cv_rms for c in selection.candidates},
                     "left_out_rows": [i + 1 for i in selection.left_out],
                     "outliers": [o.row for o in calibration.outliers],
                     "valid_rms_mm": rms(predicted - valid.positions_mm)}
    return out


def thresholds() -> dict:
    robot = load_robot(UR5 / "robot.urdf")
    data = read_measurements(UR5 / "calib.csv", 6)
    out = {}
    for k in (2.0, 3.0, 4.5, 6.0):
        calibration = calibrate_measurements(robot, data, model="geometric", outlier_threshold=k)
        assert calibration.threshold_mm is not None and calibration.sigma_hat_mm is not None
        out[str(k)] = {"threshold_sigma": calibration.threshold_mm / calibration.sigma_hat_mm,
                       "candidates": len(calibration.kept_candidates) + len(calibration.outliers),
                       "left_out": len(calibration.outliers)}
    return out


def _table(report: dict) -> str:
    lines = ["refusals (default | force):"]
    for name, case in report["refusals"].items():
        cells = []
        for label in ("default", "force"):
            r = case[label]
            cells.append("REFUSED" if r["refused"] else
                         " ".join(f"{k} {v:.4g}" for k, v in r["heldout"].items())
                         + (f" (kept at nominal: {', '.join(r['kept_at_nominal'])})" if r["kept_at_nominal"]
                            else ""))
        lines.append(f"  {name:28s} {cells[0]} | {cells[1]}")
    lines.append("UR5 auto with blunders:")
    for name, b in report["blunders"].items():
        cv = ", ".join(f"{k} {v:.4f}" for k, v in b["cv_rms_mm"].items())
        lines.append(f"  {name:20s} chosen {b['chosen']:10s} CV {cv}; left out {b['left_out_rows']}; "
                     f"valid {b['valid_rms_mm']:.4f} mm; {b['time_s']:.2f} s")
    lines.append("UR5 --outlier-threshold K: " + "; ".join(
        f"K {k}: {t['threshold_sigma']:.3g} sigma, {t['candidates']} candidates, {t['left_out']} left out"
        for k, t in report["thresholds"].items()))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    report = {"environment": environment(), "refusals": refusals(), "blunders": blunders(),
              "thresholds": thresholds()}
    emit(report, _table(report), args.json_out)


if __name__ == "__main__":
    main()
