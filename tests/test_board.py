"""A board of known geometry on the TA-40's flange, a camera fixed in the cell (eye-to-hand):
``calibrate pixels.csv --camera cam.yaml --target target.json`` estimates the arm with the board's
pose on the flange (6 instrument parameters), started from the robot-world/hand-eye solution.

The truth: a simulated TA-40 with random errors (1 mm, 0.2 deg per error, frame n's included:
the board pose absorbs them), a 7x5 ChArUco board of 30 mm squares (24 corners) 80 mm out on
the flange, a camera 1.2 m away (800 x 500 px, f = 1000 px, distorting). The fast tests project
the corners directly with 0.1 px noise; one test renders the images and detects them.

Measured (seed 0, 60 poses): fit 0.10 px RMS per coordinate; board pose error within its stated
std (below 3 sigma on every parameter); held-out board corners, against the true arm's, within
3 times their stated std (0.20 mm against 0.075 mm: a draw in the tail, mostly along the line of
sight); over 24 arms the stated figure holds (mean (RMS / stated)^2 0.98, normalised error 1.05).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml

from identification.data import MeasurementSet, read_measurements, write_measurements
from identification.estimation import Registration
from identification.instruments import BoardMeasurement, measurement_for
from identification.instruments.board import board_offsets
from identification.instruments.camera import CameraIntrinsics, in_view
from identification.kinematic_errors import ErrorModel
from ta40_pin import load_ta40
from ta40_pin.errors import ParameterError

SPEC = "charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100"
CAMERA = CameraIntrinsics(np.array([[1000.0, 0.0, 400.0], [0.0, 1000.0, 250.0], [0.0, 0.0, 1.0]]),
                          np.array([-0.12, 0.05, 0.0008, -0.0004, 0.0]), 800, 500)
CENTRE_MM = np.array([105.0, 75.0, 0.0])  # the board's centre in its frame
NOISE_PX = 0.1


@pytest.fixture(scope="module")
def em() -> ErrorModel:
    return ErrorModel(load_ta40())


@pytest.fixture(scope="module")
def points_mm() -> np.ndarray:
    from identification.images import parse_target_spec

    return np.asarray(parse_target_spec(SPEC).points_mm(), float)


class Truth:
    """The simulated cell: the arm's errors, the camera (camera <- base), the board on the tool."""

    def __init__(self, em: ErrorModel, points_mm: np.ndarray, seed: int = 0):
        import pinocchio as pin

        from identification.simulation import look_at, random_errors

        rng = np.random.default_rng(seed)
        self.x = random_errors(em, rng, 1.0, 0.2)
        self.q0 = np.array([0.3, -0.6, 0.9, 0.2, 0.5, 0.1])
        flange0 = em.placements(self.x, self.q0[None])[0]
        direction = np.array([0.6, 0.6, 0.52]) / np.linalg.norm([0.6, 0.6, 0.52])
        self.camera = look_at(flange0[:3, 3] + 1200.0 * direction, flange0[:3, 3])
        rotation_tb = flange0[:3, :3].T @ self.camera.rotation.T  # the board faces the camera at q0
        self.board_in_tool = Registration(rotation_tb, -rotation_tb @ CENTRE_MM + np.array([0.0, 0.0, 80.0]))
        self.pose = np.r_[self.board_in_tool.translation_mm, pin.log3(rotation_tb)]
        self.points_mm = points_mm
        self.rng = rng

    def configurations(self, n: int) -> np.ndarray:
        return self.q0 + self.rng.uniform(-0.25, 0.25, (n, 6))

    def corners_in_camera_mm(self, em: ErrorModel, q_rad: np.ndarray) -> np.ndarray:
        model = BoardMeasurement(CAMERA, self.points_mm)
        return model.target_positions_mm(em, self.x, self.pose, self.camera, q_rad)

    def pixels(self, em: ErrorModel, q_rad: np.ndarray, noise_px: float = NOISE_PX) -> np.ndarray:
        """(N, 2K) the corners' pixels with noise, NaN where the camera does not see them."""
        model = BoardMeasurement(CAMERA, self.points_mm)
        pixels = model._linearize(em, self.x, self.pose, q_rad, self.camera)[0].reshape(len(q_rad), -1, 2)
        seen = in_view(self.corners_in_camera_mm(em, q_rad), pixels, CAMERA)
        noisy = pixels + self.rng.normal(0.0, noise_px, pixels.shape)
        noisy[~seen] = np.nan
        return noisy.reshape(len(q_rad), -1)


def camera_file(data_q: np.ndarray, pixels: np.ndarray, source: str) -> MeasurementSet:
    return MeasurementSet(data_q, pixels, source, kind="camera")


def write_camera_info(path, camera: CameraIntrinsics) -> None:
    path.write_text(yaml.safe_dump({"image_width": camera.width, "image_height": camera.height,
                                    "camera_matrix": {"data": camera.matrix.ravel().tolist()},
                                    "distortion_model": "plumb_bob",
                                    "distortion_coefficients": {"data": camera.distortion.tolist()}}))


def write_target(path, points_mm: np.ndarray, width: int = CAMERA.width, height: int = CAMERA.height) -> None:
    points = [{"id": k, "xyz_mm": p.tolist()} for k, p in enumerate(points_mm)]
    path.write_text(json.dumps({"target": SPEC, "image_size": {"width": width, "height": height},
                                "points": points}))


def write_cell(truth, em: ErrorModel, out) -> np.ndarray:
    """60 calibration poses and 40 held-out ones of ``truth`` in ``out``, written as detect writes
    them (pixels.csv, heldout.csv, cam.yaml, target.json); returns the held-out joints."""
    q, heldout_q = truth.configurations(60), truth.configurations(40)
    write_measurements(out / "pixels.csv", camera_file(q, truth.pixels(em, q), "pixels"))
    write_measurements(out / "heldout.csv", camera_file(heldout_q, truth.pixels(em, heldout_q), "heldout"))
    write_camera_info(out / "cam.yaml", CAMERA)
    write_target(out / "target.json", truth.points_mm)
    return heldout_q


def assert_central_differences(pixels_of, value: np.ndarray, jacobian: np.ndarray,
                               atol: float = 1e-5) -> None:
    """``jacobian`` (N, rows, len(value)) is the central difference (step 1e-6) of ``pixels_of`` at
    ``value``, column by column."""
    step = 1e-6
    for i in range(len(value)):
        dv = np.zeros(len(value))
        dv[i] = step
        difference = (pixels_of(value + dv) - pixels_of(value - dv)) / (2 * step)
        np.testing.assert_allclose(jacobian[:, :, i], difference, rtol=1e-5, atol=atol)


@pytest.fixture(scope="module")
def cell(em, points_mm, tmp_path_factory):
    """The truth, 60 calibration poses and 40 held-out ones, written as detect writes them."""
    truth = Truth(em, points_mm)
    out = tmp_path_factory.mktemp("board")
    return truth, out, write_cell(truth, em, out)


def test_the_board_jacobian_is_the_finite_difference_of_its_pixels(em, points_mm, cell):
    truth = cell[0]
    model = BoardMeasurement(CAMERA, points_mm)
    q = truth.configurations(3)
    _, _, inst = model._linearize(em, truth.x, truth.pose, q, truth.camera)
    assert_central_differences(lambda pose: model._linearize(em, truth.x, pose, q, truth.camera)[0],
                               truth.pose, inst)
    offsets, jac = board_offsets(points_mm, truth.pose)
    np.testing.assert_allclose(offsets, truth.board_in_tool.apply(points_mm), atol=1e-9)
    assert jac.shape == (3 * len(points_mm), 6)


def test_the_board_pose_absorbs_frame_n_and_the_scale_is_measured(em, points_mm):
    model = BoardMeasurement(CAMERA, points_mm)
    eliminated = [e.parameter for e in model.structural_eliminations(em, 1.0)]
    assert eliminated == [f"frame{em.n_joints}.{e}" for e in ("trans_x", "trans_y", "trans_z",
                                                             "rot_x", "rot_y", "rot_z")]
    assert model.instrument_layout.names == ("board.trans_x", "board.trans_y", "board.trans_z",
                                             "board.rot_x", "board.rot_y", "board.rot_z")


@pytest.fixture(scope="module")
def exact_pose(em, points_mm, cell):
    """The true board pose in the identified parameters: fitted to noise-free pixels (frame n's
    true errors are in it, as reflector offsets take them)."""
    from identification.estimation import fit_data

    truth, out, _ = cell
    data = read_measurements(out / "pixels.csv", 6)
    exact = camera_file(data.q_rad, truth.pixels(em, data.q_rad, noise_px=0.0), "noise-free")
    result, _ = fit_data(em, exact, BoardMeasurement(CAMERA, points_mm, NOISE_PX))
    assert result.converged and np.sqrt(np.mean(result.residuals[np.isfinite(exact.readings)] ** 2)) < 1e-6
    return result.instrument


def test_the_hand_eye_start_is_near_the_truth_and_the_fit_reaches_the_pixel_noise(em, points_mm, cell,
                                                                                  exact_pose):
    from identification.estimation import fit_data

    truth, out, _ = cell
    data = read_measurements(out / "pixels.csv", 6)
    model = measurement_for(em, data, "board", intrinsics=CAMERA, points_mm=points_mm,
                            pixel_noise_px=NOISE_PX)
    start = model.initial_instrument(em, data, model.register(em, data))
    assert np.abs(start[:3] - exact_pose[:3]).max() < 20.0  # mm: the nominal arm's hand-eye
    result, _ = fit_data(em, data, model)
    assert result.converged and 0.7 < result.noise_scale < 1.3  # the fit reaches the 0.1 px noise
    error = result.instrument - exact_pose
    std = np.array(list(result.instrument_estimates.values()))[:, 1]
    assert np.all(np.abs(error) < 3 * std), (error, std)


@pytest.fixture(scope="module")
def calibrated(cell, tmp_path_factory):
    from identification.cli import main

    _, out, _ = cell
    calibration = tmp_path_factory.mktemp("calibrated") / "cal"
    code = main(["calibrate", str(out / "pixels.csv"), "--camera", str(out / "cam.yaml"), "--target",
                 str(out / "target.json"), "--pixel-noise-px", str(NOISE_PX), "--model", "geometric",
                 "--out", str(calibration)])
    assert code == 0
    return calibration


def test_calibrate_with_a_target_records_the_board_pose_with_its_std(calibrated, exact_pose):
    report = json.loads((calibrated / "report.json").read_text())
    assert report["measurement"]["kind"] == "board"
    board = report["instrument_estimates"]
    names = ["board.trans_x", "board.trans_y", "board.trans_z", "board.rot_x", "board.rot_y", "board.rot_z"]
    assert list(board) == names
    error = np.array([board[n]["value"] for n in names]) - exact_pose
    std = np.array([board[n]["std"] for n in names])
    assert np.all(np.abs(error) < 3 * std), (error, std)
    assert report["sigma_unit"] == "px" and report["sigma"] < 1.3 * NOISE_PX


def test_held_out_board_corners_are_within_the_stated_accuracy_of_the_true_arm(em, cell, calibrated):
    from identification.calibrated_model import record_model
    from identification.record import CalibrationRecord

    truth, _, heldout_q = cell
    model = record_model(CalibrationRecord.read(calibrated))
    predicted = model.target_positions_mm(heldout_q)
    error = np.linalg.norm(predicted - truth.corners_in_camera_mm(em, heldout_q), axis=2)
    std = model.target_std_mm(heldout_q)
    rms, stated = float(np.sqrt(np.mean(error ** 2))), float(np.sqrt(np.mean(std ** 2)))
    # the error is mostly along the camera's line of sight (the weak depth axis: 78% of the stated
    # variance), nearly one direction, so one draw's (rms / stated)^2 spreads like chi^2 with 1.6
    # degrees of freedom: this draw's 0.20 / 0.075 mm (7.1) is one in 300; over many draws the
    # stated figure holds (test_the_stated_accuracy_of_a_board_holds_over_many_arms)
    assert rms < 3.0 * stated and rms < 0.5, (rms, stated)  # mm


def heldout_check(em: ErrorModel, points_mm: np.ndarray, seed: int) -> tuple[float, float]:
    """One arm (``Truth(seed)``), 60 calibration and 40 held-out poses at 0.1 px: the held-out
    board corners' (RMS error / stated RMS)^2 against the true arm's, and their normalised
    estimation error squared per degree of freedom, e^T (J C J^T)^+ e / r: the corner errors e
    whitened by their stated covariance, r = the identified parameters + the board's pose."""
    from identification.calibrated_model import CalibratedModel
    from identification.estimation import fit_data

    truth = Truth(em, points_mm, seed=seed)
    q, heldout_q = truth.configurations(60), truth.configurations(40)
    result, _ = fit_data(em, camera_file(q, truth.pixels(em, q), "pixels"),
                         BoardMeasurement(CAMERA, points_mm, NOISE_PX))
    model = CalibratedModel.from_result(result)
    error = (model.target_positions_mm(heldout_q) - truth.corners_in_camera_mm(em, heldout_q)).ravel()
    ratio = float(error @ error / np.sum(model.target_std_mm(heldout_q) ** 2))
    _, arm, inst = model._target_jacobians(heldout_q, None)
    jac = np.concatenate([arm, inst], axis=2).reshape(len(error), -1)
    values, vectors = np.linalg.eigh(model.determined_target_covariance())
    u, s, _ = np.linalg.svd(jac @ (vectors * np.sqrt(np.clip(values, 0.0, None))), full_matrices=False)
    r = len(model.identified) + 6
    whitened = (u[:, :r].T @ error) / s[:r]
    return ratio, float(whitened @ whitened / r)


def test_the_stated_accuracy_of_a_board_holds_over_many_arms(em, points_mm):
    """24 arms (seeds 1-24; new errors, camera noise and poses each): held-out board corners
    against the true arm's. Both statistics are 1 on average when the stated covariance is
    right. The mean (RMS / stated)^2 is in [0.5, 1.7] (by the chi^2 mixture of each arm's
    stated covariance, 75-82% of it along the line of sight, a right one falls outside with
    probability 0.7%); measured 0.98. The normalised error squared per degree of freedom (30 per
    arm, 720 in all) is in [0.85, 1.17] (chi^2 with 720 degrees of freedom: outside with
    probability 0.25%); measured 1.05.
    Measured on more draws: 150 noise draws of seed 0's arm, mean (RMS / stated)^2 1.05 +- 0.08
    and normalised error 1.03 +- 0.03 (100 draws); 100 arms, 1.13 +- 0.12."""
    checks = np.array([heldout_check(em, points_mm, seed) for seed in range(1, 25)])
    ratio, nees = checks.mean(axis=0)
    assert 0.5 < ratio < 1.7, checks[:, 0]
    assert 0.85 < nees < 1.17, checks[:, 1]


def test_validate_accuracy_report_and_predict_work_on_a_board_calibration(em, cell, calibrated, tmp_path,
                                                                          capsys):
    from identification.cli import main

    truth, out, heldout_q = cell
    camera = str(out / "cam.yaml")
    assert main(["validate", str(calibrated), str(out / "heldout.csv"), "--camera", camera]) == 0
    line = capsys.readouterr().out  # measured: after RMS 0.141 px, the noise (0.1 px per coordinate) x sqrt 2
    after = float(re.search(r"after .*RMS ([0-9.]+) px", line).group(1))
    assert "board point pixels" in line and after < 1.3 * np.sqrt(2) * NOISE_PX, line
    # the offsets' covariance has rank 6 (the board pose): accuracy draws from it all the same
    assert main(["accuracy", "--calibration", str(calibrated), "--camera", camera]) == 0
    printed = capsys.readouterr().out  # the unknowns: not "96 identified parameters and offsets"
    assert "expected held-out measured reprojection error" in printed
    assert "24 identified arm parameters and the board's pose on the tool (6 parameters; its 24" in printed
    assert main(["accuracy", "--calibration", str(calibrated), "--camera", camera, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["n_parameters"], summary["n_arm_parameters"]) == (30, 24)
    assert summary["instrument_parameters"][0] == "board.trans_x"
    assert main(["report", str(calibrated)]) == 0
    assert "board.trans_x" in (calibrated / "report" / "report.html").read_text()
    np.savetxt(tmp_path / "q.csv", heldout_q[:5], delimiter=",", header="q1,q2,q3,q4,q5,q6", comments="")
    assert main(["predict", str(calibrated), str(tmp_path / "q.csv"), "--camera", str(out / "cam.yaml"),
                 "--out", str(tmp_path / "pixels.csv")]) == 0
    predicted = np.genfromtxt(tmp_path / "pixels.csv", delimiter=",", names=True, skip_header=1)
    assert "u24" in predicted.dtype.names and "std24_px" in predicted.dtype.names
    pixels = np.array([[predicted[f"{c}{k + 1}"] for c in "uv"] for k in range(24)]).transpose(2, 0, 1)
    std = np.stack([predicted[f"std{k + 1}_px"] for k in range(24)], axis=1)
    true = truth.pixels(em, heldout_q[:5], noise_px=0.0).reshape(5, 24, 2)
    error = np.linalg.norm(pixels - true, axis=2)
    assert np.sqrt(np.nanmean(error ** 2)) < 3.0 * np.sqrt(np.nanmean(std ** 2))


def test_a_camera_info_of_another_image_size_is_refused_naming_both(cell, tmp_path, capsys):
    from identification.cli import main

    _, out, _ = cell
    other = CameraIntrinsics(CAMERA.matrix, CAMERA.distortion, 1920, 1200)
    write_camera_info(tmp_path / "other.yaml", other)
    assert main(["calibrate", str(out / "pixels.csv"), "--camera", str(tmp_path / "other.yaml"), "--target",
                 str(out / "target.json"), "--out", str(tmp_path / "cal")]) == 2
    error = capsys.readouterr().err
    assert re.search(r"other.yaml is of 1920 x 1200 px .*target.json was detected in 800 x 500 px",
                     error), error
    assert not (tmp_path / "cal").exists()


def test_a_pixel_file_with_another_number_of_points_than_the_target_is_refused(cell, points_mm, tmp_path,
                                                                               capsys):
    from identification.cli import main

    _, out, _ = cell
    write_target(tmp_path / "target.json", points_mm[:20])
    assert main(["calibrate", str(out / "pixels.csv"), "--camera", str(out / "cam.yaml"), "--target",
                 str(tmp_path / "target.json"), "--out", str(tmp_path / "cal")]) == 2
    assert "48 pixel columns are 24 points, but the target has 20" in capsys.readouterr().err


def test_a_target_of_points_on_one_line_is_refused(points_mm):
    with pytest.raises(ParameterError, match="not on one line"):
        BoardMeasurement(CAMERA, points_mm[:5])


def test_views_that_turn_only_joint_6_are_refused_and_the_normal_set_is_not(em, points_mm, cell):
    """Hand-eye needs relative rotations about two axes (Tsai & Lenz): a twin of the cell whose 30
    poses turn only joint 6 spreads its tool's rotation axes by 0 deg and is refused, naming the views
    and the spread; the calibration set spreads them by about 18 deg (the threshold is 1 deg)."""
    from identification.images.handeye import MIN_SPREAD_DEG, rotation_spread_deg
    from ta40_pin.errors import CalibrationError

    truth, out, _ = cell
    q = np.repeat(truth.q0[None], 30, axis=0)
    q[:, 5] += np.linspace(-0.25, 0.25, 30)
    twin = camera_file(q, truth.pixels(em, q), "joint 6 only")
    model = BoardMeasurement(CAMERA, points_mm, NOISE_PX)
    with pytest.raises(CalibrationError, match=r"the 30 views rotate about one axis only \(spread 0.0 deg.*"
                                               r"add views that turn the tool about another axis"):
        model.register(em, twin)
    data = read_measurements(out / "pixels.csv", 6)
    spread = rotation_spread_deg(em.placements(np.zeros(em.n_parameters), data.q_rad)[:, :3, :3])
    assert spread > 10 * MIN_SPREAD_DEG, spread


def test_rendered_images_of_the_board_calibrate_through_detect_and_the_target_file(em, points_mm, tmp_path,
                                                                                   capsys):
    """The chain from images: the truth's poses rendered (noise 2 grey levels), detected, calibrated
    with --target: the fit reaches the detector's noise (about 0.08 px per coordinate)."""
    from identification.images.render import poses_on_arm

    truth = Truth(em, points_mm, seed=1)
    q = truth.configurations(30)
    poses = poses_on_arm(em, truth.x, q, truth.camera, truth.board_in_tool)
    report = render_detect_and_calibrate(tmp_path, q, poses)
    summary = json.loads(capsys.readouterr().out)
    assert report["measurement"]["kind"] == "board" and report["sigma"] < 0.12, summary  # px


def render_detect_and_calibrate(tmp_path, q, poses, *options: str) -> dict:
    """The board rendered at ``poses`` (camera <- board, noise 2 grey levels), detected, and
    calibrated with ``--target`` and ``options`` (--json): report.json."""
    from identification.cli import main
    from identification.images import (
        RenderOptions,
        detect_images,
        parse_target_spec,
        render_target,
        write_image_set,
    )

    target = parse_target_spec(SPEC)
    rendered = [render_target(target, CAMERA, pose, RenderOptions(noise=2.0, seed=i))
                for i, pose in enumerate(poses)]
    write_image_set(tmp_path / "set", target, CAMERA, rendered, poses, q)
    detect_images(tmp_path / "set" / "images.csv", SPEC, tmp_path / "det", workers=1)
    write_camera_info(tmp_path / "cam.yaml", CAMERA)
    assert main(["calibrate", str(tmp_path / "det" / "pixels.csv"), "--camera", str(tmp_path / "cam.yaml"),
                 "--target", str(tmp_path / "det" / "target.json"), "--pixel-noise-px", "0.1", "--model",
                 "geometric", "--out", str(tmp_path / "cal"), "--json", *options]) == 0
    return json.loads((tmp_path / "cal" / "report.json").read_text())
