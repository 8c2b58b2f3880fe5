"""Benchmark: target detection in images against rendered truth, accuracy and speed.

    python benchmarks/bench_images.py [--images 8] [--seed 0] [--chain-seeds 3] [--chain-images 30]
                                      [--intrinsics-seeds 3] [--intrinsics-poses 60]
                                      [--eye-in-hand-seeds 3] [--json-out PATH]

Per target kind: a ChArUco board of 7x5 squares of 30 mm (markers 22 mm, DICT_5X5_100), and an
image target (``identification.images.render.texture``, 400 x 300 px printed 240 mm wide; its
20 grid points by SIFT + RANSAC) and a circle of 60 mm (its centre by Hough + an ellipse fit: its
error includes the ellipse centre's perspective bias, up to f r^2 / (2 Z^2) = 2.5 px at 0.5 m,
``identification.images.circle``), rendered by ``identification.images.render`` at random poses
(0.5-0.9 m, tilted up to 40 degrees, the target's centre anywhere in the middle 60% of the
view) through a 1920 x 1200 px camera (f = 1400 px, k1 = -0.2, k2 = 0.08, p1 = 0.001,
p2 = -0.0005), in two conditions:

* **clean**: no blur, no noise, even light;
* **realistic**: Gaussian blur of sigma 1 px, noise of 3 grey levels, a 40% uneven light.

For each it prints the point error against the truth (RMS and 95th percentile over every
point found, px; the share of the points in view that were found) and the detection time
per image: ``detect_charuco`` on a decoded image in this process, and ``detect_images``
(IMAGES.csv -> pixels.csv and target.json, PNG decoding included) with 1 worker and with
every core (ms per image; the issue's budget is 50 ms per 1920 x 1200 image).

**Eye-in-hand** (``--eye-in-hand-seeds``, default 3): the same camera on the TA-40's flange looking at
the ChArUco board fixed in the cell (:func:`identification.simulation.eye_in_hand_cell`: 1 mm / 0.2
deg arm errors, 60 poses that see 12 corners or more, 40 held out, 0.1 px noise on the projected
corners). Per ``cv2.calibrateHandEye`` method (Tsai, Park, Daniilidis) on the nominal arm: the
hand-eye error against the exact one (the noise-free fit's, mm and deg) and the held-out
reprojection RMS per coordinate (px); then the same start's hand-eye transform and board pose
refined on the nominal arm (no arm errors), and the joint fit with the arm (Tsai's start): the
hand-eye error in its stated std, the held-out px, the tool point's RMS error in the board's
frame against the truth (mm) and the fit's time.
Then **the chain**, images -> pixels -> calibration, once per seed of ``--chain-seeds``: ``simulate
--images``'s experiment (a 7x5 board 80 mm out on a simulated TA-40's flange, random errors, a
camera 960 x 600 px, f = 1000 px, k1 = -0.12, where a square is 32 px wide; blur 0.5 px, noise 2
grey levels, 20% uneven light), ``--chain-images`` calibration and 20 held-out images rendered,
``detect``, ``calibrate --target --model geometric``. Per seed: the detector's error against the
rendered truth (RMS per coordinate, px; its coherence: the variance of an image's mean corner
error over sigma^2 / K, 1 for independent corners), the fit's sigma, the held-out reprojection
RMS against the detected held-out pixels and what ``accuracy`` expects of it, the held-out board
points against the true arm's (RMS mm), the stated RMS and the Cramer-Rao level at the
detector's noise (the stated covariance scaled by (detector px / fit sigma)^2); and the mean
(error / Cramer-Rao)^2 over the seeds, about 1 when the detector's noise is white.
Then the camera's intrinsics (issue 21, item 3), on tests/test_board_intrinsics.py's cell (a TA-40
with 1 mm / 0.2 deg errors, the ChArUco board on its flange, an 800 x 500 px camera with f = 1000 px,
k1 = -0.25, k2 = 0.12; ``--intrinsics-poses`` poses at 0.1 px noise, 30 held-out, ``--intrinsics-seeds``
seeds) calibrated three ways: the true intrinsics given (``--camera``), estimated with the arm (no
``--camera``: :mod:`identification.instruments.board_intrinsics`, terms k1, k2), and
``cv2.calibrateCamera``'s on the same detections given. It prints the held-out poses' pixel and
board-corner errors against the truth and fx's error.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from _common import emit, environment, positive_int
from numpy.typing import NDArray

from identification.data import MeasurementSet
from identification.estimation import Registration
from identification.images import (
    RenderOptions,
    Target,
    detect_images,
    detect_target,
    parse_target_spec,
    render_target,
    write_image_set,
)
from identification.images.render import texture
from identification.instruments.camera import CameraIntrinsics
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms

SPEC = "charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100"
CAMERA = CameraIntrinsics(np.array([[1400.0, 0.0, 960.0], [0.0, 1400.0, 600.0], [0.0, 0.0, 1.0]]),
                          np.array([-0.2, 0.08, 0.001, -0.0005, 0.0]), 1920, 1200)
CIRCLE = "circle:diameter_mm=60"
CONDITIONS = {"clean": RenderOptions(), "realistic": RenderOptions(blur_px=1.0, noise=3.0, light=0.4)}


def random_poses(target: Target, n: int, seed: int) -> list[Registration]:
    """Camera <- target: its centre at 0.5-0.9 m in the middle 60% of the view, tilted up to 40 deg."""
    rng = np.random.default_rng(seed)
    centre = target.points_mm().mean(axis=0)  # the middle of its points
    poses = []
    for _ in range(n):
        axis = rng.normal(size=3)
        rotation = cv2.Rodrigues(axis / np.linalg.norm(axis) * np.deg2rad(rng.uniform(0, 40)))[0]
        depth = rng.uniform(500.0, 900.0)
        uv = rng.uniform([0.2 * CAMERA.width, 0.2 * CAMERA.height], [0.8 * CAMERA.width, 0.8 * CAMERA.height])
        ray = np.linalg.solve(CAMERA.matrix, np.r_[uv, 1.0])
        poses.append(Registration(rotation, ray * depth - rotation @ centre))
    return poses


def condition(target: Target, name: str, n: int, seed: int, workdir: Path) -> dict:
    poses = random_poses(target, n, seed)
    options = CONDITIONS[name]
    rendered = [render_target(target, CAMERA, pose, RenderOptions(**{**options.__dict__, "seed": seed + i}))
                for i, pose in enumerate(poses)]
    errors, found, in_view, in_process = [], 0, 0, []
    for image in rendered:
        start = time.perf_counter()
        detection = detect_target(image.image, target)
        in_process.append(time.perf_counter() - start)
        errors += list(np.linalg.norm(detection.corners_px - image.corners_px[detection.ids], axis=1))
        found += len(detection.ids)
        in_view += int(np.isfinite(image.corners_px[:, 0]).sum())
    where = workdir / f"{target.kind}-{name}"
    images = write_image_set(where, target, CAMERA, rendered, poses, np.zeros((n, 6)))
    timings = {}
    for workers in sorted({1, os.cpu_count() or 1}):
        start = time.perf_counter()
        detect_images(images / "images.csv", target, Path(f"{where}-{workers}"), workers=workers)
        timings[str(workers)] = 1e3 * (time.perf_counter() - start) / n
    error = np.asarray(errors)
    return {"images": n, "corner_rms_px": rms(error),
            "corner_p95_px": float(np.percentile(error, 95)), "found_share": found / max(in_view, 1),
            "detect_in_process_ms": 1e3 * float(np.median(in_process)), "detect_images_ms_per_image": timings}


def eye_in_hand(seed: int, n_poses: int = 60, n_heldout: int = 40, noise_px: float = 0.1) -> dict:
    """One simulated eye-in-hand cell (module docstring): each start, refined on the nominal arm, joint."""
    from identification.estimation import Start, fit_data
    from identification.instruments.eye_in_hand import HAND_EYE_METHODS, EyeInHandMeasurement
    from identification.kinematic_errors import ErrorModel
    from identification.redundancy import analytical_elimination
    from identification.simulation import eye_in_hand_cell
    from ta40_pin import load_ta40

    em, rng = ErrorModel(load_ta40()), np.random.default_rng(seed)
    cell = eye_in_hand_cell(em, CAMERA, parse_target_spec(SPEC).points_mm(), rng)
    q, heldout_q = cell.configurations(em, n_poses, rng), cell.configurations(em, n_heldout, rng)
    def pixels(qs: np.ndarray, name: str, noise: float) -> MeasurementSet:
        return MeasurementSet(qs, cell.pixels(em, qs, noise, rng), name, kind="camera")

    data, heldout = pixels(q, "calibration", noise_px), pixels(heldout_q, "heldout", noise_px)
    exact_data = pixels(q, "noise-free", 0.0)
    model = EyeInHandMeasurement(CAMERA, cell.model.points_mm, noise_px)
    registration, start = model._initial(em, data)
    exact = fit_data(em, exact_data, model, start=Start(registration, np.zeros(em.n_parameters), start))[0]
    seen = np.isfinite(heldout.readings)

    def row(x: np.ndarray, hand_eye: np.ndarray, reg: Registration) -> dict:
        residual = model.linearize(em, x, hand_eye, reg, heldout).residual
        error = hand_eye - exact.instrument
        tool = reg.apply(em.positions_mm(x, heldout_q)) - cell.tool_points_mm(em, heldout_q)
        return {"hand_eye_error_mm": float(np.abs(error[:3]).max()),
                "hand_eye_error_deg": float(np.degrees(np.abs(error[3:]).max())),
                "heldout_px": rms(residual[seen]), "tool_rms_mm": rms(np.linalg.norm(tool, axis=1))}

    zero = np.zeros(em.n_parameters)
    out: dict = {"starts": {}}
    for method in HAND_EYE_METHODS:
        start_of = EyeInHandMeasurement(CAMERA, model.points_mm, noise_px, hand_eye_method=method)
        reg, hand_eye = start_of._initial(em, data)
        out["starts"][method] = row(zero, hand_eye, reg)
    kept = analytical_elimination(em, model)
    frame0 = kept.without([n for n in kept.names if not n.startswith("frame0.")], "the nominal arm")
    nominal = fit_data(em, data, model, frame0)[0]
    out["refined_on_nominal_arm"] = row(nominal.x, nominal.instrument, nominal.registration)
    began = time.perf_counter()
    joint = fit_data(em, data, model)[0]
    out["joint"] = {**row(joint.x, joint.instrument, joint.registration),
                    "fit_s": time.perf_counter() - began, "sigma_px": joint.noise_scale * noise_px,
                    "hand_eye_error_in_std": float(np.abs((joint.instrument - exact.instrument)
                                                          / joint.instrument_std).max())}
    return out


def eye_in_hand_table(cells: list[dict]) -> str:
    """Mean over the seeds of each row of :func:`eye_in_hand`."""
    lines = [f"eye-in-hand, {len(cells)} seed(s) (mean): hand-eye error (max over axes) against the exact "
             "one, held-out reprojection per coordinate, tool point against the truth",
             f"{'':<34} {'hand-eye mm':>11} {'deg':>7} {'held-out px':>11} {'tool mm':>8}"]
    names = [(f"calibrateHandEye {m} alone", ("starts", m)) for m in cells[0]["starts"]]
    names += [("refined on the nominal arm", ("refined_on_nominal_arm",)), ("joint with the arm", ("joint",))]
    for label, keys in names:
        rows = [cell[keys[0]][keys[1]] if len(keys) == 2 else cell[keys[0]] for cell in cells]
        mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        lines.append(f"{label:<34} {mean['hand_eye_error_mm']:>11.3f} {mean['hand_eye_error_deg']:>7.3f} "
                     f"{mean['heldout_px']:>11.3f} {mean['tool_rms_mm']:>8.3f}")
    joint = [cell["joint"] for cell in cells]
    lines.append(f"joint fit: sigma {np.mean([j['sigma_px'] for j in joint]):.3f} px, hand-eye error at most "
                 f"{max(j['hand_eye_error_in_std'] for j in joint):.2f} std, "
                 f"{np.mean([j['fit_s'] for j in joint]):.2f} s per fit")
    return "\n".join(lines)


def table(report: dict) -> str:
    lines = [f"{CAMERA.width} x {CAMERA.height} px, {report['images']} images per kind and condition; "
             f"load average {report['load_average']:.1f} on {report['cores']} cores",
             f"{'kind':<8} {'condition':<10} {'RMS px':>7} {'p95 px':>7} {'found':>6} {'in-proc ms':>10}  "
             "detect_images ms/image"]
    for kind, conditions in report["kinds"].items():
        for name, row in conditions.items():
            per = ", ".join(f"{w} worker(s) {ms:.1f}" for w, ms in row["detect_images_ms_per_image"].items())
            lines.append(f"{kind:<8} {name:<10} {row['corner_rms_px']:>7.3f} {row['corner_p95_px']:>7.3f} "
                         f"{100 * row['found_share']:>5.0f}% {row['detect_in_process_ms']:>10.1f}  {per}")
    return "\n".join(lines)


CHAIN_OPTIONS = RenderOptions(blur_px=0.5, noise=2.0, light=0.2)
"""The chain's images: simulate --images's defaults."""
CHAIN_CAMERA = CameraIntrinsics(np.array([[1000.0, 0.0, 480.0], [0.0, 1000.0, 300.0], [0.0, 0.0, 1.0]]),
                                np.array([-0.12, 0.05, 0.0008, -0.0004, 0.0]), 960, 600)
"""The chain's camera (tests/test_images.py's): 960 x 600 px, a quarter of the pixels of ``CAMERA``."""


def detector_errors(sim: Path, detected: Path) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """(M, 2) detected minus true pixels of every corner found in the calibration images, and the
    image of each (M,): render.json holds the truth."""
    from identification.data import read_measurements

    truth = json.loads((sim / "render.json").read_text())["images"]
    data = read_measurements(detected / "pixels.csv", 6)
    rows = np.array(data.lines) - 2  # the images with corners
    true = np.array([[[np.nan, np.nan] if c is None else c for c in truth[r]["corners_px"]] for r in rows])
    found = np.asarray(data.readings, float).reshape(true.shape)
    seen = np.isfinite(found).all(axis=2) & np.isfinite(true).all(axis=2)
    return np.asarray(found[seen] - true[seen]), np.nonzero(seen)[0]


def coherence(errors: NDArray[np.float64], image: NDArray[np.intp]) -> float:
    """Var(per-image mean error) / (sigma^2 / corners per image), per coordinate: 1 for independent
    corner errors, more when an image's corners move together (blur, distortion, a sub-pixel bias)."""
    means, expected = [], []
    sigma2 = float(np.mean(errors ** 2))
    for i in np.unique(image):
        mine = errors[image == i]
        means.append(mine.mean(axis=0))
        expected.append(sigma2 / len(mine))
    return float(np.mean(np.square(means)) / np.mean(expected))


def chain(seed: int, n_images: int, n_heldout: int, workdir: Path) -> dict:
    """simulate --images (seed), detect, calibrate --target (geometric), then the held-out images."""
    import contextlib
    import io

    from identification.calibrated_model import record_model
    from identification.cli import main as cli
    from identification.data import read_measurements
    from identification.images.simulated import BOARD_SPEC, write_board_simulation
    from identification.kinematic_errors import ErrorModel
    from identification.record import CalibrationRecord
    from identification.simulation import simulate_board
    from ta40_pin import load_ta40

    robot = load_ta40()
    em, target = ErrorModel(robot), parse_target_spec(BOARD_SPEC)
    focal_px = CHAIN_CAMERA.matrix[0, 0]
    where = workdir / f"chain-{seed}"
    experiment = simulate_board(em, target.points_mm(), n_images, n_heldout, seed,
                                distance_mm=focal_px * target.spacing_mm / 32.0, intrinsics=CHAIN_CAMERA)
    start = time.perf_counter()
    options = replace(CHAIN_OPTIONS, seed=seed)
    write_board_simulation(where / "sim", robot, experiment, target, CHAIN_CAMERA, options)
    render_s = time.perf_counter() - start
    write_camera_info(where / "cam.yaml")
    start = time.perf_counter()
    for csv, out in (("images.csv", "det"), ("heldout_images.csv", "heldout")):
        detect_images(where / "sim" / csv, target, where / out, workers=1)
    detect_s = time.perf_counter() - start
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = cli(["calibrate", str(where / "det" / "pixels.csv"), "--camera", str(where / "cam.yaml"),
                    "--target", str(where / "det" / "target.json"), "--pixel-noise-px", "0.1", "--model",
                    "geometric", "--out", str(where / "cal")])
    calibrate_s = time.perf_counter() - start
    if code != 0:
        raise RuntimeError(f"calibrate failed on seed {seed}")
    model = record_model(CalibrationRecord.read(where / "cal"))
    assert model is not None
    detector, image = detector_errors(where / "sim", where / "det")
    detector_px = float(rms(np.ravel(detector)))  # per coordinate
    heldout = read_measurements(where / "heldout" / "pixels.csv", 6)
    truth = json.loads((where / "sim" / "truth.json").read_text())
    rows = np.array(heldout.lines) - 2  # the held-out images detected
    true_mm = np.array(truth["heldout_true_targets_mm"])[rows]
    error_mm = np.linalg.norm(model.target_positions_mm(heldout.q_rad) - true_mm, axis=2)
    std_mm = model.target_std_mm(heldout.q_rad)
    predicted_px, _ = model.target_pixel_jacobians(heldout.q_rad, CHAIN_CAMERA)
    measured_px = np.asarray(heldout.readings, float).reshape(len(heldout), -1, 2)
    reading = np.linalg.norm(predicted_px - measured_px, axis=2)
    seen = np.isfinite(reading)
    stated_mm = float(rms(np.ravel(std_mm)))
    cramer_rao_mm = stated_mm * detector_px / model.sigma  # the stated covariance at the detector's noise
    model_px2 = np.trace(model.target_pixel_covariance_px2(heldout.q_rad, CHAIN_CAMERA), axis1=2, axis2=3)
    expected_px = np.hypot(rms(np.sqrt(model_px2[seen])), np.sqrt(2) * model.sigma)  # what validate measures
    return {"seed": seed, "images": n_images, "images_used": int(np.isfinite(
                read_measurements(where / "det" / "pixels.csv", 6).readings).any(axis=1).sum()),
            "heldout_images_used": len(heldout),
            "detector_rms_px": detector_px, "detector_mean_px": detector.mean(axis=0).tolist(),
            "detector_coherence": coherence(detector, image),
            "fit_sigma_px": model.sigma,
            "heldout_reprojection_rms_px": float(rms(np.ravel(reading[seen]))),
            "heldout_reprojection_expected_px": float(expected_px),
            "tool_error_rms_mm": float(rms(np.ravel(error_mm))), "tool_stated_mm": stated_mm,
            "tool_cramer_rao_mm": cramer_rao_mm,
            "seconds": {"render": render_s, "detect": detect_s, "calibrate": calibrate_s}}


def write_camera_info(path: Path) -> None:
    import yaml

    camera = CHAIN_CAMERA
    path.write_text(yaml.safe_dump({"image_width": camera.width, "image_height": camera.height,
                                    "camera_matrix": {"data": camera.matrix.ravel().tolist()},
                                    "distortion_model": "plumb_bob",
                                    "distortion_coefficients": {"data": camera.distortion.tolist()}}))


def chain_table(rows: list[dict]) -> str:
    head = "the chain, images -> pixels -> calibration (a 7x5 board on a simulated TA-40; held-out images):"
    columns = [("seed", "seed", "d"), ("images", "images_used", "d"), ("det px", "detector_rms_px", ".3f"),
               ("fit px", "fit_sigma_px", ".3f"), ("reproj px", "heldout_reprojection_rms_px", ".3f"),
               ("expected", "heldout_reprojection_expected_px", ".3f"),
               ("tool mm", "tool_error_rms_mm", ".4f"), ("stated", "tool_stated_mm", ".4f"),
               ("CR mm", "tool_cramer_rao_mm", ".4f")]
    lines = [head, " ".join(f"{name:>9}" for name, _, _ in columns) + f" {'tool/CR':>9}"]
    for r in rows:
        cells = [f"{r[key]:>9{form}}" for _, key, form in columns]
        lines.append(" ".join(cells) + f" {r['tool_error_rms_mm'] / r['tool_cramer_rao_mm']:>9.2f}")
    ratio = np.mean([(r["tool_error_rms_mm"] / r["tool_cramer_rao_mm"]) ** 2 for r in rows])
    lines.append(f"mean (tool error / Cramer-Rao)^2 over the seeds: {ratio:.2f} (about 1 when the detector's "
                 "noise is white and the stated accuracy holds)")
    return "\n".join(lines)

INTRINSICS_CAMERA = CameraIntrinsics(np.array([[1000.0, 0.0, 400.0], [0.0, 1000.0, 250.0], [0.0, 0.0, 1.0]]),
                                     np.array([-0.25, 0.12, 0.0, 0.0, 0.0]), 800, 500)
"""The camera of the intrinsics section: tests/test_board_intrinsics.py's."""
INTRINSICS_METHODS = ("known", "joint", "calibrateCamera")


def board_cell(em: ErrorModel, seed: int, n: int) -> tuple[np.ndarray, Registration, np.ndarray, np.ndarray]:
    """A TA-40 with random errors (1 mm, 0.2 deg), the ChArUco board 80 mm out on its flange facing
    a camera 1.2 m away at the middle pose, and ``n`` + 30 poses about it (+-0.25 rad per joint):
    the errors, camera <- base, the board pose on the tool (t mm, r rad) and the joint values."""
    import pinocchio as pin

    from identification.simulation import look_at, random_errors

    rng = np.random.default_rng(seed)
    x = random_errors(em, rng, 1.0, 0.2)
    q0 = np.array([0.3, -0.6, 0.9, 0.2, 0.5, 0.1])
    flange = em.placements(x, q0[None])[0]
    camera = look_at(flange[:3, 3] + 1200.0 * np.array([0.6, 0.6, 0.52]) / np.linalg.norm([0.6, 0.6, 0.52]),
                     flange[:3, 3])
    rotation = flange[:3, :3].T @ camera.rotation.T
    pose = np.r_[-rotation @ np.array([105.0, 75.0, 0.0]) + [0.0, 0.0, 80.0], pin.log3(rotation)]
    return x, camera, pose, q0 + rng.uniform(-0.25, 0.25, (n + 30, 6))


def intrinsics_seed(em: ErrorModel, points_mm: np.ndarray, seed: int, n: int, noise_px: float) -> dict:
    """One cell calibrated three ways: the true intrinsics given; estimated with the arm; calibrateCamera's
    given. Errors on the 30 held-out poses against the truth: their pixels, px, and board corners in the
    camera frame, mm; fx's error, px."""
    from identification.data import MeasurementSet
    from identification.estimation import fit_data
    from identification.images.intrinsics import zhang_calibration
    from identification.instruments import BoardIntrinsicsMeasurement, BoardMeasurement
    from identification.instruments.camera import in_view

    x, camera, pose, q = board_cell(em, seed, n)
    truth = BoardMeasurement(INTRINSICS_CAMERA, points_mm)
    exact = truth._linearize(em, x, pose, q, camera)[0].reshape(len(q), -1, 2)
    corners = truth.target_positions_mm(em, x, pose, camera, q)
    exact[~in_view(corners, exact, INTRINSICS_CAMERA)] = np.nan
    noisy = exact + np.random.default_rng(seed + 1000).normal(0.0, noise_px, exact.shape)
    data = MeasurementSet(q[:n], noisy[:n].reshape(n, -1), "pixels", kind="camera")
    zhang = zhang_calibration(data.readings, points_mm, 800, 500, ("k1", "k2")).intrinsics
    models = {"known": BoardMeasurement(INTRINSICS_CAMERA, points_mm, noise_px),
              "joint": BoardIntrinsicsMeasurement(INTRINSICS_CAMERA, points_mm, noise_px,
                                                  distortion_terms=("k1", "k2")),
              "calibrateCamera": BoardMeasurement(zhang, points_mm, noise_px)}
    out = {}
    for name, model in models.items():
        result, _ = fit_data(em, data, model)
        held = q[n:]
        predicted = model._linearize(em, result.x, result.instrument, held, result.registration)[0]
        pixel_error = np.linalg.norm(predicted.reshape(30, -1, 2) - exact[n:], axis=2)
        held_corners = model.target_positions_mm(em, result.x, result.instrument, result.registration, held)
        corner_error = np.linalg.norm(held_corners - corners[n:], axis=2)
        fx = result.instrument[6] if name == "joint" else model.intrinsics.matrix[0, 0]
        out[name] = {"heldout_pixel_rms_px": rms(pixel_error[np.isfinite(pixel_error)]),
                     "heldout_corner_rms_mm": rms(corner_error[np.isfinite(pixel_error)]),
                     "fx_error_px": float(fx - 1000.0),
                     "fx_std_px": float(result.instrument_std[6]) if name == "joint" else None}
    return out


def intrinsics_section(seeds: int, poses: int, noise_px: float = 0.1) -> dict:
    """Calibration accuracy with known intrinsics, jointly estimated ones, and calibrateCamera's alone."""
    from identification.images import parse_target_spec
    from ta40_pin import load_ta40

    em = ErrorModel(load_ta40())
    points_mm = np.asarray(parse_target_spec(SPEC).points_mm(), float)
    runs = [intrinsics_seed(em, points_mm, seed, poses, noise_px) for seed in range(seeds)]
    return {"seeds": seeds, "poses": poses, "noise_px": noise_px,
            "camera": {"K": INTRINSICS_CAMERA.matrix.ravel().tolist(),
                       "D": INTRINSICS_CAMERA.distortion.tolist()},
            "methods": {name: {key: [run[name][key] for run in runs] for key in runs[0][name]}
                        for name in INTRINSICS_METHODS}}


def intrinsics_table(section: dict) -> str:
    lines = [f"calibration with the intrinsics known, estimated with the arm (k1, k2), or calibrateCamera's: "
             f"{section['poses']} poses, {section['noise_px']} px noise, 30 held-out poses, "
             f"{section['seeds']} seeds (mean over seeds; held-out errors against the truth)",
             f"{'intrinsics':<16} {'pixel RMS px':>12} {'corner RMS mm':>13} {'|fx error| px':>13}"]
    for name, values in section["methods"].items():
        lines.append(f"{name:<16} {np.mean(values['heldout_pixel_rms_px']):>12.4f} "
                     f"{np.mean(values['heldout_corner_rms_mm']):>13.4f} "
                     f"{np.mean(np.abs(values['fx_error_px'])):>13.3f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=positive_int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eye-in-hand-seeds", type=int, default=3, help="eye-in-hand cells (0: none)")
    parser.add_argument("--chain-seeds", type=lambda text: max(0, int(text)), default=3,
                        help="seeds of the chain images -> pixels -> calibration (0: none; default 3)")
    parser.add_argument("--chain-images", type=positive_int, default=30)
    parser.add_argument("--json-out", type=Path)
    parser.add_argument("--intrinsics-seeds", type=positive_int, default=3)
    parser.add_argument("--intrinsics-poses", type=positive_int, default=60)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as workdir:
        chains = [chain(seed, args.chain_images, 20, Path(workdir)) for seed in range(args.chain_seeds)]
        poster = Path(workdir) / "poster.png"
        cv2.imwrite(str(poster), texture(400, 300, args.seed))
        targets = [parse_target_spec(SPEC), parse_target_spec(f"image:{poster},width_mm=240"),
                   parse_target_spec(CIRCLE)]
        kinds = {t.kind: {name: condition(t, name, args.images, args.seed, Path(workdir))
                          for name in CONDITIONS} for t in targets}
    report = {"benchmark": "bench_images", "images": args.images, "seed": args.seed,
              "targets": {"charuco": SPEC, "circle": CIRCLE,
                          "image": "image:poster.png,width_mm=240 (texture(400, 300, seed))"},
              "camera": {"width": CAMERA.width, "height": CAMERA.height, "K": CAMERA.matrix.ravel().tolist(),
                         "D": CAMERA.distortion.tolist()},
              "kinds": kinds, "chain": chains, "cores": os.cpu_count(), "load_average": os.getloadavg()[0],
              "environment": environment(opencv=cv2.__version__),
              "intrinsics": intrinsics_section(args.intrinsics_seeds, args.intrinsics_poses)}
    cells = [eye_in_hand(args.seed + k) for k in range(args.eye_in_hand_seeds)]
    report["eye_in_hand"] = cells
    text = table(report) + ("\n\n" + chain_table(chains) if chains else "")
    text += "\n\n" + intrinsics_table(report["intrinsics"])
    emit(report, text + ("\n\n" + eye_in_hand_table(cells) if cells else ""), args.json_out)

if __name__ == "__main__":
    main()
