"""Benchmark: compensated joint commands on the simulated true arm.

    python benchmarks/bench_compensation.py [--seeds 3] [--targets 50] [--json-out PATH]

Per seed, :func:`identification.simulate` draws a true TA-40 (all 42 generalized errors,
1 mm and 0.2 deg) and an instrument 2-3 m away; the default pipeline calibrates it from
100 poses with 0.05 mm noise. Targets are points the true arm reaches (random
configurations within 80% of each joint range), in the instrument frame.
:func:`identification.compensation.compensate` gives, per target, the nominal inverse
kinematics (the registered nominal arm: what a controller without the calibration sends)
and the compensated command (the calibrated URDF). Both are sent to the *true* arm:

* **nominal**: RMS distance from the true tool to the target under the nominal commands,
  about the uncalibrated error;
* **compensated**: the same under the compensated commands;
* **calibration**: the calibration's held-out RMS against the noise-free truth on 200
  random poses: what the compensated commands should reach;
* time per target of ``compensate`` (both inverse kinematics).

Target: compensated RMS within 1.5x the calibration's held-out RMS, nominal RMS more than
10x it.

Reach and speed (``--reach-targets``, default 500): per arm and model (TA-40, UR5 and Panda
geometric; TA-40 with a compliance and with a harmonic model, fitted by ``--model full`` to
an arm that sags 1.5 mm or whose joints carry 1 mrad harmonics), targets from the
calibrated model's own FK at random joints over the whole of each range: how many are
reached (to 1e-6 mm, recomputed on the model), the largest residual and the time per
target of ``compensate``. Target: every one reached, <= 5 ms per target geometric, <= 20 ms
with joint terms.

Start methods (``--start-methods``, only this table): the targets' first stages
(:func:`identification.compensation._solve_all`) in the calling process, in two forked and
in two spawned workers, for 128 and 1000 targets of the TA-40 (geometric and compliance):
seconds, and whether each gives the serial commands bit for bit. Why the workers are forked
(``compensation.START_METHOD``): a spawned worker's start (a Python, numpy, scipy and
Pinocchio imported, the job unpickled) costs more than hundreds of targets.

Prints the tables, then one JSON object; ``--json-out`` also writes it.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from _common import emit, environment, positive_int

from identification.compensation import PinocchioPredictor, compensate, record_predictor
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=3)
    parser.add_argument("--targets", type=positive_int, default=50)
    parser.add_argument("--reach-targets", type=positive_int, default=500)
    parser.add_argument("--json-out", type=Path)
    parser.add_argument("--start-methods", action="store_true", help="only the start methods' table")
    args = parser.parse_args()
    if args.start_methods:
        rows = [start_method_row(model, n) for model in ("geometric", "compliance") for n in (128, 1000)]
        lines = [f"{'model':<11} {'targets':>7} {'serial s':>9} {'fork(2) s':>10} {'spawn(2) s':>11} "
                 f"{'same':>5}"]
        lines += [f"{r['model']:<11} {r['targets']:>7} {r['serial_s']:>9.2f} {r['fork_s']:>10.2f} "
                  f"{r['spawn_s']:>11.2f} {str(r['same']):>5}" for r in rows]
        emit({"environment": environment(), "start_methods": rows}, "\n".join(lines), args.json_out)
        return
    reach = [reach_row(arm, model, args.reach_targets) for arm, model in REACH_CASES]
    robot = load_robot()
    em = ErrorModel(robot)
    rows = []
    for seed in range(args.seeds):
        experiment = simulate(em, 100, 200, noise_mm=0.05, seed=seed)
        calibration = calibrate_measurements(robot, experiment.calibration, model="geometric")
        record = CalibrationRecord.from_calibration(robot, calibration)
        calibrated = PinocchioPredictor(record.calibrated_robot())
        nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())

        def true_arm(q: np.ndarray, truth=experiment) -> np.ndarray:
            return truth.instrument.apply(em.positions_mm(truth.true_x, q))

        rng = np.random.default_rng([seed, 13])
        middle, half = (em.lower_rad + em.upper_rad) / 2, 0.4 * (em.upper_rad - em.lower_rad)
        targets = true_arm(rng.uniform(middle - half, middle + half, (args.targets, em.n_joints)))
        started = time.perf_counter()
        result = compensate(calibrated, nominal, targets, em.lower_rad, em.upper_rad)
        seconds = time.perf_counter() - started
        both = result.reachable & np.isfinite(result.nominal_q_rad).all(axis=1)
        heldout = np.array([calibrated(q)[0] for q in experiment.heldout.q_rad])
        rows.append({
            "seed": seed,
            "targets": args.targets,
            "reachable": int(result.reachable.sum()),
            "max_residual_mm": float(result.residual_mm[result.reachable].max()),
            "nominal_rms_mm": rms(true_arm(result.nominal_q_rad[both]) - targets[both]),
            "compensated_rms_mm": rms(true_arm(result.q_rad[both]) - targets[both]),
            "calibration_heldout_rms_mm": rms(heldout - experiment.heldout_true_mm),
            "ms_per_target": 1e3 * seconds / args.targets,
        })
    lines = [f"{'seed':>4} {'reach':>6} {'max res mm':>11} {'nominal mm':>11} {'compensated mm':>15} "
             f"{'held-out mm':>12} {'ms/target':>10}"]
    for r in rows:
        lines.append(f"{r['seed']:>4} {r['reachable']:>3}/{r['targets']:<3}{r['max_residual_mm']:>10.1e} "
                     f"{r['nominal_rms_mm']:>11.3f} {r['compensated_rms_mm']:>15.4f} "
                     f"{r['calibration_heldout_rms_mm']:>12.4f} {r['ms_per_target']:>10.1f}")
    ratio = max(r["compensated_rms_mm"] / r["calibration_heldout_rms_mm"] for r in rows)
    gain = min(r["nominal_rms_mm"] / r["calibration_heldout_rms_mm"] for r in rows)
    met = ratio < 1.5 and gain > 10
    lines.append(f"compensated / held-out at most {ratio:.2f} (target < 1.5); nominal / held-out at "
                 f"least {gain:.1f} (target > 10): {'met' if met else 'NOT met'}")
    reach_met = all(r["reachable"] == r["targets"] and r["ms_per_target"] <= r["budget_ms"] for r in reach)
    lines += ["", f"{'arm':<6} {'model':<11} {'reach':>9} {'max res mm':>11} {'ms/target':>10} {'budget':>7} "
                  f"{'ms/t parallel':>14} {'same':>5}"]
    lines += [" ".join([f"{r['arm']:<6} {r['model']:<11} {r['reachable']:>4}/{r['targets']:<4}",
                        f"{r['max_residual_mm']:>11.1e} {r['ms_per_target']:>10.2f} {r['budget_ms']:>7.0f}",
                        f"{r['ms_per_target_parallel']:>8.2f} ({r['workers']}) {str(r['parallel_same']):>5}"])
              for r in reach]
    lines.append(f"every target reached within its budget: {'met' if reach_met else 'NOT met'}")
    emit({"environment": environment(), "rows": rows, "worst_compensated_ratio": ratio,
          "least_nominal_ratio": gain, "target_met": met, "reach": reach, "reach_met": reach_met},
         "\n".join(lines), args.json_out)


REACH_CASES = (("ta40", "geometric"), ("ur5", "geometric"), ("panda", "geometric"),
               ("ta40", "compliance"), ("ta40", "harmonic"))
"""(arm, model) of the reach and speed table: a joint-term model is fitted with --model full."""


def _reach_record(arm: str, model: str) -> CalibrationRecord:
    from ta40_pin.robots import load_robot_by_name

    robot = {"ta40": load_robot, "ur5": lambda: load_robot(Path(__file__).parents[1] / "data" / "ur5_gts3800"
                                                           / "robot.urdf"),
             "panda": lambda: load_robot_by_name("panda")}[arm]()
    terms = {"geometric": {}, "compliance": {"deflection_mm": 1.5}, "harmonic": {"harmonic_mrad": 1.0}}[model]
    experiment = simulate(ErrorModel(robot), 100, 5, noise_mm=0.05, seed=1, **terms)
    fit = calibrate_measurements(robot, experiment.calibration,
                                 model="geometric" if model == "geometric" else "full")
    return CalibrationRecord.from_calibration(robot, fit)


def reach_row(arm: str, model: str, n_targets: int) -> dict:
    """Targets from the calibrated model's FK at random joints within the limits: reached, speed."""
    record = _reach_record(arm, model)
    calibrated = record_predictor(record)
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    em = ErrorModel(record.nominal_robot())
    q = np.random.default_rng(7).uniform(em.lower_rad, em.upper_rad, (n_targets, em.n_joints))
    positions = calibrated.positions_mm  # type: ignore[attr-defined]
    targets = positions(q)
    started = time.perf_counter()
    result = compensate(calibrated, nominal, targets, em.lower_rad, em.upper_rad)
    seconds = time.perf_counter() - started
    workers = os.cpu_count() or 1
    started = time.perf_counter()
    parallel = compensate(calibrated, nominal, targets, em.lower_rad, em.upper_rad, workers=workers)
    parallel_seconds = time.perf_counter() - started
    residual = np.linalg.norm(positions(result.q_rad) - targets, axis=1)  # recomputed on the model
    return {"arm": arm, "model": model, "targets": n_targets, "reachable": int(result.reachable.sum()),
            "max_residual_mm": float(residual.max()), "ms_per_target": 1e3 * seconds / n_targets,
            "workers": workers, "ms_per_target_parallel": 1e3 * parallel_seconds / n_targets,
            "parallel_same": bool(np.array_equal(parallel.q_rad, result.q_rad)),
            "budget_ms": 5.0 if model == "geometric" else 20.0}


def start_method_row(model: str, n_targets: int) -> dict:
    """The first stages of compensate on ``n_targets``: serial, two forked and two spawned workers."""
    from identification import compensation

    record = _reach_record("ta40", model)
    calibrated = record_predictor(record)
    first = getattr(calibrated, "geometric", None) or calibrated
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    em = ErrorModel(record.nominal_robot())
    q = np.random.default_rng(7).uniform(0.8 * em.lower_rad, 0.8 * em.upper_rad, (n_targets, em.n_joints))
    table = compensation.StartTable(nominal, compensation.joint_space_starts(em.lower_rad, em.upper_rad))
    job = compensation._Job(first, nominal, table, first.positions_mm(q), em.lower_rad, em.upper_rad, 8)
    row: dict = {"model": model, "targets": n_targets}
    results = {}
    for name, workers, method in (("serial", 1, "fork"), ("fork", 2, "fork"), ("spawn", 2, "spawn")):
        started = time.perf_counter()
        results[name] = compensation._solve_all(job, workers, method)
        row[f"{name}_s"] = time.perf_counter() - started
    row["same"] = all(np.array_equal(a, b, equal_nan=True) for name in ("fork", "spawn")
                      for a, b in zip(results["serial"], results[name]))
    return row


if __name__ == "__main__":
    main()
