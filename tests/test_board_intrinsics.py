"""The camera's intrinsics estimated with the arm (issue 21, item 3): ``calibrate pixels.csv --target
target.json`` without ``--camera`` fits fx, fy, cx, cy and the plumb_bob terms that cross-validation
chooses, started by ``cv2.calibrateCamera`` (Zhang), and writes camera_info.yaml beside calibrated.urdf.

The cell is test_board's (a simulated TA-40 with 1 mm / 0.2 deg errors, a 7x5 ChArUco board on the
flange, a camera 1.2 m away, 800 x 500 px, f = 1000 px), here with k1 = -0.25, k2 = 0.12 and no
tangential terms (or no distortion at all), 60 views at 0.1 px noise, 30 held-out views.

Measured (seeds 0-4, terms k1, k2): every intrinsic within 2.2 of its stated std of the truth (fx, fy
std 0.17-0.21 px, cx 0.7-0.8 px, cy 0.4 px, k1 0.0012, k2 0.006); calibrateCamera alone on the same
detections is off by 4 to 26 of those std in fx, fy (its views, tied by no kinematics, tilt the board
little). Held-out views re-projected after their own solvePnP, against their noise-free pixels:
0.001-0.012 px through the joint fit's intrinsics, 0.003-0.13 px through calibrateCamera's; against
the noisy detections both are the noise, 0.129-0.134 px.
"""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from identification.data import write_measurements
from identification.estimation import fit_data
from identification.images.intrinsics import choose_distortion, reprojection_rms, zhang_calibration
from identification.instruments import BoardIntrinsicsMeasurement, BoardMeasurement, read_camera_info
from identification.instruments.board_intrinsics import CAMERA_INFO, DISTORTION_TERMS
from identification.instruments.camera import CameraIntrinsics, camera_info_text, in_view
from identification.kinematic_errors import ErrorModel
from ta40_pin import load_ta40

from .test_board import SPEC, Truth, camera_file, write_target

K = np.array([[1000.0, 0.0, 400.0], [0.0, 1000.0, 250.0], [0.0, 0.0, 1.0]])
RADIAL = CameraIntrinsics(K, np.array([-0.25, 0.12, 0.0, 0.0, 0.0]), 800, 500)
PINHOLE = CameraIntrinsics(K, np.zeros(5), 800, 500)
NOISE_PX = 0.1
SEEDS = range(5)


@pytest.fixture(scope="module")
def em() -> ErrorModel:
    return ErrorModel(load_ta40())


@pytest.fixture(scope="module")
def points_mm() -> np.ndarray:
    """The board's 24 corners (mm, board frame), as target.json gives them."""
    from identification.images.targets import parse_target_spec

    return parse_target_spec(SPEC).points_mm().astype(float)


def true_values(camera: CameraIntrinsics, terms: tuple[str, ...]) -> np.ndarray:
    return BoardIntrinsicsMeasurement(camera, np.eye(3), distortion_terms=terms).intrinsic_values(camera)


def board_pixels(em, truth: Truth, camera: CameraIntrinsics, q: np.ndarray,
                 noise_px: float = NOISE_PX) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2K) pixels with noise and without, NaN where not seen, through ``camera``."""
    model = BoardMeasurement(camera, truth.points_mm)
    exact = model._linearize(em, truth.x, truth.pose, q, truth.camera)[0].reshape(len(q), -1, 2)
    seen = in_view(model.target_positions_mm(em, truth.x, truth.pose, truth.camera, q), exact, camera)
    noisy = exact + truth.rng.normal(0.0, noise_px, exact.shape)
    noisy[~seen], exact[~seen] = np.nan, np.nan
    return noisy.reshape(len(q), -1), exact.reshape(len(q), -1)


class Cell:
    """One seed's calibration views and held-out views (noisy and exact) through ``camera``."""

    def __init__(self, em, points_mm, camera: CameraIntrinsics, seed: int, n: int = 60):
        self.truth = Truth(em, points_mm, seed=seed)
        self.q, self.heldout_q = self.truth.configurations(n), self.truth.configurations(30)
        self.pixels = board_pixels(em, self.truth, camera, self.q)[0]
        self.heldout, self.heldout_exact = board_pixels(em, self.truth, camera, self.heldout_q)
        self.data = camera_file(self.q, self.pixels, "pixels")


@pytest.fixture(scope="module")
def fits(em, points_mm):
    """Per seed: the cell and the joint fit with k1, k2 (the truth's terms)."""
    out = []
    for seed in SEEDS:
        cell = Cell(em, points_mm, RADIAL, seed)
        model = BoardIntrinsicsMeasurement.for_data(em, cell.data, intrinsics=RADIAL, points_mm=points_mm,
                                                    pixel_noise_px=NOISE_PX, distortion_terms=("k1", "k2"))
        result, _ = fit_data(em, cell.data, model)
        assert result.converged and 0.8 < result.noise_scale < 1.2
        out.append((cell, model, result))
    return out


def test_the_intrinsics_jacobian_is_the_finite_difference_of_the_pixels(em, points_mm):
    """Every instrument column (board pose, fx, fy, cx, cy, k1, k2, p1, p2, k3) at a distorting camera."""
    cell = Cell(em, points_mm, RADIAL, 0, n=3)
    camera = CameraIntrinsics(K, np.array([-0.25, 0.12, 0.001, -0.0005, 0.02]), 800, 500)
    model = BoardIntrinsicsMeasurement(camera, points_mm, distortion_terms=DISTORTION_TERMS)
    instrument = np.r_[cell.truth.pose, model.intrinsic_values(camera)]
    assert len(instrument) == len(model.instrument_layout) == 15
    _, _, jac = model._linearize(em, cell.truth.x, instrument, cell.q, cell.truth.camera)
    for i in range(len(instrument)):
        step = np.zeros_like(instrument)
        step[i] = 1e-6 * max(1.0, abs(instrument[i]))
        plus = model._linearize(em, cell.truth.x, instrument + step, cell.q, cell.truth.camera)[0]
        minus = model._linearize(em, cell.truth.x, instrument - step, cell.q, cell.truth.camera)[0]
        scale = np.abs(jac[:, :, i]).max()
        np.testing.assert_allclose(jac[:, :, i], (plus - minus) / (2 * step[i]), rtol=0, atol=1e-6 * scale)


def test_a_camera_info_written_is_read_back_as_the_same_intrinsics(tmp_path):
    import yaml

    camera = CameraIntrinsics(np.array([[1001.5, 0.0, 401.25], [0.0, 999.75, 249.5], [0.0, 0.0, 1.0]]),
                              np.array([-0.25, 0.12, 0.001, -0.0005, 0.02]), 800, 500)
    (tmp_path / "cam.yaml").write_text(camera_info_text(camera, "cell"))
    back = read_camera_info(tmp_path / "cam.yaml")
    np.testing.assert_array_equal(back.matrix, camera.matrix)
    np.testing.assert_array_equal(back.distortion, camera.distortion)
    assert (back.width, back.height) == (800, 500)
    content = yaml.safe_load((tmp_path / "cam.yaml").read_text())
    assert content["camera_name"] == "cell" and content["distortion_model"] == "plumb_bob"
    assert content["rectification_matrix"]["data"] == np.eye(3).ravel().tolist()
    assert content["projection_matrix"]["data"] == np.c_[camera.matrix, np.zeros(3)].ravel().tolist()


def test_the_joint_fit_recovers_the_intrinsics_within_their_stated_std(fits):
    """Over 5 seeds x 6 intrinsics, |error| / std: none beyond 3.5 (chance rate 0.05% each), and
    their mean square in a band around 1 (a std 2x too small or too large fails it)."""
    z = np.array([(result.instrument[6:] - true_values(RADIAL, ("k1", "k2"))) / result.instrument_std[6:]
                  for _, _, result in fits])
    assert np.all(np.isfinite(z)) and np.abs(z).max() < 3.5, z
    assert 0.3 < np.mean(z ** 2) < 2.5, z


def test_the_joint_fit_re_projects_held_out_views_at_least_as_well_as_calibrate_camera_alone(fits, points_mm):
    """Held-out views, each re-projected after its own solvePnP through the joint fit's intrinsics
    and through calibrateCamera's on the same detections (same terms)."""
    for cell, model, result in fits:
        joint = model.camera_at(result.instrument)
        alone = zhang_calibration(cell.pixels, points_mm, 800, 500, ("k1", "k2")).intrinsics
        noisy = (reprojection_rms(cell.heldout, points_mm, joint),
                 reprojection_rms(cell.heldout, points_mm, alone))
        exact = (reprojection_rms(cell.heldout_exact, points_mm, joint),
                 reprojection_rms(cell.heldout_exact, points_mm, alone))
        assert exact[0] <= exact[1] and exact[0] < 0.03, exact  # px: the intrinsics' own error
        assert noisy[0] <= 1.002 * noisy[1], noisy  # both are the detector's noise, 0.13 px


def test_cross_validation_chooses_no_distortion_when_the_lens_has_none(em, points_mm):
    cell = Cell(em, points_mm, PINHOLE, 7, n=40)
    model = choose_distortion(em, cell.data, points_mm, 800, 500, NOISE_PX)
    assert model.distortion_terms == () and model.choice["chosen"] == "none", model.choice
    assert [c["terms"] for c in model.choice["candidates"]] == ["none", "k1", "k1,k2", "k1,k2,p1,p2",
                                                               "k1,k2,p1,p2,k3"]


@pytest.fixture(scope="module")
def calibrated(em, points_mm, tmp_path_factory):
    """``calibrate`` without --camera on a k1, k2 lens's pixels, written as detect writes them."""
    from identification.cli import main

    cell = Cell(em, points_mm, RADIAL, 11)
    out = tmp_path_factory.mktemp("intrinsics")
    write_measurements(out / "pixels.csv", cell.data)
    write_measurements(out / "heldout.csv", camera_file(cell.heldout_q, cell.heldout, "heldout"))
    write_target(out / "target.json", points_mm)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["calibrate", str(out / "pixels.csv"), "--target", str(out / "target.json"),
                     "--pixel-noise-px", str(NOISE_PX), "--model", "geometric",
                     "--out", str(out / "cal")]) == 0
    (out / "printed.txt").write_text(printed.getvalue())
    return out


def test_calibrate_without_a_camera_chooses_k1_k2_and_records_the_intrinsics_with_their_std(calibrated):
    report = json.loads((calibrated / "cal" / "report.json").read_text())
    assert report["measurement"]["kind"] == "board_intrinsics"
    reference = report["measurement"]["reference"]
    assert reference["distortion_terms"] == ["k1", "k2"], reference["distortion_choice"]
    names = ["camera.fx", "camera.fy", "camera.cx", "camera.cy", "camera.k1", "camera.k2"]
    assert list(reference["intrinsics"]) == names
    estimates = report["instrument_estimates"]
    truth = true_values(RADIAL, ("k1", "k2"))
    for name, true in zip(names, truth):
        intrinsic = reference["intrinsics"][name]
        assert intrinsic["determined"] and intrinsic["std"] == estimates[name]["std"]
        assert abs(estimates[name]["value"] - true) < 4 * intrinsic["std"], (name, intrinsic, true)
    assert report["sigma_unit"] == "px" and report["sigma"] < 1.2 * NOISE_PX
    printed = (calibrated / "printed.txt").read_text()
    line = "camera intrinsics (distortion terms: k1, k2, by 5-fold cross-validation): fx 1"
    assert line in printed, printed
    assert "camera_info.yaml" in printed


def test_the_camera_info_beside_calibrated_urdf_is_the_fitted_camera(calibrated):
    report = json.loads((calibrated / "cal" / "report.json").read_text())
    assert (calibrated / "cal" / "calibrated.urdf").exists()
    camera = read_camera_info(calibrated / "cal" / CAMERA_INFO)
    value = {name: e["value"] for name, e in report["instrument_estimates"].items()}
    fx, fy, cx, cy = (value[f"camera.{name}"] for name in ("fx", "fy", "cx", "cy"))
    np.testing.assert_allclose(camera.matrix, [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(camera.distortion, [value["camera.k1"], value["camera.k2"], 0.0, 0.0, 0.0])
    assert (camera.width, camera.height) == (800, 500)


def test_calibrate_force_replaces_its_own_output_with_a_camera_info(calibrated):
    """camera_info.yaml is one of calibrate's files: --force replaces a directory holding it."""
    from identification.outputs import check_output_dir

    assert check_output_dir(calibrated / "cal", force=True) == calibrated / "cal"


def test_validate_reads_the_intrinsics_from_the_calibration(calibrated, capsys):
    """Held-out pixels of the same cell: after calibration at the noise (0.1 px x sqrt 2 per pixel)."""
    import re

    from identification.cli import main

    assert main(["validate", str(calibrated / "cal"), str(calibrated / "heldout.csv")]) == 0
    line = capsys.readouterr().out
    after = float(re.search(r"after .*RMS ([0-9.]+) px", line).group(1))
    assert "board point pixels" in line and after < 1.3 * np.sqrt(2) * NOISE_PX, line


def test_the_stated_pixel_accuracy_holds_with_estimated_intrinsics(fits):
    """Held-out board pixels (5 seeds x 30 views, 60 calibration views, 0.1 px, k1 = -0.25): each
    fit's predicted pixel through its own intrinsics against the noise-free one, and the model error
    model.json states (the joint covariance of the arm, the board's points and the intrinsics).
    Pooled RMS measured / stated in 0.8-1.25 and the share within each reading's 95% radius in
    0.90-0.99. Were the statement right, chance leaves the band 3.6% of the time (0.3% the ratio,
    3.4% the coverage: 4,000 draws of each fit's error from its covariance through these readings).
    Measured: ratio 0.96, coverage 0.94. Without the intrinsics (the covariance of the arm and the
    board's points alone) the stated RMS is 0.71-0.90 px against 0.015-0.019 px measured."""
    from identification.calibrated_model import CalibratedModel
    from identification.radius import normal_radius_quantile

    errors, variances, radii = [], [], []
    for cell, model, result in fits:
        calibrated = CalibratedModel.from_result(result)
        camera = model.camera_at(result.instrument)
        pixels, _ = calibrated.target_pixel_jacobians(cell.heldout_q, camera)
        seen = np.isfinite(cell.heldout_exact.reshape(pixels.shape)).all(axis=2)
        covariance = calibrated.target_pixel_covariance_px2(cell.heldout_q, camera)[seen]
        errors.append((pixels - cell.heldout_exact.reshape(pixels.shape))[seen])
        variances.append(np.trace(covariance, axis1=1, axis2=2))
        radii.append(normal_radius_quantile(covariance, 0.95))
    error = np.concatenate(errors)
    ratio = np.sqrt(np.sum(error**2) / np.sum(np.concatenate(variances)))
    coverage = np.mean(np.linalg.norm(error, axis=1) <= np.concatenate(radii))
    assert 0.8 < ratio < 1.25 and 0.90 < coverage < 0.99, (ratio, coverage)


def test_accuracy_and_predict_of_estimated_intrinsics_include_their_uncertainty(calibrated, capsys):
    """accuracy --camera states the held-out reprojection error validate measures (ratio within
    0.8-1.25; 690 readings of 0.1 px noise: chance leaves it less than once in 10^6) and says the
    intrinsics' uncertainty is in it; predict --camera says so in its header."""
    import re

    from identification.cli import main

    cal, camera = calibrated / "cal", str(calibrated / "cal" / CAMERA_INFO)
    assert main(["accuracy", "--calibration", str(cal), "--camera", camera, "--json"]) == 0
    stated = json.loads(capsys.readouterr().out)
    assert stated["intrinsics_uncertainty"] == "included"
    assert stated["estimated_intrinsics"] == ["camera.fx", "camera.fy", "camera.cx", "camera.cy", "camera.k1",
                                              "camera.k2"]
    assert "the camera's intrinsics" in stated["source"]
    assert main(["validate", str(cal), str(calibrated / "heldout.csv")]) == 0
    measured = float(re.search(r"after .*RMS ([0-9.]+) px", capsys.readouterr().out).group(1))
    assert 0.8 < measured / stated["heldout_measured_rms_px"] < 1.25, (measured, stated)
    poses = calibrated / "poses_only.csv"
    rows = (calibrated / "heldout.csv").read_text().splitlines()
    poses.write_text("\n".join(",".join(row.split(",")[:6]) for row in rows) + "\n")
    out = calibrated / "predicted.csv"
    assert main(["predict", str(cal), str(poses), "--camera", camera, "--out", str(out)]) == 0
    header = out.read_text().splitlines()[0]
    assert "includes the uncertainty of the camera's intrinsics" in header, header


def test_a_camera_other_than_the_estimated_one_is_refused_by_accuracy_and_predict(calibrated, capsys):
    """The pixel covariance belongs to the intrinsics the calibration estimated: another
    --camera (one focal length changed by 1 px, some 5 of its std) would be stated with it, a
    claim about a camera nobody fitted. accuracy and predict refuse it in one line, naming the
    term; the camera_info.yaml calibrate wrote is accepted (the test above)."""
    from identification.cli import main

    cal = calibrated / "cal"
    fitted = read_camera_info(cal / CAMERA_INFO)
    matrix = fitted.matrix.copy()
    matrix[0, 0] += 1.0
    other = calibrated / "other_camera.yaml"
    other.write_text(camera_info_text(CameraIntrinsics(matrix, fitted.distortion, fitted.width,
                                                       fitted.height)))
    poses = calibrated / "poses_for_other.csv"
    rows = (calibrated / "heldout.csv").read_text().splitlines()
    poses.write_text("\n".join(",".join(row.split(",")[:6]) for row in rows) + "\n")
    for argv in (["accuracy", "--calibration", str(cal), "--camera", str(other)],
                 ["predict", str(cal), str(poses), "--camera", str(other), "--out",
                  str(calibrated / "p.csv")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "is not the camera this calibration estimated (its fx is" in err, err
    assert not (calibrated / "p.csv").exists()
