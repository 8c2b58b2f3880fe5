"""Benchmark: held-out accuracy of a simulated TA-40 calibration against the Cramer-Rao floor.

    python benchmarks/bench_accuracy.py [--seeds 20] [--poses 100] [--heldout 200]
                                        [--noise-mm 0.05] [--json-out PATH]

For every seed, :func:`identification.simulate` draws a true arm (all 42 generalized errors
normal, 1 mm and 0.2 deg), an instrument 2-3 m away turned at random, ``--poses`` calibration
poses and ``--heldout`` held-out poses uniform over the joint limits, with isotropic normal
noise of ``--noise-mm`` on the calibration measurements. :func:`identification.calibrate`
identifies the arm; then, over the held-out poses:

* **actual**: mean squared 3D distance between the calibrated prediction
  (``result.predict_mm``) and the noise-free truth (``heldout_true_mm``);
* **predicted** (Cramer-Rao, computed here, independently of the library's covariance):
  sigma^2 mean_v trace(J_v (J^T J)^-1 J_v^T), with sigma the known noise, J the
  identification Jacobian ``em.jacobian(result.x, q)[:, :, idx]`` of the calibration poses
  stacked (3N x p, idx the identifiable parameters) and J_v the same at held-out pose v.
  It is evaluated through a QR factorisation of the column-scaled J: with J S^-1 = Q R,
  trace(J_v (J^T J)^-1 J_v^T) = ||R^-T S^-1 J_v^T||_F^2. The instrument rotation does not
  enter: it is orthogonal, and changes neither J^T J nor a distance;
* **library**: ``result.predicted_rms_mm(q_heldout, sigma_mm=noise)`` (same quantity through
  the library's SVD-based covariance) and ``result.predicted_rms_mm(q_heldout)`` (sigma
  estimated from the residuals), for comparison;
* **bias**: the same calibration on noise-free measurements of the same arm and poses; its
  held-out RMS is the model's deterministic floor (zero when the reduced model is exact);
* **spread**: if the estimator is efficient, the estimate error is e ~ N(0, sigma^2 (J^T J)^-1)
  and the held-out mean squared error is a quadratic form z^T K z in z ~ N(0, I): mean
  trace(K), variance 2 trace(K^2). Summed over seeds this gives the 1-sigma statistical
  spread of the ratio to expect, so that a miss of the 10% target can be told from chance.

Summary over seeds: mean of the per-seed actual RMS, mean of the per-seed predicted RMS, and
the ratio of the mean squared errors (mean actual MSE / mean predicted MSE). Target: within
10% of 1. Two robots: the bundled TA-40, whose tool point is on the last joint's axis (the
reduced model is then only first-order exact, see :mod:`identification.redundancy`), and a
TA-40 with the target mounted off that axis, where the reduced model is exact.

Prints a table, then one JSON object, to stdout; ``--json-out`` also writes the object to a
file (``benchmarks/results/`` is ignored by git).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
import scipy
import scipy.linalg
from _common import emit, environment, positive_int

from identification import ErrorModel, calibrate, register_points, simulate
from ta40_pin import Robot, load_ta40, ta40_from_dh

OFF_AXIS_TARGET_M = np.array([0.06, -0.04, 0.05])
"""Tool point of the second robot in the last DH frame, metres (60, -40, 50 mm)."""

ROBOTS: dict[str, tuple[str, Callable[[], Robot]]] = {
    "ta40": ("TA-40, bundled tool (on the last axis)", load_ta40),
    "ta40_off_axis": (
        "TA-40, target off axis (60,-40,50) mm",
        lambda: ta40_from_dh(tool_offset=pin.SE3(np.eye(3), OFF_AXIS_TARGET_M)),
    ),
}

TARGET_RELATIVE = 0.10
"""The ratio of mean squared errors must be within this of 1."""


def mse_mm2(predicted_mm: np.ndarray, true_mm: np.ndarray) -> float:
    """Mean over poses of the squared 3D distance, mm^2."""
    return float(np.mean(np.sum((predicted_mm - true_mm) ** 2, axis=1)))


def cramer_rao(jac_cal: np.ndarray, jac_val: np.ndarray, sigma_mm: float) -> tuple[float, float]:
    """Expected held-out MSE (mm^2) of an efficient estimator, and its variance (mm^4).

    ``jac_cal`` (N, 3, p) at the calibration poses, ``jac_val`` (M, 3, p) at the held-out
    ones. With J S^-1 = Q R (S the column norms of the stacked J) and
    G = R^-T S^-1 [J_1^T ... J_M^T] (p x 3M), the held-out MSE is z^T K z with
    K = sigma^2 / M G G^T and z ~ N(0, I_p): mean trace(K), variance 2 trace(K^2).
    """
    p = jac_cal.shape[2]
    stacked = jac_cal.reshape(-1, p)
    scales = np.linalg.norm(stacked, axis=0)
    r = np.linalg.qr(stacked / scales, mode="r")
    g = scipy.linalg.solve_triangular(r, (jac_val / scales).reshape(-1, p).T, trans="T")
    k = sigma_mm**2 / len(jac_val) * (g @ g.T)
    return float(np.trace(k)), float(2.0 * np.sum(k * k))


def run_seed(em: ErrorModel, seed: int, n_poses: int, n_heldout: int, noise_mm: float) -> dict:
    """One simulated calibration: actual, predicted and bias figures for one seed."""
    ex = simulate(em, n_poses=n_poses, n_heldout=n_heldout, noise_mm=noise_mm, seed=seed)
    q_cal, q_val = ex.calibration.q_rad, ex.heldout.q_rad
    start = time.perf_counter()
    result = calibrate(em, q_cal, ex.calibration.positions_mm)
    calibrate_s = time.perf_counter() - start
    actual = mse_mm2(result.predict_mm(q_val), ex.heldout_true_mm)

    idx = list(result.identifiable.indices)
    jac_cal = em.jacobian(result.x, q_cal)[:, :, idx]
    jac_val = em.jacobian(result.x, q_val)[:, :, idx]
    predicted, variance = cramer_rao(jac_cal, jac_val, noise_mm)

    # The same arm, instrument and poses (the noise draws are scaled by 0), measured exactly.
    clean = simulate(em, n_poses=n_poses, n_heldout=n_heldout, noise_mm=0.0, seed=seed)
    if not np.array_equal(clean.heldout_true_mm, ex.heldout_true_mm):
        raise RuntimeError("simulate with noise 0 did not reproduce the same experiment")
    clean_result = calibrate(em, clean.calibration.q_rad, clean.calibration.positions_mm)
    bias = mse_mm2(clean_result.predict_mm(q_val), ex.heldout_true_mm)

    nominal_mm = em.positions_mm(np.zeros(em.n_parameters), q_val)
    nominal = register_points(nominal_mm, ex.heldout_true_mm).apply(nominal_mm)
    return {
        "seed": seed,
        "instrument_distance_m": float(np.linalg.norm(ex.instrument.translation_mm) / 1e3),
        "n_identifiable": len(idx),
        "converged": result.converged,
        "iterations": result.iterations,
        "calibrate_s": calibrate_s,
        "residual_sigma_mm": result.sigma_mm,
        "condition_number": result.condition_number,
        "actual_mse_mm2": actual,
        "actual_rms_mm": float(np.sqrt(actual)),
        "predicted_mse_mm2": predicted,
        "predicted_rms_mm": float(np.sqrt(predicted)),
        "predicted_mse_std_mm2": float(np.sqrt(variance)),
        "library_predicted_rms_mm_known_sigma": result.predicted_rms_mm(q_val, sigma_mm=noise_mm),
        "library_predicted_rms_mm_residual_sigma": result.predicted_rms_mm(q_val),
        "bias_rms_mm": float(np.sqrt(bias)),
        "noise_free_converged": clean_result.converged,
        "nominal_registered_rms_mm": float(np.sqrt(mse_mm2(nominal, ex.heldout_true_mm))),
    }


def summarise(seeds: list[dict]) -> dict:
    """Means over seeds and the ratio of mean squared errors, with its expected spread."""
    def col(key: str) -> np.ndarray:
        return np.array([s[key] for s in seeds])

    actual, predicted = col("actual_mse_mm2"), col("predicted_mse_mm2")
    bias_mse = col("bias_rms_mm") ** 2
    ratio = actual.mean() / predicted.mean()
    ratio_std = float(np.sqrt(np.sum(col("predicted_mse_std_mm2") ** 2)) / predicted.sum())
    library = col("library_predicted_rms_mm_known_sigma")
    return {
        "n_seeds": len(seeds),
        "all_converged": bool(col("converged").all() and col("noise_free_converged").all()),
        "mean_actual_rms_mm": float(col("actual_rms_mm").mean()),
        "mean_predicted_rms_mm": float(col("predicted_rms_mm").mean()),
        "mean_library_predicted_rms_mm_known_sigma": float(library.mean()),
        "mean_library_predicted_rms_mm_residual_sigma": float(
            col("library_predicted_rms_mm_residual_sigma").mean()),
        "max_relative_gap_library_vs_here": float(
            np.max(np.abs(library / col("predicted_rms_mm") - 1.0))),
        "mean_bias_rms_mm": float(col("bias_rms_mm").mean()),
        "mean_nominal_registered_rms_mm": float(col("nominal_registered_rms_mm").mean()),
        "mse_ratio": float(ratio),
        "mse_ratio_expected_std": ratio_std,
        "mse_ratio_z": float((ratio - 1.0) / ratio_std),
        "mse_ratio_with_bias": float(actual.mean() / (predicted.mean() + bias_mse.mean())),
        "within_target": bool(abs(ratio - 1.0) <= TARGET_RELATIVE),
        "mean_calibrate_s": float(col("calibrate_s").mean()),
    }


def benchmark(n_seeds: int, n_poses: int, n_heldout: int, noise_mm: float, first_seed: int,
              robots: list[str]) -> dict:
    results = {}
    for name in robots:
        label, load = ROBOTS[name]
        em = ErrorModel(load())
        seeds = [run_seed(em, s, n_poses, n_heldout, noise_mm)
                 for s in range(first_seed, first_seed + n_seeds)]
        results[name] = {"label": label, "n_parameters": seeds[0]["n_identifiable"],
                         "summary": summarise(seeds), "seeds": seeds}
    return {
        "benchmark": "accuracy",
        "what": "held-out RMS vs the noise-free truth against the Cramer-Rao prediction",
        "n_calibration_poses": n_poses,
        "n_heldout_poses": n_heldout,
        "noise_mm": noise_mm,
        "seeds": list(range(first_seed, first_seed + n_seeds)),
        "target": f"mse_ratio within {TARGET_RELATIVE:.0%} of 1",
        "environment": environment(scipy=scipy.__version__),
        "results": results,
    }


def format_table(report: dict) -> str:
    lines = [
        f"{report['what']}: {report['n_calibration_poses']} calibration poses, "
        f"{report['n_heldout_poses']} held-out, noise {report['noise_mm']} mm, "
        f"{len(report['seeds'])} seeds",
    ]
    for res in report["results"].values():
        lines += [
            "",
            f"{res['label']} ({res['n_parameters']} identifiable parameters); RMS in mm",
            f"{'seed':>4} {'dist m':>6} {'it':>3} {'actual':>8} {'CR here':>8} {'library':>8} "
            f"{'lib res':>8} {'bias':>8} {'act/CR':>7}",
        ]
        for s in res["seeds"]:
            lines.append(
                f"{s['seed']:>4} {s['instrument_distance_m']:6.2f} {s['iterations']:>3} "
                f"{s['actual_rms_mm']:8.4f} {s['predicted_rms_mm']:8.4f} "
                f"{s['library_predicted_rms_mm_known_sigma']:8.4f} "
                f"{s['library_predicted_rms_mm_residual_sigma']:8.4f} {s['bias_rms_mm']:8.4f} "
                f"{s['actual_mse_mm2'] / s['predicted_mse_mm2']:7.3f}"
                + ("" if s["converged"] else "  NOT CONVERGED")
            )
        m = res["summary"]
        lines.append(
            f"{'mean':>4} {'':>6} {'':>3} {m['mean_actual_rms_mm']:8.4f} "
            f"{m['mean_predicted_rms_mm']:8.4f} {m['mean_library_predicted_rms_mm_known_sigma']:8.4f} "
            f"{m['mean_library_predicted_rms_mm_residual_sigma']:8.4f} {m['mean_bias_rms_mm']:8.4f}"
        )
        lines.append(
            f"ratio of mean squared errors (actual / Cramer-Rao): {m['mse_ratio']:.3f} "
            f"(+- {m['mse_ratio_expected_std']:.3f} expected from chance alone, "
            f"z = {m['mse_ratio_z']:+.1f}); "
            f"actual / (Cramer-Rao + bias^2): {m['mse_ratio_with_bias']:.3f}; "
            f"target |ratio - 1| <= {TARGET_RELATIVE:g}: {'met' if m['within_target'] else 'MISSED'}"
        )
        lines.append(
            f"registered nominal model: {m['mean_nominal_registered_rms_mm']:.3f} mm; library vs "
            f"here, max relative gap {m['max_relative_gap_library_vs_here']:.1e}; "
            f"{m['mean_calibrate_s'] * 1e3:.0f} ms per calibration"
        )
    lines += [
        "",
        "actual: calibrated prediction vs noise-free truth. CR here: sigma^2 tr(J_v (J^T J)^-1 J_v^T),",
        "computed in this script. library: result.predicted_rms_mm(q, sigma_mm=noise); lib res: the",
        "same with sigma from the residuals. bias: calibration on noise-free data (model floor).",
    ]
    return "\n".join(lines)



def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=20,
                        help="number of random experiments per robot (default 20)")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--poses", type=positive_int, default=100,
                        help="calibration poses per experiment (default 100)")
    parser.add_argument("--heldout", type=positive_int, default=200,
                        help="held-out poses per experiment (default 200)")
    parser.add_argument("--noise-mm", type=_positive_float, default=0.05,
                        help="isotropic measurement noise, mm (default 0.05)")
    parser.add_argument("--robot", choices=sorted(ROBOTS), action="append",
                        help="robot(s) to run (default: all)")
    parser.add_argument("--json-out", type=Path, metavar="PATH",
                        help="also write the JSON object to PATH")
    args = parser.parse_args(argv)

    report = benchmark(args.seeds, args.poses, args.heldout, args.noise_mm, args.first_seed,
                       args.robot or list(ROBOTS))
    emit(report, format_table(report), args.json_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
