"""Outlier rejection: held-out accuracy with gross outliers, against the outlier-free fit.

TA-40, 100 calibration poses, 0.05 mm noise, errors of about 1 mm / 0.2 deg per frame,
instrument 2-3 m away (identification.simulate); a fraction of the rows displaced by
2-10 mm in random directions. For every seed, three fits on the same poses:

* clean: plain least squares on the outlier-free measurements (the reference);
* robust: the default pipeline (identification.robust.calibrate_robust) on the corrupted ones;
* plain: least squares on the corrupted ones (what ignoring outliers costs).

Held-out RMS is the 3-D distance to the noise-free truth on 200 other poses.
Targets: 5% outliers within 20% of clean, 20% within 50%; clean data: at most 1% of rows
flagged.

False flags on clean Gaussian data at small N: the candidate test of calibrate_robust
(Cauchy IRLS, standardised distances, K_N and the fence) on the linearised TA-40 problem
at 30, 60 and 100 random poses, ``--rate-rows`` rows each (new poses every 100 trials),
against the stated rate P(chi_3 > 4.5) = 1.5e-4 per row (target: within 2x). The
dropped rate is lower still: candidates are left out only when cross-validation agrees.

    python benchmarks/bench_outliers.py [--seeds 20] [--rate-rows 300000] [--json-out PATH]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from identification.estimation import calibrate
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.redundancy import analytical_elimination
from identification.robust import (
    _cauchy_irls,
    calibrate_robust,
    chi3_sf,
    outlier_candidates,
    standardized_distances,
)
from identification.simulation import simulate
from ta40_pin import load_ta40


def corrupt(measured, fraction, rng):
    out = measured.copy()
    bad = rng.choice(len(out), int(round(fraction * len(out))), replace=False)
    direction = rng.normal(size=(len(bad), 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    out[bad] += direction * rng.uniform(2.0, 10.0, len(bad))[:, None]
    return out, set(int(i) for i in bad)


def held_out_rms(result, ex):
    return rms(result.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm)


def run(seeds: int) -> dict:
    em = ErrorModel(load_ta40())
    rows = []
    for fraction in (0.0, 0.05, 0.20):
        clean, robust, plain, found, false, injected, seconds = [], [], [], 0, 0, 0, 0.0
        for seed in range(seeds):
            ex = simulate(em, n_poses=100, n_heldout=200, noise_mm=0.05, seed=seed)
            q = ex.calibration.q_rad
            measured, bad = corrupt(ex.calibration.positions_mm, fraction, np.random.default_rng(1000 + seed))
            clean.append(held_out_rms(calibrate(em, q, ex.calibration.positions_mm), ex))
            start = time.perf_counter()
            fit = calibrate_robust(em, q, measured)
            seconds += time.perf_counter() - start
            robust.append(held_out_rms(fit.result, ex))
            plain.append(held_out_rms(calibrate(em, q, measured), ex))
            flagged = set(fit.outliers)
            found += len(flagged & bad)
            false += len(flagged - bad)
            injected += len(bad)
        rows.append({
            "outlier_fraction": fraction,
            "seeds": seeds,
            "clean_rms_mm": float(np.mean(clean)),
            "robust_rms_mm": float(np.mean(robust)),
            "plain_rms_mm": float(np.mean(plain)),
            "robust_over_clean": float(np.mean(robust) / np.mean(clean)),
            "outliers_injected": injected,
            "outliers_found": found,
            "rows_flagged_wrongly": false,
            "wrongly_flagged_fraction": false / (seeds * 100),
            "robust_seconds_per_fit": seconds / seeds,
        })
    return {"benchmark": "outliers", "rows": rows}


def false_flag_rates(rows_per_size: int) -> list[dict]:
    """Candidate rate per clean row at 30, 60, 100 poses on the linearised problem."""
    em = ErrorModel(load_ta40())
    idx = list(analytical_elimination(em).indices)
    out = []
    for n in (30, 60, 100):
        rng = np.random.default_rng(n)
        flags, rows, start = 0, 0, time.perf_counter()
        for t in range(max(rows_per_size // n, 1)):
            if t % 100 == 0:
                q = em.random_configurations(n, seed=1000 + t + n)
                jac = em.jacobian(np.zeros(em.n_parameters), q)[:, :, idx].reshape(-1, len(idx))
                basis = np.linalg.svd(jac, full_matrices=False)[0]
            noise = rng.normal(0.0, 0.05, 3 * n)
            residuals = (noise - basis @ (basis.T @ noise)).reshape(n, 3)
            robust, weights = _cauchy_irls(jac, residuals)
            u, leverage = standardized_distances(jac, robust, weights)
            flags += len(outlier_candidates(u, leverage, len(idx)).rows)
            rows += n
        out.append({"poses": n, "rows": rows, "candidates": flags, "rate": flags / rows,
                    "stated_rate": chi3_sf(4.5), "ratio": flags / rows / chi3_sf(4.5),
                    "seconds": time.perf_counter() - start})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--rate-rows", type=int, default=300_000)
    parser.add_argument("--json-out")
    args = parser.parse_args()
    result = run(args.seeds)
    result["false_flags_small_n"] = false_flag_rates(args.rate_rows)
    print(f"{'outliers':>8} {'clean mm':>9} {'robust mm':>10} {'plain mm':>9} {'robust/clean':>12} "
          f"{'found':>9} {'false':>6} {'s/fit':>6}")
    for r in result["rows"]:
        print(f"{r['outlier_fraction']:>8.0%} {r['clean_rms_mm']:>9.4f} {r['robust_rms_mm']:>10.4f} "
              f"{r['plain_rms_mm']:>9.4f} {r['robust_over_clean']:>12.3f} "
              f"{r['outliers_found']:>4}/{r['outliers_injected']:<4} {r['rows_flagged_wrongly']:>6} "
              f"{r['robust_seconds_per_fit']:>6.3f}")
    print(f"\n{'poses':>5} {'rows':>8} {'candidates':>10} {'rate':>9} {'stated':>9} {'ratio':>6}")
    for r in result["false_flags_small_n"]:
        print(f"{r['poses']:>5} {r['rows']:>8} {r['candidates']:>10} {r['rate']:>9.2e} "
              f"{r['stated_rate']:>9.2e} {r['ratio']:>6.2f}")
    text = json.dumps(result, indent=1)
    print(text)
    if args.json_out:
        with open(args.json_out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
