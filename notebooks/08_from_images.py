# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     notebook_metadata_filter: -jupytext.text_representation.jupytext_version
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 08 From images: a board on the arm, a camera in the cell
#
# The camera instrument reads pixels; this notebook starts one step earlier, from images. A
# ChArUco board (7 x 5 squares of 30 mm, 24 inner corners) sits 80 mm out on the flange of a
# simulated TA-40 with random errors (1 mm and 0.2 deg in every generalized error); a camera
# fixed in the cell (eye-to-hand, 640 x 400 px, f = 800 px, a distorting lens) photographs it
# at each pose. The chain is the command line's:
#
# 1. `simulate --images DIR --camera cam.yaml`: the images, `images.csv` (`image,q1,...,q6`),
#    a held-out set, the board's spec (`target.txt`) and the truth (`truth.json`, `render.json`);
# 2. `detect images.csv --target SPEC --out D`: the corners, `D/pixels.csv` and `D/target.json`;
# 3. `calibrate D/pixels.csv --camera cam.yaml --target D/target.json`: the arm and the
#    board's pose on the tool (started from the robot-world/hand-eye solution);
# 4. `validate` on the held-out images' pixels;
#
# and then the numbers against the truth: the detector's error against the rendered corners,
# the held-out board points against the true arm's, and the stated accuracy. Small on
# purpose (12 calibration images, 6 held-out): the run takes well under 30 s. The source is
# `08_from_images.py` (jupytext percent format), paired with `08_from_images.ipynb`.

# %%
# %matplotlib inline
import contextlib
import json
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import yaml

from identification.calibrated_model import record_model
from identification.cli import main
from identification.data import read_measurements
from identification.images import RenderOptions, detect_charuco, parse_target_spec, render_target
from identification.images.simulated import BOARD_SPEC
from identification.instruments import CameraIntrinsics
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import simulate_board
from ta40_pin import load_ta40

camera = CameraIntrinsics(np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 200.0], [0.0, 0.0, 1.0]]),
                          np.array([-0.12, 0.05, 0.0008, -0.0004, 0.0]), 640, 400)
work = Path(tempfile.mkdtemp(prefix="ta40-from-images-"))
(work / "cam.yaml").write_text(yaml.safe_dump({
    "image_width": camera.width, "image_height": camera.height,
    "camera_matrix": {"data": camera.matrix.ravel().tolist()}, "distortion_model": "plumb_bob",
    "distortion_coefficients": {"data": camera.distortion.tolist()}}))
em = ErrorModel(load_ta40())
board = parse_target_spec(BOARD_SPEC)
print(f"{board.spec}: {len(board.ids)} corners, {board.spacing_mm:g} mm apart")

# %% [markdown]
# ## One image and its detections
#
# `simulate_board` draws the arm, the camera pose and the board's pose on the tool; the camera
# stands where a square is 32 px wide (f x 30 mm / 32 px = 750 mm from the flange) and looks at
# the flange from outside the arm. The renderer draws the board at the first pose (blur 0.5 px,
# noise 2 grey levels, a 20% uneven light); the detector finds its corners; the truth is the
# corners projected through the same lens.

# %%
experiment = simulate_board(em, board.points_mm(), 12, 6, seed=0, distance_mm=750.0, intrinsics=camera)
pose = experiment.board_poses(em, experiment.q_calibration[:1])[0]
image = render_target(board, camera, pose, RenderOptions(blur_px=0.5, noise=2.0, light=0.2))
found = detect_charuco(image.image, board)
error_px = found.corners_px - image.corners_px[found.ids]
print(f"{len(found.ids)} of {len(board.ids)} corners found; error against the truth "
      f"{rms(np.ravel(error_px)):.3f} px RMS per coordinate, largest {np.abs(error_px).max():.3f} px")
assert len(found.ids) == 24 and rms(np.ravel(error_px)) < 0.15

fig, (whole, close) = plt.subplots(1, 2, figsize=(11, 3.6))
for ax in (whole, close):
    ax.imshow(image.image, cmap="gray", vmin=0, vmax=255)
    ax.plot(*image.corners_px.T, "o", mfc="none", mec="lime", ms=7, label="true corner")
    ax.plot(*found.corners_px.T, "+", color="red", ms=7, label="detected")
centre = found.corners_px.mean(axis=0)
close.set_xlim(centre[0] - 40, centre[0] + 40)
close.set_ylim(centre[1] + 25, centre[1] - 25)
whole.set_title("the board at the first pose")
close.set_title("close up: detections against the truth")
whole.legend(loc="lower left", fontsize=8)
plt.tight_layout()

# %% [markdown]
# ## The chain through the command line
#
# The same experiment (seed 0), now as `ta40-calib` runs it: simulate the image set, detect
# the board in both sets, calibrate the geometric model with the board, validate on the
# held-out images. (Run from the work directory, so the paths it prints are relative.)

# %%
@contextlib.contextmanager
def inside(directory):
    before = os.getcwd()
    os.chdir(directory)
    try:
        yield
    finally:
        os.chdir(before)


with inside(work):
    assert main(["simulate", "--camera", "cam.yaml", "--images", "sim", "--poses", "12", "--heldout", "6",
                 "--distance-mm", "750"]) == 0
    spec = Path("sim/target.txt").read_text().strip()
    for csv, out in (("images.csv", "det"), ("heldout_images.csv", "heldout")):
        assert main(["detect", f"sim/{csv}", "--target", spec, "--out", out, "--workers", "1"]) == 0
    assert main(["calibrate", "det/pixels.csv", "--camera", "cam.yaml", "--target", "det/target.json",
                 "--pixel-noise-px", "0.1", "--model", "geometric", "--out", "cal"]) == 0
    assert main(["validate", "cal", "heldout/pixels.csv", "--camera", "cam.yaml"]) == 0

# %% [markdown]
# ## Against the truth
#
# `render.json` holds every image's true corners, `truth.json` the true arm and the held-out
# board points in the camera frame. Two comparisons:
#
# * the **detector**: the detected corners against the rendered ones (the pixel noise the
#   chain works with; the fit's sigma should match it);
# * the **calibrated arm**: the held-out board points it predicts against the true arm's, in
#   mm, with the accuracy the calibration states for them (first order, from the identified
#   covariance: `target_std_mm`).

# %%
render = json.loads((work / "sim" / "render.json").read_text())
truth = json.loads((work / "sim" / "truth.json").read_text())
pixels = read_measurements(work / "det" / "pixels.csv", 6)
true_px = np.array([[[np.nan] * 2 if c is None else c for c in render["images"][line - 2]["corners_px"]]
                    for line in pixels.lines])
detector = (pixels.readings.reshape(true_px.shape) - true_px).reshape(-1, 2)
detector = detector[np.isfinite(detector).all(axis=1)]
model = record_model(CalibrationRecord.read(work / "cal"))
heldout_q = np.loadtxt(work / "sim" / "heldout_images.csv", delimiter=",", skiprows=1, usecols=range(1, 7))
true_mm = np.array(truth["heldout_true_targets_mm"])
error_mm = np.linalg.norm(model.target_positions_mm(heldout_q) - true_mm, axis=2)
stated_mm = rms(np.ravel(model.target_std_mm(heldout_q)))
print(f"detector: {len(detector)} corners in {len(pixels)} images, {rms(np.ravel(detector)):.3f} px RMS "
      f"per coordinate; the fit's sigma {model.sigma:.3f} px")
print(f"held-out board points ({error_mm.size}): calibrated arm {rms(np.ravel(error_mm)):.3f} mm RMS "
      f"against the truth, stated {stated_mm:.3f} mm; largest {error_mm.max():.3f} mm")
assert rms(np.ravel(error_mm)) < 3 * stated_mm

# %% [markdown]
# Most of that error lies along the camera's line of sight: a camera measures directions, and
# the board's depth comes only from its apparent size, so depth is the weak axis (about three
# quarters of the stated variance). The stated figure is a first-order covariance; over many
# arms it holds (`tests/test_board.py`, `test_the_stated_accuracy_of_a_board_holds_over_many_arms`),
# and `benchmarks/bench_images.py` measures this chain over several seeds against the
# Cramer-Rao level of the detector's noise.

# %%
sight = true_mm / np.linalg.norm(true_mm, axis=2, keepdims=True)
along = np.sum((model.target_positions_mm(heldout_q) - true_mm) * sight, axis=2)
print(f"along the line of sight: {rms(np.ravel(along)):.3f} mm RMS of the "
      f"{rms(np.ravel(error_mm)):.3f} mm")
