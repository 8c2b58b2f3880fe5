"""A calibrated camera on the TA-40's flange looking at a board fixed in the cell (eye-in-hand):
``calibrate pixels.csv --camera cam.yaml --target target.json --camera-on-tool`` estimates the arm
with the camera's pose on the flange (the hand-eye transform, 6 instrument parameters) and the
board's pose in the cell (the registration, refined by frame 0's errors), started from
``cv2.calibrateHandEye`` (Tsai) on the nominal arm.

The truth (:func:`identification.simulation.eye_in_hand_cell`): a simulated TA-40 with random
errors (1 mm, 0.2 deg per error) except those a camera on the tool cannot tell from its hand-eye
transform (frame n's six, and frame n-1's along and about the last axis: zero, so that the tool
point is determined); a camera 70 mm out on the flange (800 x 500 px, f = 1000 px, distorting),
a 7x5 ChArUco board of 30 mm squares (24 corners) 0.5 m in front of it at the first pose; poses
around it that see 12 corners or more; 0.1 px noise on the projected corners (one test renders
the images and detects them).

Measured (seed 0, 60 poses, 40 held out): the Tsai start 1.1, 0.5, 2.4 mm and 0.23 deg off the
exact hand-eye transform (1.56 px RMS per coordinate on the nominal arm; Park 1.50 px, Daniilidis
1.36 px); the joint fit 0.10 px, its hand-eye transform within 1 stated std (errors 0.02-0.09 mm
and 0.001-0.009 deg, std 0.02-0.12 mm and 0.001-0.011 deg); held-out pixels 0.099 px, against
1.89 px for the Tsai start and 1.12 px for the hand-eye transform and board pose refined on the
nominal arm (no arm errors); the tool point in the board's frame 0.15 mm RMS off the truth,
against 2.9 mm for the nominal arm with the Tsai start (4.9 mm refined on the nominal arm).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from identification.data import MeasurementSet, read_measurements
from identification.estimation import Registration, Start, fit_data
from identification.instruments import EyeInHandMeasurement, measurement_for
from identification.kinematic_errors import ErrorModel
from identification.redundancy import analytical_elimination, numerical_elimination
from ta40_pin.errors import ParameterError

from . import test_board as board
from .test_board import (
    CAMERA,
    NOISE_PX,
    assert_central_differences,
    render_detect_and_calibrate,
    write_cell,
)

em, points_mm = board.em, board.points_mm  # the board's fixtures: the TA-40, the board's corners

class Truth:
    """The simulated cell (:func:`identification.simulation.eye_in_hand_cell`) and its random stream."""

    def __init__(self, em: ErrorModel, points_mm: np.ndarray, seed: int = 0):
        from identification.simulation import eye_in_hand_cell

        self.em, self.rng, self.points_mm = em, np.random.default_rng(seed), points_mm
        self.cell = eye_in_hand_cell(em, CAMERA, points_mm, self.rng)
        self.model, self.x, self.hand_eye, self.board = (self.cell.model, self.cell.x, self.cell.hand_eye,
                                                         self.cell.board)

    def configurations(self, n: int) -> np.ndarray:
        """``n`` poses around q0 that see at least 12 corners."""
        return self.cell.configurations(self.em, n, self.rng)

    def pixels(self, em: ErrorModel, q_rad: np.ndarray, noise_px: float = NOISE_PX) -> np.ndarray:
        """(N, 2K) the corners' pixels with noise, NaN where the camera does not see them."""
        return self.cell.pixels(em, q_rad, noise_px, self.rng)

    def tool_points_mm(self, em: ErrorModel, q_rad: np.ndarray) -> np.ndarray:
        return self.cell.tool_points_mm(em, q_rad)


def camera_file(q: np.ndarray, pixels: np.ndarray, source: str) -> MeasurementSet:
    return MeasurementSet(q, pixels, source, kind="camera")


@pytest.fixture(scope="module")
def cell(em, points_mm, tmp_path_factory):
    """The truth, 60 calibration poses and 40 held-out ones, written as detect writes them."""
    truth = Truth(em, points_mm)
    out = tmp_path_factory.mktemp("eye_in_hand")
    return truth, out, write_cell(truth, em, out)


def test_the_jacobians_are_the_finite_differences_of_the_pixels(em, cell):
    """d pixels / d (every generalized error) and d pixels / d (hand-eye transform), central
    differences of the exact projection, at the truth's errors."""
    truth = cell[0]
    model, q = truth.model, truth.configurations(3)
    _, arm, inst = model._linearize(em, truth.x, truth.hand_eye, q, truth.board)
    assert_central_differences(lambda pose: model._linearize(em, truth.x, pose, q, truth.board)[0],
                               truth.hand_eye, inst)
    assert_central_differences(lambda x: model._linearize(em, x, truth.hand_eye, q, truth.board)[0],
                               truth.x, arm, atol=1e-4)


def test_the_hand_eye_transform_absorbs_frame_n_and_the_rules_agree_with_the_rank(em, points_mm):
    model = EyeInHandMeasurement(CAMERA, points_mm)
    six = [f"{kind}_{axis}" for kind in ("trans", "rot") for axis in "xyz"]
    assert [e.parameter for e in model.structural_eliminations(em, 1.0)] == [f"frame6.{e}" for e in six]
    assert model.instrument_layout.names == tuple(f"camera.{e}" for e in six)
    rules, numeric = analytical_elimination(em, model), numerical_elimination(em, model, n_poses=200)
    assert rules.count == numeric.count == 24


@pytest.mark.parametrize("kind", ["board", "eye_in_hand"])
def test_parameters_names_what_a_board_identifies(kind, capsys):
    """``parameters --measurement board|eye_in_hand``: the rules and the rank agree on 24 arm
    parameters, and the 6 instrument parameters are named."""
    from identification.cli import main

    assert main(["parameters", "--measurement", kind, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["count"] == out["numerical_rank"] == 24 and len(out["instrument_parameters"]) == 6


def test_an_unknown_hand_eye_method_is_refused_naming_the_known(points_mm):
    with pytest.raises(ParameterError, match="tsai, park, daniilidis"):
        EyeInHandMeasurement(CAMERA, points_mm, hand_eye_method="horaud")


def test_too_few_images_of_the_board_are_refused_with_the_count(em, cell):
    """The hand-eye start needs 3 images whose board pose is fixed (6 corners or more each)."""
    from ta40_pin.errors import CalibrationError

    truth, out, _ = cell
    data = read_measurements(out / "pixels.csv", 6).subset(slice(0, 2))
    with pytest.raises(CalibrationError, match=r"fixed in 2 image\(s\) .* need 3 or more"):
        truth.model.register(em, data)


def test_a_camera_turned_only_by_joint_6_is_refused_in_one_line(em, cell, tmp_path, capsys):
    """The eye-in-hand twin: 30 poses that turn only joint 6 (the tool's rotation axes spread by 0 deg)
    are refused by calibrate in one line, naming the views and the spread; the calibration set spreads
    them by about 12 deg (the threshold is 1 deg)."""
    from identification.cli import main
    from identification.data import write_measurements
    from identification.images.handeye import MIN_SPREAD_DEG, rotation_spread_deg

    truth, out, _ = cell
    q = np.repeat(truth.configurations(1), 30, axis=0)
    q[:, 5] += np.linspace(-0.3, 0.3, 30)
    write_measurements(tmp_path / "twin.csv", camera_file(q, truth.pixels(em, q), "joint 6 only"))
    assert main(["calibrate", str(tmp_path / "twin.csv"), "--camera", str(out / "cam.yaml"), "--target",
                 str(out / "target.json"), "--camera-on-tool", "--model", "geometric", "--out",
                 str(tmp_path / "cal")]) == 2
    error = capsys.readouterr().err
    refusal = r"the 30 views rotate about one axis only \(spread 0.0 deg.*add views that turn the tool about"
    assert re.search(refusal, error) and len(error.strip().splitlines()) == 1, error
    data = read_measurements(out / "pixels.csv", 6)
    spread = rotation_spread_deg(em.placements(np.zeros(em.n_parameters), data.q_rad)[:, :3, :3])
    assert spread > 10 * MIN_SPREAD_DEG, spread


def test_park_s_method_starts_as_asked(em, cell):
    truth, out, _ = cell
    data = read_measurements(out / "pixels.csv", 6)
    model = EyeInHandMeasurement(CAMERA, truth.points_mm, NOISE_PX, hand_eye_method="park")
    model.register(em, data)
    assert model.start["method"] == "park" and model.reference_settings()["hand_eye_method"] == "park"
    noise, reference = model.settings()
    again = EyeInHandMeasurement.from_settings(em, data, noise, reference, (CAMERA,))  # as validate does
    assert again.hand_eye_method == "park" and np.array_equal(again.points_mm, model.points_mm)


@pytest.fixture(scope="module")
def fits(em, cell):
    """The model of the calibration pixels, its joint fit, and the exact values: the fit of
    noise-free pixels from the same registration (the true errors in the identified parameters:
    frame 0's with the board's pose, the last axis' with the hand-eye transform)."""
    truth, out, _ = cell
    data = read_measurements(out / "pixels.csv", 6)
    model = measurement_for(em, data, "eye_in_hand", intrinsics=CAMERA, points_mm=truth.model.points_mm,
                            pixel_noise_px=NOISE_PX)
    registration = model.register(em, data)
    start = model.initial_instrument(em, data, registration)
    result, _ = fit_data(em, data, model)
    exact_data = camera_file(data.q_rad, truth.pixels(em, data.q_rad, noise_px=0.0), "noise-free")
    exact, _ = fit_data(em, exact_data, model, start=Start(registration, np.zeros(em.n_parameters), start))
    assert exact.converged and np.abs(exact.residuals).max() < 1e-6
    return model, start, result, exact


def test_the_hand_eye_start_is_near_the_truth_and_tsai_s_is_recorded(fits):
    model, start, _, exact = fits
    assert np.abs(start[:3] - exact.instrument[:3]).max() < 10.0  # mm: the nominal arm's hand-eye
    assert np.degrees(np.abs(start[3:] - exact.instrument[3:]).max()) < 2.0
    assert model.start["method"] == "tsai" and model.start["views"] == 60
    assert set(model.start["rms_px"]) == {"tsai", "park", "daniilidis"}
    assert all(rms < 5.0 for rms in model.start["rms_px"].values())  # px: the nominal arm's errors


def test_the_joint_fit_recovers_the_hand_eye_transform_and_the_board_pose_within_their_std(fits):
    _, _, result, exact = fits
    assert result.converged and 0.7 < result.noise_scale < 1.3  # the fit reaches the 0.1 px noise
    error = result.instrument - exact.instrument
    std = result.instrument_std
    assert np.all(np.abs(error) < 3 * std), (error, std)
    assert std[:3].max() < 0.5 and np.degrees(std[3:].max()) < 0.05  # mm, deg
    frame0 = [i for i, name in enumerate(result.identifiable.names) if name.startswith("frame0.")]
    indices = np.asarray(result.identifiable.indices)[frame0]
    board = result.x[indices] - exact.x[indices]
    assert np.all(np.abs(board) < 3 * result.std[frame0]), (board, result.std[frame0])


def test_held_out_pixels_and_tool_points_beat_the_hand_eye_transform_alone(em, cell, fits):
    """Against calibrateHandEye alone on the nominal arm (its start), and against the hand-eye
    transform and board pose refined on the nominal arm (no arm errors)."""
    truth, out, heldout_q = cell
    model, start, result, _ = fits
    data, heldout = read_measurements(out / "pixels.csv", 6), read_measurements(out / "heldout.csv", 6)
    seen = np.isfinite(heldout.readings)
    registration = model.register(em, data)
    zero = np.zeros(em.n_parameters)

    def held_out_px(x, instrument, reg) -> float:
        residual = model.linearize(em, x, instrument, reg, heldout).residual
        return float(np.sqrt(np.mean(residual[seen] ** 2)))

    kept = analytical_elimination(em, model)
    frame0 = kept.without([n for n in kept.names if not n.startswith("frame0.")], "nominal arm")
    nominal_fit, _ = fit_data(em, data, model, frame0)
    after = held_out_px(result.x, result.instrument, result.registration)
    tsai = held_out_px(zero, start, registration)
    refined = held_out_px(nominal_fit.x, nominal_fit.instrument, nominal_fit.registration)
    assert after < 1.3 * NOISE_PX and tsai > 5 * after and refined > 3 * after, (after, tsai, refined)
    truth_mm = truth.tool_points_mm(em, heldout_q)
    calibrated = np.linalg.norm(result.predict_mm(heldout_q) - truth_mm, axis=1)
    nominal = np.linalg.norm(registration.apply(em.positions_mm(zero, heldout_q)) - truth_mm, axis=1)
    rms_calibrated, rms_nominal = np.sqrt(np.mean(calibrated ** 2)), np.sqrt(np.mean(nominal ** 2))
    assert rms_calibrated < rms_nominal / 10 and rms_calibrated < 0.3, (rms_calibrated, rms_nominal)


@pytest.fixture(scope="module")
def calibrated(cell, tmp_path_factory):
    from identification.cli import main

    _, out, _ = cell
    calibration = tmp_path_factory.mktemp("calibrated") / "cal"
    code = main(["calibrate", str(out / "pixels.csv"), "--camera", str(out / "cam.yaml"), "--target",
                 str(out / "target.json"), "--camera-on-tool", "--pixel-noise-px", str(NOISE_PX), "--model",
                 "geometric", "--out", str(calibration)])
    assert code == 0
    return calibration


def test_calibrate_with_camera_on_tool_records_the_hand_eye_transform_and_its_start(calibrated, fits):
    _, _, _, exact = fits
    report = json.loads((calibrated / "report.json").read_text())
    assert report["measurement"]["kind"] == "eye_in_hand"
    reference = report["measurement"]["reference"]
    assert reference["hand_eye_method"] == "tsai" and reference["start"]["method"] == "tsai"
    assert set(reference["start"]["rms_px"]) == {"tsai", "park", "daniilidis"}
    camera = report["instrument_estimates"]
    names = [f"camera.{kind}_{axis}" for kind in ("trans", "rot") for axis in "xyz"]  # (t mm, r rad)
    assert list(camera) == names
    error = np.array([camera[n]["value"] for n in names]) - exact.instrument
    std = np.array([camera[n]["std"] for n in names])
    assert np.all(np.abs(error) < 3 * std), (error, std)
    assert report["sigma_unit"] == "px" and report["sigma"] < 1.3 * NOISE_PX


def test_validate_and_predict_work_on_a_camera_on_the_tool(em, cell, calibrated, tmp_path, capsys):
    """validate: held-out board pixels at the noise; predict: the tool point in the board's
    frame, within its stated std of the truth."""
    from identification.cli import main

    truth, out, heldout_q = cell
    camera = str(out / "cam.yaml")
    assert main(["validate", str(calibrated), str(out / "heldout.csv"), "--camera", camera]) == 0
    line = capsys.readouterr().out
    after = float(re.search(r"after .*RMS ([0-9.]+) px", line).group(1))
    before = float(re.search(r"before [^;]*RMS ([0-9.]+) px", line).group(1))
    assert "camera on the tool" in line and after < 1.3 * np.sqrt(2) * NOISE_PX < before, line
    np.savetxt(tmp_path / "q.csv", heldout_q[:10], delimiter=",", header="q1,q2,q3,q4,q5,q6", comments="")
    assert main(["predict", str(calibrated), str(tmp_path / "q.csv"), "--out", str(tmp_path / "p.csv")]) == 0
    predicted = np.genfromtxt(tmp_path / "p.csv", delimiter=",", names=True, skip_header=1)
    error = np.linalg.norm(np.column_stack([predicted[c] for c in "xyz"])
                           - truth.tool_points_mm(em, heldout_q[:10]), axis=1)
    assert np.sqrt(np.mean(error ** 2)) < 3.0 * np.sqrt(np.mean(predicted["std_mm"] ** 2)), error


def test_accuracy_and_predict_of_a_camera_on_the_tool_state_its_pixels(cell, calibrated, tmp_path, capsys):
    """model.json keeps the hand-eye transform's covariance with the arm's: accuracy --camera states
    the held-out reprojection error validate measures (ratio within 0.8-1.25: 40 views of 0.1 px
    noise, chance leaves it less than once in 10^6), predict --camera each board point's pixel
    within its stated bound of the held-out reading."""
    from identification.cli import main

    truth, out, heldout_q = cell
    camera = str(out / "cam.yaml")
    assert main(["accuracy", "--calibration", str(calibrated), "--camera", camera, "--json"]) == 0
    stated = json.loads(capsys.readouterr().out)
    assert "the hand-eye transform" in stated["source"], stated["source"]
    assert main(["validate", str(calibrated), str(out / "heldout.csv"), "--camera", camera]) == 0
    measured = float(re.search(r"after .*RMS ([0-9.]+) px", capsys.readouterr().out).group(1))
    assert 0.8 < measured / stated["heldout_measured_rms_px"] < 1.25, (measured, stated)
    np.savetxt(tmp_path / "q.csv", heldout_q, delimiter=",", header="q1,q2,q3,q4,q5,q6", comments="")
    assert main(["predict", str(calibrated), str(tmp_path / "q.csv"), "--camera", camera, "--interval",
                 "0.95", "--out", str(tmp_path / "u.csv")]) == 0
    assert "in the camera on the tool" in (tmp_path / "u.csv").read_text().splitlines()[0]
    predicted = np.genfromtxt(tmp_path / "u.csv", delimiter=",", names=True, skip_header=1)
    k = len(truth.points_mm)
    pixels = np.stack([np.column_stack([predicted[f"u{j}"], predicted[f"v{j}"]]) for j in range(1, k + 1)],
                      axis=1)
    bound = np.column_stack([predicted[f"bound{j}_px"] for j in range(1, k + 1)])
    readings = read_measurements(out / "heldout.csv", 6).readings.reshape(len(heldout_q), k, 2)
    seen = np.isfinite(readings).all(axis=2) & np.isfinite(bound)
    inside = np.linalg.norm(pixels - readings, axis=2)[seen] <= bound[seen]
    assert 0.90 < inside.mean() < 0.99, inside.mean()


def test_the_hand_eye_method_option_reaches_the_record_and_is_reloaded(em, cell, tmp_path, capsys):
    """calibrate --hand-eye-method daniilidis: the start is Daniilidis', report.json says so, and
    validate's instrument, rebuilt from the record, has the same method; the option without a camera
    on the tool is refused in one line; the parser's list of methods is the instrument's."""
    from identification.cli import main
    from identification.cli.args import HAND_EYE_METHODS as PARSER_METHODS
    from identification.instruments.eye_in_hand import HAND_EYE_METHODS
    from identification.record.calibration import read_calibration
    from identification.validation import _recorded_model

    assert PARSER_METHODS == HAND_EYE_METHODS
    _, out, _ = cell
    given = ["calibrate", str(out / "pixels.csv"), "--camera", str(out / "cam.yaml"), "--target",
             str(out / "target.json"), "--hand-eye-method", "daniilidis", "--pixel-noise-px", str(NOISE_PX),
             "--model", "geometric", "--out", str(tmp_path / "cal")]
    assert main(given) == 2
    refusal = "--hand-eye-method starts a camera on the tool: pass it with --camera-on-tool"
    assert refusal in capsys.readouterr().err
    assert main([*given, "--camera-on-tool"]) == 0
    reference = json.loads((tmp_path / "cal" / "report.json").read_text())["measurement"]["reference"]
    assert reference["hand_eye_method"] == "daniilidis" and reference["start"]["method"] == "daniilidis"
    data = read_measurements(out / "heldout.csv", 6)
    again = _recorded_model(read_calibration(tmp_path / "cal"), em, data, (CAMERA,))
    assert isinstance(again, EyeInHandMeasurement) and again.hand_eye_method == "daniilidis"


def test_camera_on_tool_without_a_target_is_refused(cell, tmp_path, capsys):
    from identification.cli import main

    _, out, _ = cell
    assert main(["calibrate", str(out / "pixels.csv"), "--camera", str(out / "cam.yaml"), "--camera-on-tool",
                 "--out", str(tmp_path / "cal")]) == 2
    assert "--camera-on-tool needs the board's points: pass --target" in capsys.readouterr().err
    assert not (tmp_path / "cal").exists()


def test_rendered_images_of_the_board_calibrate_a_camera_on_the_tool_through_detect(em, points_mm, tmp_path,
                                                                                    capsys):
    """The chain from images: the truth's poses rendered as the camera on the tool sees the board
    (noise 2 grey levels), detected, calibrated with --target --camera-on-tool: the fit reaches the
    detector's noise (measured 0.04 px per coordinate) and the hand-eye transform is the truth's
    within 0.5 mm and 0.05 deg (measured 0.12 mm, 0.011 deg; frame n-1's errors along and about
    the last axis are zero, so the hand-eye transform is the true one)."""
    from identification.images.render import poses_from_arm

    truth = Truth(em, points_mm, seed=1)
    q = truth.configurations(30)
    poses = poses_from_arm(em, truth.x, q, Registration(*_hand_eye_transform(truth.hand_eye)), truth.board)
    report = render_detect_and_calibrate(tmp_path, q, poses, "--camera-on-tool")
    summary = json.loads(capsys.readouterr().out)
    assert report["measurement"]["kind"] == "eye_in_hand" and report["sigma"] < 0.12, summary  # px
    camera = report["instrument_estimates"]
    estimate = np.array([camera[f"camera.{kind}_{axis}"]["value"] for kind in ("trans", "rot")
                         for axis in "xyz"])
    assert np.abs(estimate[:3] - truth.hand_eye[:3]).max() < 0.5  # mm
    assert np.degrees(np.abs(estimate[3:] - truth.hand_eye[3:]).max()) < 0.05


def _hand_eye_transform(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, translation mm) of a hand-eye pose (t mm, r rad)."""
    import pinocchio as pin

    return pin.exp3(pose[3:6]), pose[:3]


def test_a_camera_on_the_tool_is_no_tool_point_target(calibrated):
    """compensate and ISO 9283 need the tool point: the tool frame's errors are in the hand-eye."""
    from identification.compensation import require_tool_point
    from identification.record import CalibrationRecord
    from ta40_pin.errors import CalibrationError

    with pytest.raises(CalibrationError, match="camera is on the flange .* in the hand-eye transform"):
        require_tool_point(CalibrationRecord.read(calibrated))


def test_images_of_the_other_set_up_are_refused_naming_the_option(em, points_mm, cell, tmp_path, capsys):
    """A camera on the tool's pixels without --camera-on-tool, and a board on the tool's with it, were
    fitted on to 'frame5.trans_y at -956 mm' or a 232 px residual blaming the length unit or the robot;
    the hand-eye start misses them by tens of px (a right set-up by about 1), and says which option."""
    from identification.cli import main

    eye_in_hand = cell[1]
    on_tool = tmp_path / "board"
    on_tool.mkdir()
    write_cell(board.Truth(em, points_mm), em, on_tool)
    cases = ((eye_in_hand, [], "is the camera on the tool? pass --camera-on-tool"),
             (on_tool, ["--camera-on-tool"], "is the board on the tool? drop --camera-on-tool"))
    for out, flag, advice in cases:
        assert main(["calibrate", str(out / "pixels.csv"), "--camera", str(out / "cam.yaml"), "--target",
                     str(out / "target.json"), *flag, "--model", "geometric", "--out",
                     str(tmp_path / "cal")]) == 2
        error = capsys.readouterr().err.strip()
        assert "these images do not fit" in error and error.endswith(advice), error
        assert len(error.splitlines()) == 1 and not (tmp_path / "cal").exists()


def test_a_camera_on_the_tool_without_the_hand_eye_covariance_is_refused_naming_calibrate(cell, calibrated,
                                                                                          tmp_path, capsys):
    """A model.json written before it kept ``hand_eye``: accuracy --camera refuses in one line,
    naming re-running calibrate (its pixels' covariance is not in the file)."""
    import shutil

    from identification.cli import main

    _, out, _ = cell
    old = tmp_path / "old"
    shutil.copytree(calibrated, old)
    content = json.loads((old / "model.json").read_text())
    del content["hand_eye"]
    (old / "model.json").write_text(json.dumps(content, indent=1) + "\n")
    command = ["accuracy", "--calibration", str(old), "--camera", str(out / "cam.yaml"), "--accept-modified"]
    assert main(command) == 2
    error = capsys.readouterr().err
    assert "no hand-eye covariance" in error and "re-run ta40-calib calibrate" in error, error
