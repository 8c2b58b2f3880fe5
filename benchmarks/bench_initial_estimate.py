"""Circle point analysis as the fit's initial estimate, against the nominal start.

Per error level and seed, a simulated TA-40 (the bundled tool point, on the last axis) and a
UR5 are measured at ``--poses`` random poses and on circles (9 points per joint, one joint
moving at a time through +-1 rad from a random configuration), both at 0.02 mm noise, by a
tracker 2-3 m away turned at random. The same identifiable set is fitted twice, from the
nominal arm registered on the data and from ``identification.axes.initial_estimate``:

* start RMS: distance of each start's tool points to the measured calibration points (mm);
* iterations of each fit, and whether both converged;
* the largest difference between the two fits' held-out predictions (the same solution);
* held-out RMS against the noise-free truth of the fit from circles (mm);
* the estimate's time (s).

    python benchmarks/bench_initial_estimate.py [--seeds 6] [--poses 60] [--json-out PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _common import emit, environment, positive_int

from identification.axes import initial_estimate
from identification.estimation import fit_data, register_points
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.redundancy import analytical_elimination
from identification.simulation import simulate
from identification.workflow import load_robot
from ta40_pin.robots import load_robot_by_name

LEVELS = ((1.0, 0.2), (5.0, 1.0), (10.0, 2.0), (20.0, 5.0))
"""Spread of the true arm's errors: translations mm, rotations deg."""
NOISE_MM = 0.02


def _robot(name: str):
    if name == "ta40":
        return load_robot()
    robot = load_robot_by_name(name)
    return load_robot(robot.urdf, robot.tool_frame)


def trial(em: ErrorModel, seed: int, poses: int, translation_mm: float, rotation_deg: float) -> dict:
    ex = simulate(em, n_poses=poses, n_heldout=200, noise_mm=NOISE_MM, seed=seed,
                  translation_mm=translation_mm, rotation_deg=rotation_deg, circle_points=9)
    assert ex.circles is not None
    kept = analytical_elimination(em, "point")
    q, measured = ex.calibration.q_rad, ex.calibration.positions_mm
    nominal = em.positions_mm(np.zeros(em.n_parameters), q)
    registration = register_points(nominal, measured)
    t0 = time.perf_counter()
    estimate = initial_estimate(em, ex.circles, kept, q, registration)
    seconds = time.perf_counter() - t0
    start = estimate.start
    from_nominal, _ = fit_data(em, ex.calibration, "point", kept)
    from_circles, _ = fit_data(em, ex.calibration, "point", kept, start=start)
    heldout = ex.heldout.q_rad
    return {
        "seed": seed,
        "nominal_start_rms_mm": rms(registration.apply(nominal) - measured),
        "circle_start_rms_mm": rms(start.registration.apply(em.positions_mm(start.x, q)) - measured),
        "circles_used": len(estimate.circles),
        "iterations_nominal": from_nominal.iterations,
        "iterations_circles": from_circles.iterations,
        "converged": bool(from_nominal.converged and from_circles.converged),
        "max_prediction_difference_mm": float(np.abs(from_circles.predict_mm(heldout)
                                                     - from_nominal.predict_mm(heldout)).max()),
        "heldout_rms_mm": rms(from_circles.predict_mm(heldout) - ex.heldout_true_mm),
        "estimate_s": seconds,
    }


def run(seeds: int, poses: int) -> dict:
    rows = []
    for name in ("ta40", "ur5"):
        em = ErrorModel(_robot(name))
        for translation_mm, rotation_deg in LEVELS:
            trials = [trial(em, seed, poses, translation_mm, rotation_deg) for seed in range(seeds)]
            rows.append({
                "robot": name, "translation_mm": translation_mm, "rotation_deg": rotation_deg,
                "median_nominal_start_rms_mm": float(np.median([t["nominal_start_rms_mm"] for t in trials])),
                "median_circle_start_rms_mm": float(np.median([t["circle_start_rms_mm"] for t in trials])),
                "mean_iterations_nominal": float(np.mean([t["iterations_nominal"] for t in trials])),
                "mean_iterations_circles": float(np.mean([t["iterations_circles"] for t in trials])),
                "trials_with_more_iterations": sum(t["iterations_circles"] > t["iterations_nominal"]
                                                   for t in trials),
                "all_converged": all(t["converged"] for t in trials),
                "max_prediction_difference_mm": max(t["max_prediction_difference_mm"] for t in trials),
                "median_heldout_rms_mm": float(np.median([t["heldout_rms_mm"] for t in trials])),
                "mean_estimate_s": float(np.mean([t["estimate_s"] for t in trials])),
                "trials": trials,
            })
    return {"benchmark": "initial_estimate", "seeds": seeds, "poses": poses, "noise_mm": NOISE_MM,
            "rows": rows, "environment": environment()}


def table(report: dict) -> str:
    lines = [f"{'robot':<6} {'errors':>12} {'start nominal':>14} {'start circles':>14} {'iterations':>11} "
             f"{'more':>5} {'same solution':>14} {'held-out':>9} {'estimate':>9}"]
    for r in report["rows"]:
        lines.append(
            f"{r['robot']:<6} {r['translation_mm']:>5.0f} mm/{r['rotation_deg']:>3.1f} deg"
            f"{r['median_nominal_start_rms_mm']:>11.2f} mm{r['median_circle_start_rms_mm']:>11.3f} mm"
            f"{r['mean_iterations_nominal']:>6.1f} ->{r['mean_iterations_circles']:>4.1f}"
            f"{r['trials_with_more_iterations']:>5d}{r['max_prediction_difference_mm']:>12.1e} mm"
            f"{r['median_heldout_rms_mm']:>7.4f} mm{r['mean_estimate_s']:>7.2f} s")
    lines.append(f"medians and means over {report['seeds']} seeds, {report['poses']} calibration poses, "
                 f"{report['noise_mm']} mm noise; 'more': trials where the start from circles took more "
                 "iterations; 'same solution': largest held-out prediction difference of the two fits")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=6)
    parser.add_argument("--poses", type=positive_int, default=60)
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    report = run(args.seeds, args.poses)
    emit(report, table(report), args.json_out)


if __name__ == "__main__":
    main()
