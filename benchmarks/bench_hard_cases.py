"""Hard cases from real arms: default ``calibrate`` against a plain complete least-squares fit.

Synthetic twins of what real laser-tracker data of other arms did to the defaults, on
the TA-40, a UR5 (three parallel axes) and a Franka Panda (7R), plus the shared real
UR5 subsampled to 50 poses:

* ``frozen``: joint 1 (a torso) spread over 1e-4 rad only (100 poses, 0.05 mm noise);
* ``18 poses``: 18 poses with 0.3 mm noise per coordinate (about 0.5 mm residuals);
* ``deflection``: the true arm sags under gravity (joint compliance times the torques of
  unit masses at the link origins, 0.3 mm RMS at the tool) and is calibrated with the
  geometric model (200 poses, 0.03 mm noise): model error, not blunders;
* ``parallel``: a UR5 with 100 poses at 0.05 mm noise;
* ``real 50``: the real UR5 (data/ur5_gts3800), every 10th row of calib.csv.

For each: ``identification.calibrate_measurements`` with its defaults, and the reference
(:mod:`identification.reference`: scipy ``least_squares`` with ``x_scale="jac"``, the
complete redundant model, every row). Held-out RMS is the distance of the predictions at 300
other poses to their true, noise-free positions (``heldout_true_mm``: the estimation error
alone, which the noise of measured held-out points would dilute: at 0.05 mm noise a ratio of
1.01 against measurements passes a fit with about 12% more estimation error); for the real
UR5, whose truth is not known, to the measured valid.csv. Targets: every case succeeds, no
rows flagged, at most 1.01x the reference's held-out RMS, under 2 s.

    python benchmarks/bench_hard_cases.py [--seeds 3] [--json-out PATH]
"""

from __future__ import annotations

import time
from pathlib import Path

from _common import environment, seeds_main

from identification.data import MeasurementSet, read_measurements
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.reference import plain_fit
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin import CalibrationError
from ta40_pin.robots import example_robots_dir

UR5_DATA = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"


def robots() -> dict:
    return {
        "ta40": load_robot(),
        "ur5": load_robot(UR5_DATA / "robot.urdf"),
        "panda": load_robot(example_robots_dir() / "panda_description/urdf/panda.urdf", "panda_hand"),
    }


CASES = {
    "frozen": dict(n_poses=100, noise_mm=0.05, frozen_joints={0: 1e-4}),
    "18 poses": dict(n_poses=18, noise_mm=0.3),
    "deflection": dict(n_poses=200, noise_mm=0.03, deflection_mm=0.3),
    "parallel": dict(n_poses=100, noise_mm=0.05),
}
ROBOTS_PER_CASE = {"frozen": ("ta40", "ur5", "panda"), "18 poses": ("ta40", "ur5", "panda"),
                   "deflection": ("ta40", "ur5", "panda"), "parallel": ("ur5",)}


def compare(robot, calib: MeasurementSet, heldout: MeasurementSet, heldout_true_mm=None) -> dict:
    """The default calibration of ``calib`` against the plain fit: held-out RMS of each against
    ``heldout_true_mm`` (a simulation's noise-free positions) where given, else against the
    measured ``heldout``."""
    target_mm = heldout.positions_mm if heldout_true_mm is None else heldout_true_mm
    start = time.perf_counter()
    try:
        calibration = calibrate_measurements(robot, calib, model="geometric")
    except CalibrationError as err:
        return {"succeeded": False, "error": str(err)}
    seconds = time.perf_counter() - start
    ref = plain_fit(ErrorModel(robot), calib.q_rad, calib.positions_mm)
    ours = rms(calibration.result.predict_mm(heldout.q_rad) - target_mm)
    theirs = rms(ref.predict_mm(heldout.q_rad) - target_mm)
    return {
        "succeeded": bool(calibration.result.converged),
        "scored_against": "measured" if heldout_true_mm is None else "truth",
        "heldout_rms_mm": ours,
        "reference_heldout_rms_mm": theirs,
        "ratio": ours / theirs,
        "rows_flagged": len(calibration.outliers),
        "parameters_fixed": len(calibration.fixed),
        "seconds": seconds,
    }


def run(seeds: int) -> dict:
    arms = robots()
    rows = []
    for case, options in CASES.items():
        for name in ROBOTS_PER_CASE[case]:
            em = ErrorModel(arms[name])
            for seed in range(seeds):
                ex = simulate(em, n_heldout=300, seed=seed, **options)
                rows.append({"case": case, "robot": name, "seed": seed,
                             **compare(arms[name], ex.calibration, ex.heldout, ex.heldout_true_mm)})
    calib = read_measurements(UR5_DATA / "calib.csv", 6)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    sub = MeasurementSet(calib.q_rad[::10], calib.positions_mm[::10], "calib.csv[::10]")
    rows.append({"case": "real 50", "robot": "ur5 (real)", "seed": 0, **compare(arms["ur5"], sub, valid)})
    return {"benchmark": "hard_cases", "environment": environment(), "rows": rows}


def table(report: dict) -> str:
    lines = [f"{'case':<11} {'robot':<11} {'seed':>4} {'ok':>3} {'held-out mm':>11} {'reference':>9} "
             f"{'ratio':>6} {'flagged':>7} {'fixed':>5} {'s':>5}"]
    for r in report["rows"]:
        if not r["succeeded"]:
            lines.append(f"{r['case']:<11} {r['robot']:<11} {r['seed']:>4}  no {r.get('error', '')[:80]}")
            continue
        lines.append(f"{r['case']:<11} {r['robot']:<11} {r['seed']:>4} {'yes':>3} "
                     f"{r['heldout_rms_mm']:>11.4f} "
                     f"{r['reference_heldout_rms_mm']:>9.4f} {r['ratio']:>6.3f} {r['rows_flagged']:>7} "
                     f"{r['parameters_fixed']:>5} {r['seconds']:>5.2f}")
    ok = [r for r in report["rows"] if r["succeeded"]]
    lines.append(f"{len(ok)} of {len(report['rows'])} succeeded; worst ratio "
                 f"{max(r['ratio'] for r in ok):.4f}; rows flagged {sum(r['rows_flagged'] for r in ok)}; "
                 f"slowest {max(r['seconds'] for r in ok):.2f} s")
    return "\n".join(lines)


def main() -> None:
    seeds_main(__doc__.splitlines()[0], run, table, seeds=3)


if __name__ == "__main__":
    main()
