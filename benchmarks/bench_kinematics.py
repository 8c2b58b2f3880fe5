"""Benchmark: TA-40 tool position and position Jacobian over N random configurations.

    python benchmarks/bench_kinematics.py [--n 10000] [--repeats 5] [--seed 0] [--json-out PATH]

Three ways of computing the tool position (3) and its 3x6 Jacobian at every configuration:

(a) ``api``: the library's batched calls, ``ta40_pin.tool_positions_m`` and
    ``ta40_pin.tool_jacobians(rows=3)`` on an (N, 6) array;
(b) ``bare``: a Python loop over the configurations of ``pin.forwardKinematics``,
    ``pin.updateFramePlacement`` and ``pin.computeFrameJacobian`` (LOCAL_WORLD_ALIGNED)
    on one model and one data, copying the results into preallocated arrays: what any
    per-configuration Python loop over Pinocchio costs at least;
(c) ``closed_form``: Appendix A's expressions evaluated by numpy over the whole batch,
    ``appendix_a.tool_position_mm`` and ``appendix_a.jacobian``.

Each is run once to warm up, then timed ``--repeats`` times with ``time.perf_counter``
(garbage collector off, as ``timeit`` does); the best run is reported in microseconds per
configuration, with its ratio to (b). The results of (a) and (c) are compared with (b),
in mm and mm/rad, so that like is timed against like.

Prints a table, then one JSON object, to stdout; ``--json-out`` also writes the object
to a file (``benchmarks/results/`` is ignored by git).
"""

from __future__ import annotations

import argparse
import gc
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
from _common import emit, environment, positive_int

import ta40_pin
from ta40_pin import appendix_a

Result = tuple[np.ndarray, np.ndarray]
"""Tool positions (N, 3) in mm and position Jacobians (N, 3, 6) in mm/rad."""


def run_api(robot: ta40_pin.Robot, q_rad: np.ndarray) -> Result:
    position_m = ta40_pin.tool_positions_m(robot, q_rad)
    jacobian_m = ta40_pin.tool_jacobians(robot, q_rad, rows=3)
    return position_m * 1e3, jacobian_m * 1e3


def run_bare(robot: ta40_pin.Robot, q_rad: np.ndarray) -> Result:
    model = robot.model
    data = model.createData()
    fid = robot.tool_frame_id
    position_m = np.empty((len(q_rad), 3))
    jacobian_m = np.empty((len(q_rad), 3, model.nv))
    for k, qk in enumerate(q_rad):
        pin.forwardKinematics(model, data, qk)
        position_m[k] = pin.updateFramePlacement(model, data, fid).translation
        jacobian_m[k] = pin.computeFrameJacobian(
            model, data, qk, fid, pin.LOCAL_WORLD_ALIGNED
        )[:3]
    return position_m * 1e3, jacobian_m * 1e3


def run_closed_form(robot: ta40_pin.Robot, q_rad: np.ndarray) -> Result:
    return appendix_a.tool_position_mm(q_rad), appendix_a.jacobian(q_rad)


METHODS: dict[str, tuple[str, Callable[[ta40_pin.Robot, np.ndarray], Result]]] = {
    "api": ("(a) ta40_pin batched API", run_api),
    "bare": ("(b) bare Pinocchio loop", run_bare),
    "closed_form": ("(c) Appendix A closed forms, numpy", run_closed_form),
}
BASELINE = "bare"


def best_time_s(
    run: Callable[[ta40_pin.Robot, np.ndarray], Result],
    robot: ta40_pin.Robot,
    q_rad: np.ndarray,
    repeats: int,
) -> tuple[float, list[float], Result]:
    """Best wall time of ``repeats`` runs (after one warm-up), all times, and the result."""
    result = run(robot, q_rad[:10])  # warm-up: caches, compiled expressions
    times_s = []
    for _ in range(repeats):
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            start = time.perf_counter()
            result = run(robot, q_rad)
            times_s.append(time.perf_counter() - start)
        finally:
            if gc_was_enabled:
                gc.enable()
    return min(times_s), times_s, result


def benchmark(n: int, repeats: int, seed: int) -> dict:
    """Time every method on the same ``n`` configurations; the report as a JSON-able dict."""
    robot = ta40_pin.load_ta40()
    q_rad = robot.random_configurations(n, seed)
    timings = {name: best_time_s(run, robot, q_rad, repeats) for name, (_, run) in METHODS.items()}
    base_s = timings[BASELINE][0]
    base_position_mm, base_jacobian_mm = timings[BASELINE][2]
    results = {}
    for name, (label, _) in METHODS.items():
        best_s, times_s, (position_mm, jacobian_mm) = timings[name]
        results[name] = {
            "label": label,
            "us_per_configuration": best_s / n * 1e6,
            "ratio_to_bare": best_s / base_s,
            "all_repeats_us_per_configuration": [t / n * 1e6 for t in times_s],
            "max_abs_diff_position_mm": float(np.abs(position_mm - base_position_mm).max()),
            "max_abs_diff_jacobian_mm_per_rad": float(
                np.abs(jacobian_mm - base_jacobian_mm).max()
            ),
        }
    return {
        "benchmark": "kinematics",
        "what": "TA-40 tool position + 3x6 position Jacobian per configuration",
        "n_configurations": n,
        "repeats": repeats,
        "seed": seed,
        "baseline": BASELINE,
        "environment": environment(),
        "results": results,
    }


def format_table(report: dict) -> str:
    lines = [
        f"{report['what']}: N = {report['n_configurations']} random configurations, "
        f"best of {report['repeats']}",
        f"{'method':<38} {'us/config':>10} {'x (b)':>7}   max |diff| vs (b)",
    ]
    for name, r in report["results"].items():
        diff = (
            ""
            if name == report["baseline"]
            else f"{r['max_abs_diff_position_mm']:.1e} mm, "
            f"{r['max_abs_diff_jacobian_mm_per_rad']:.1e} mm/rad"
        )
        row = f"{r['label']:<38} {r['us_per_configuration']:10.2f} {r['ratio_to_bare']:7.2f}"
        lines.append(f"{row}   {diff}".rstrip())
    return "\n".join(lines)



def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=positive_int, default=10_000,
                        help="number of random configurations (default 10000)")
    parser.add_argument("--repeats", type=positive_int, default=5,
                        help="timed runs per method; the best is reported (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the configurations")
    parser.add_argument("--json-out", type=Path, metavar="PATH",
                        help="also write the JSON object to PATH")
    args = parser.parse_args(argv)

    report = benchmark(args.n, args.repeats, args.seed)
    emit(report, format_table(report), args.json_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
