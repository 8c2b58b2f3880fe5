"""Benchmark: the px accuracy stated with the camera's intrinsics estimated, or a camera on the tool.

    python benchmarks/bench_estimated_camera_accuracy.py [--seeds 12] [--views 20 60]
                                                         [--noise-px 0.1 0.3] [--json-out PATH]

Twins (a TA-40 with 1 mm / 0.2 deg errors, the 7x5 ChArUco board of tests/test_board.py, 30
held-out views each):

* **board, intrinsics estimated**: the board on the flange (:func:`identification.simulation.simulate_board`)
  seen by a distorting camera 1.2 m away (800 x 500 px, f = 1000 px, k1 = -0.25, k2 = 0.12),
  calibrated without ``--camera`` (k1, k2 estimated with fx, fy, cx, cy);
* **camera on the tool**: the cell of :func:`identification.simulation.eye_in_hand_cell`, the
  intrinsics known.

For each: the model error measured (the held-out pixels predicted through the fitted model
against the noise-free ones) over the one stated (each reading's stated covariance, whose RMS
over a workspace ``accuracy --camera`` prints as ``model_error_rms_px``; pooled over the
seeds), and the share of readings within their 95% radius; the same for the
held-out measured error (the noisy readings, ``heldout_measured_rms_px`` and predict's bound).
For the board also: what was stated before the intrinsics' covariance was kept (the arm's and
the board's alone, ``stated_without_intrinsics``), and the board's points in mm in the camera
frame (``predict`` without ``--camera``) against the truth. Targets: ratios 0.8-1.25, 90-99%.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import emit, environment, positive_int

from identification.calibrated_model import CalibratedModel
from identification.data import MeasurementSet
from identification.estimation import fit_data
from identification.images.targets import parse_target_spec
from identification.instruments import BoardIntrinsicsMeasurement, BoardMeasurement, EyeInHandMeasurement
from identification.instruments.camera import CameraIntrinsics, in_view
from identification.kinematic_errors import ErrorModel
from identification.radius import normal_radius_quantile
from identification.simulation import eye_in_hand_cell, simulate_board
from ta40_pin import load_ta40

SPEC = "charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100"
K = np.array([[1000.0, 0.0, 400.0], [0.0, 1000.0, 250.0], [0.0, 0.0, 1.0]])
RADIAL = CameraIntrinsics(K, np.array([-0.25, 0.12, 0.0, 0.0, 0.0]), 800, 500)
ON_TOOL = CameraIntrinsics(K, np.array([-0.12, 0.05, 0.0008, -0.0004, 0.0]), 800, 500)
"""tests/test_board_intrinsics.py's lens, and tests/test_board.py's camera."""


def _errors(model: CalibratedModel, camera: CameraIntrinsics, q: np.ndarray, exact: np.ndarray,
            noise_px: float, rng: np.random.Generator) -> dict:
    """Per seen reading: model and measured errors, their stated variances and 95% radii."""
    pixels, _ = model.target_pixel_jacobians(q, camera)
    seen = np.isfinite(exact).all(axis=2) & model.target_in_view(q, camera)
    covariance = model.target_pixel_covariance_px2(q, camera)[seen]
    model_error = (pixels - exact)[seen]
    measured = model_error + rng.normal(0.0, noise_px, model_error.shape)
    return {"model": model_error, "model_var": np.trace(covariance, axis1=1, axis2=2),
            "model_r95": normal_radius_quantile(covariance, 0.95), "measured": measured,
            "measured_var": np.trace(covariance, axis1=1, axis2=2) + 2 * model.sigma**2,
            "measured_r95": model.target_pixel_bound_px(q, 0.95, camera)[seen]}


def board_seed(em: ErrorModel, points: np.ndarray, seed: int, views: int, noise_px: float) -> dict:
    """One seed of the board with estimated intrinsics."""
    import pinocchio as pin

    experiment = simulate_board(em, points, views, 30, seed, intrinsics=RADIAL)
    rng = np.random.default_rng([seed, 21])
    pose = np.r_[experiment.board_in_tool.translation_mm, pin.log3(experiment.board_in_tool.rotation)]
    truth = BoardMeasurement(RADIAL, points)

    def exact_pixels(q: np.ndarray) -> np.ndarray:
        pixels = truth._linearize(em, experiment.true_x, pose, q, experiment.camera)[0].reshape(len(q), -1, 2)
        seen = in_view(truth.target_positions_mm(em, experiment.true_x, pose, experiment.camera, q), pixels,
                       RADIAL)
        return np.where(seen[..., None], pixels, np.nan)

    q = experiment.q_calibration
    readings = exact_pixels(q) + rng.normal(0.0, noise_px, (len(q), len(points), 2))
    data = MeasurementSet(q, readings.reshape(len(q), -1), f"board seed {seed}", kind="camera")
    measurement = BoardIntrinsicsMeasurement.for_data(em, data, intrinsics=RADIAL, points_mm=points,
                                                      pixel_noise_px=noise_px, distortion_terms=("k1", "k2"))
    result, _ = fit_data(em, data, measurement)
    model = CalibratedModel.from_result(result)
    camera, heldout = measurement.camera_at(result.instrument), experiment.q_heldout
    exact = exact_pixels(heldout)
    out = _errors(model, camera, heldout, exact, noise_px, rng)
    _, jac = model.target_pixel_jacobians(heldout, camera)
    seen = np.isfinite(exact).all(axis=2) & model.target_in_view(heldout, camera)
    assert model.target_covariance is not None
    arm = jac[seen][:, :, : len(model.target_covariance)]
    out["without_var"] = np.einsum("rip,pq,riq->r", arm, model.target_covariance, arm)
    true_mm = experiment.points_in_camera_mm(em, heldout, points)[seen]
    out["mm"] = model.target_positions_mm(heldout)[seen] - true_mm
    out["mm_var"] = np.trace(model.target_covariance_mm2(heldout)[seen], axis1=1, axis2=2)
    out["mm_r95"] = normal_radius_quantile(model.target_covariance_mm2(heldout)[seen], 0.95)
    return out


def on_tool_seed(em: ErrorModel, points: np.ndarray, seed: int, views: int, noise_px: float) -> dict:
    """One seed of the camera on the tool."""
    rng = np.random.default_rng([seed, 22])
    cell = eye_in_hand_cell(em, ON_TOOL, points, rng)
    q, heldout = cell.configurations(em, views, rng), cell.configurations(em, 30, rng)
    data = MeasurementSet(q, cell.pixels(em, q, noise_px, rng), f"on the tool seed {seed}", kind="camera")
    result, _ = fit_data(em, data, EyeInHandMeasurement(ON_TOOL, points, pixel_noise_px=noise_px))
    exact = cell.model._linearize(em, cell.x, cell.hand_eye, heldout, cell.board)[0]
    exact = exact.reshape(len(heldout), -1, 2)
    exact = np.where(cell.seen(em, heldout)[..., None], exact, np.nan)
    return _errors(CalibratedModel.from_result(result), ON_TOOL, heldout, exact, noise_px, rng)


def pooled(seeds: list[dict], error: str, stated: str | None = None) -> dict:
    """Measured / stated RMS pooled over the seeds' readings (``stated``: the variances' key, by
    default the error's), and the share within the 95% radius."""
    stated = stated or f"{error}_var"
    e = np.concatenate([s[error] for s in seeds])
    variance = np.concatenate([s[stated] for s in seeds])
    row = {"ratio": float(np.sqrt(np.sum(e**2) / np.sum(variance))),
           "per_seed": [round(float(np.sqrt(np.sum(s[error]**2) / np.sum(s[stated]))), 3) for s in seeds]}
    if stated == f"{error}_var" and f"{error}_r95" in seeds[0]:
        radius = np.concatenate([s[f"{error}_r95"] for s in seeds])
        row["within_95"] = float(np.mean(np.linalg.norm(e, axis=1) <= radius))
    return row


QUANTITIES = {"model error (px)": ("model", None), "held-out measured (px)": ("measured", None),
              "stated without the intrinsics (px)": ("model", "without_var"),
              "board points (mm)": ("mm", None)}
"""label -> (the errors' key, the stated variances' key: None for the errors' own)."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive_int, default=12)
    parser.add_argument("--views", type=positive_int, nargs="+", default=[20, 60])
    parser.add_argument("--noise-px", type=float, nargs="+", default=[0.1, 0.3])
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    em = ErrorModel(load_ta40())
    points = parse_target_spec(SPEC).points_mm().astype(float)
    header = f"{'set-up':<28}{'views':>6}{'px':>6}  {'quantity':<34}{'measured/stated':>16}{'in 95%':>8}"
    rows, lines = [], [header]
    for name, run in (("board, intrinsics estimated", board_seed), ("camera on the tool", on_tool_seed)):
        for views in args.views:
            for noise in args.noise_px:
                seeds = [run(em, points, seed, views, noise) for seed in range(args.seeds)]
                for label, (key, stated) in QUANTITIES.items():
                    if key not in seeds[0] or (stated is not None and stated not in seeds[0]):
                        continue
                    row = pooled(seeds, key, stated)
                    rows.append({"set_up": name, "views": views, "noise_px": noise, "quantity": label, **row})
                    within = f"{100 * row['within_95']:.1f}%" if "within_95" in row else "-"
                    lines.append(f"{name:<28}{views:>6}{noise:>6.2g}  {label:<34}{row['ratio']:>16.3f}"
                                 f"{within:>8}")
    emit({"benchmark": "estimated_camera_accuracy", "environment": environment(), "seeds": args.seeds,
          "rows": rows}, "\n".join(lines), args.json_out)


if __name__ == "__main__":
    main()
