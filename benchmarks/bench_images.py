"""Benchmark: target detection in images against rendered truth, accuracy and speed.

    python benchmarks/bench_images.py [--images 8] [--seed 0] [--json-out PATH]
                                      [--intrinsics-seeds 3] [--intrinsics-poses 60]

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
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from _common import emit, environment, positive_int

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
    data = MeasurementSet(q[:n], np.full((n, 3), np.nan), "pixels", readings=noisy[:n].reshape(n, -1),
                          kind="camera")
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
    parser.add_argument("--json-out", type=Path)
    parser.add_argument("--intrinsics-seeds", type=positive_int, default=3)
    parser.add_argument("--intrinsics-poses", type=positive_int, default=60)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as workdir:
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
              "kinds": kinds, "cores": os.cpu_count(), "load_average": os.getloadavg()[0],
              "environment": environment(opencv=cv2.__version__),
              "intrinsics": intrinsics_section(args.intrinsics_seeds, args.intrinsics_poses)}
    emit(report, table(report) + "\n\n" + intrinsics_table(report["intrinsics"]), args.json_out)


if __name__ == "__main__":
    main()
