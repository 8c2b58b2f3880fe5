"""Benchmark: pose planning on the TA-40, speed and predicted held-out error against random sets.

    python benchmarks/bench_planning.py [--sizes 10 12 15 30 60] [--json-out PATH]

(a) Quality: for M poses chosen from 5,000 candidates (uniform within the joint limits,
seed 0) by each criterion of :mod:`identification.planning`, the predicted held-out RMS
(Cramer-Rao over 500 workspace poses, 0.05 mm noise) against the median of 100 random sets
of M from the same candidates. **Target (issue 13): M = 30 at least 25% below the median.**
Bound: no M of these candidates can predict less than sqrt(phi*/M) (``design_bound``, the
certified optimum of the continuous design), so "best possible" = 1 - bound / random median.
(b) Speed: 100 poses from 5,000 candidates, wall time of ``plan_poses`` per criterion
(the candidates' Jacobian and the 100 random sets included). **Target: under 10 s.**

Prints a table, then one JSON object; ``--json-out`` also writes it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _common import emit, environment, positive_int

from identification.kinematic_errors import ErrorModel
from identification.planning import CRITERIA, design_bound, plan_poses, pool_design
from identification.workflow import load_robot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=positive_int, nargs="+", default=[10, 12, 15, 30, 60])
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    em = ErrorModel(load_robot())
    bound = design_bound(pool_design(em, 5000, seed=0))
    quality = []
    for m in args.sizes:
        for criterion in CRITERIA:
            plan = plan_poses(em, m, criterion, 5000, seed=0)
            quality.append({"poses": m, "criterion": criterion, "predicted_rms_mm": plan.predicted_rms_mm,
                            "random_median_rms_mm": plan.random_median_rms_mm,
                            "improvement": plan.improvement, "bound_rms_mm": bound.rms_mm(m),
                            "best_possible_improvement": 1.0 - bound.rms_mm(m) / plan.random_median_rms_mm})
    speed = []
    for criterion in CRITERIA:
        started = time.perf_counter()
        plan_poses(em, 100, criterion, 5000, seed=0)
        speed.append({"criterion": criterion, "poses": 100, "candidates": 5000,
                      "seconds": time.perf_counter() - started})
    lines = [f"{'M':>3} {'criterion':<10} {'plan mm':>9} {'random median mm':>17} {'lower by':>9} "
             f"{'bound mm':>9} {'best possible':>14}"]
    lines += [f"{r['poses']:>3} {r['criterion']:<10} {r['predicted_rms_mm']:>9.4f} "
              f"{r['random_median_rms_mm']:>17.4f} {100 * r['improvement']:>8.1f}% "
              f"{r['bound_rms_mm']:>9.4f} {100 * r['best_possible_improvement']:>13.1f}%" for r in quality]
    lines += ["", f"{'criterion':<10} {'100 of 5000, s':>15}"]
    lines += [f"{r['criterion']:<10} {r['seconds']:>15.2f}" for r in speed]
    at30 = max((r["improvement"] for r in quality if r["poses"] == 30), default=float("nan"))
    possible30 = max((r["best_possible_improvement"] for r in quality if r["poses"] == 30),
                     default=float("nan"))
    lines.append(f"M = 30: best {100 * at30:.1f}% below the random median, at most {100 * possible30:.1f}% "
                 f"possible (bound; target 25%); slowest "
                 f"100-pose plan {max(r['seconds'] for r in speed):.2f} s (target 10 s)")
    emit({"environment": environment(), "quality": quality, "speed": speed, "improvement_at_30": at30,
          "best_possible_improvement_at_30": possible30, "bound_phi": bound.lower},
         "\n".join(lines), args.json_out)


if __name__ == "__main__":
    main()
