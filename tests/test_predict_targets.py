"""``ta40-calib predict`` for calibrations with reflectors or camera targets: each one's
position in the instrument frame (for a camera, its optical frame), with its uncertainty,
equal to a hand computation from calibrated.urdf and report.json, and at the accuracy the
calibration reached."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.calibrated_model import CalibratedModel
from identification.cli import main
from identification.kinematic_errors import ErrorModel
from ta40_pin import load_ta40

from .test_instruments import CAMERA_INFO, TARGETS_MM
from .test_instruments import OFFSETS_MM as REFLECTORS_MM
from .test_validate_instruments import _calibrate, _calibrated_tool


@pytest.fixture(scope="module")
def em():
    return ErrorModel(load_ta40())


def _predict(tmp_path, cal, q_rad):
    """predict's (header, rows) for joints ``q_rad`` (rad)."""
    joints = tmp_path / "joints.csv"
    joints.write_text(",".join(f"q{i + 1}" for i in range(q_rad.shape[1])) + "\n"
                      + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in q_rad))
    assert main(["predict", str(cal), str(joints), "--out", str(tmp_path / "predicted.csv")]) == 0
    text = (tmp_path / "predicted.csv").read_text()
    lines = [line for line in text.splitlines() if not line.startswith("#")]
    return lines[0].split(","), np.array([[float(v) for v in line.split(",")] for line in lines[1:]])


def _offsets(cal, prefix, count):
    report = json.loads((cal / "report.json").read_text())
    return np.array([[report["instrument_estimates"][f"{prefix}{j}.offset_{a}"]["value"] for a in "xyz"]
                     for j in range(1, count + 1)])


def test_predict_gives_each_reflector_with_its_uncertainty(em, tmp_path):
    from identification.simulation import simulate_reflectors

    ex = simulate_reflectors(em, REFLECTORS_MM, 80, 200, noise=0.05, seed=2)
    cal = _calibrate(tmp_path, ex.calibration)
    header, table = _predict(tmp_path, cal, ex.heldout.q_rad)
    k = len(REFLECTORS_MM)
    assert header[:6] == [f"q{i}" for i in range(1, 7)]
    assert header[6:] == [name for j in range(1, k + 1) for name in (f"x{j}", f"y{j}", f"z{j}", f"std{j}_mm")]
    predicted = table[:, 6:].reshape(len(table), k, 4)
    # by hand: Pinocchio on calibrated.urdf (rooted at the tracker) and the offsets of report.json
    rotation, position = _calibrated_tool(cal, ex.heldout.q_rad)
    by_hand = position[:, None, :] + np.einsum("nij,kj->nki", rotation, _offsets(cal, "reflector", k))
    np.testing.assert_allclose(predicted[..., :3], by_hand, atol=1e-6)
    # against the true reflectors: at the accuracy of the calibration, and the std says how much
    truth = ex.heldout_true.reshape(len(table), k, 3)
    error = np.linalg.norm(predicted[..., :3] - truth, axis=2)
    seen = np.isfinite(error)
    assert np.sqrt(np.mean(error[seen] ** 2)) < 0.05
    ratio = np.sqrt(np.mean(error[seen] ** 2) / np.mean(predicted[..., 3][seen] ** 2))
    print(f"reflectors: held-out {np.sqrt(np.mean(error[seen] ** 2)):.4f} mm, error / std {ratio:.3f}")
    # the std is each point's 1-sigma distance: that it is the RMS error, over seeds, is the test below


def _reflector_squares(em, tmp_path, seed: int) -> tuple[float, float]:
    """(sum of squared errors of predict's reflectors against the truth, sum of their std^2), mm^2,
    of a calibration from 80 poses at 0.05 mm, 200 held out."""
    from identification.simulation import simulate_reflectors

    tmp_path.mkdir()
    ex = simulate_reflectors(em, REFLECTORS_MM, 80, 200, noise=0.05, seed=seed)
    cal = _calibrate(tmp_path, ex.calibration)
    _, table = _predict(tmp_path, cal, ex.heldout.q_rad)
    predicted = table[:, 6:].reshape(len(table), len(REFLECTORS_MM), 4)
    error = np.linalg.norm(predicted[..., :3] - ex.heldout_true.reshape(predicted[..., :3].shape), axis=2)
    seen = np.isfinite(error)
    return float(np.sum(error[seen] ** 2)), float(np.sum(predicted[..., 3][seen] ** 2))


@pytest.mark.slow
def test_predicts_reflector_std_is_the_rms_error_against_the_truth_over_seeds(em, tmp_path):
    """Pooled over seeds 2-5, sum |error|^2 / sum std^2 of the predicted reflectors is 1 within
    the central 99.9% band of chi2_nu / nu for nu = 60: the errors at every held-out pose share one
    estimation error a seed, so a seed's squared error is a weighted chi-square of a few dozen
    dof (the spread of the ratio over seeds 2-11, sd 0.27, gives nu = 27 a seed); 15 a seed is
    assumed, which widens the band, to 0.71-1.31 on the RMS ratio: chance rate at most 0.1%.
    Measured: 0.84 (RMS ratio 0.92)."""
    from scipy import stats

    squares = np.array([_reflector_squares(em, tmp_path / f"seed{seed}", seed) for seed in range(2, 6)])
    ratio = squares[:, 0].sum() / squares[:, 1].sum()
    low, high = stats.chi2.ppf([0.0005, 0.9995], 60) / 60
    print(f"reflectors, seeds 2-5: error^2 / std^2 = {ratio:.3f}, 99.9% band {low:.3f} .. {high:.3f}")
    assert low < ratio < high, squares


def test_predict_gives_a_cameras_targets_in_its_optical_frame(em, tmp_path):
    """Projected by OpenCV, the predicted targets land on the held-out pixels to the accuracy
    of the calibration; the same positions as the model in memory."""
    import cv2

    from identification.instruments import read_camera_info
    from identification.simulation import simulate_camera

    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    intrinsics = read_camera_info(tmp_path / "camera.yaml")
    ex = simulate_camera(em, TARGETS_MM, intrinsics, 80, 100, pixel_noise_px=0.5, seed=3)
    cal = _calibrate(tmp_path, ex.calibration, "--camera", tmp_path / "camera.yaml")
    header, table = _predict(tmp_path, cal, ex.heldout.q_rad)
    k = len(TARGETS_MM)
    predicted = table[:, 6:].reshape(len(table), k, 4)
    pixels = cv2.projectPoints(predicted[..., :3].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                               intrinsics.matrix, intrinsics.distortion)[0].reshape(len(table), k, 2)
    miss = np.linalg.norm(pixels - ex.heldout_true.reshape(len(table), k, 2), axis=2)
    seen = np.isfinite(miss)
    print(f"camera: projected targets miss the true pixels by {np.sqrt(np.mean(miss[seen] ** 2)):.3f} px")
    assert np.sqrt(np.mean(miss[seen] ** 2)) < 0.5  # below one reading's noise (0.71 px)
    assert np.all(predicted[..., 2] > 1000.0)  # z forward: metres in front of the camera
    model = CalibratedModel.load(cal)
    assert model.target_names == ("target1", "target2")
    np.testing.assert_allclose(model.target_positions_mm(ex.heldout.q_rad), predicted[..., :3], atol=1e-9)


def test_a_point_calibration_predicts_its_tool_point_and_has_no_targets(em, tmp_path):
    from identification.simulation import simulate

    ex = simulate(em, n_poses=60, n_heldout=20, seed=1)
    cal = _calibrate(tmp_path, ex.calibration)
    header, _ = _predict(tmp_path, cal, ex.heldout.q_rad)
    assert header[6:] == ["x", "y", "z", "std_mm"]
    model = CalibratedModel.load(cal)
    assert model.target_names == () and json.loads((cal / "model.json").read_text())["targets"] is None
    with pytest.raises(Exception, match="no reflectors or camera targets"):
        model.target_positions_mm(ex.heldout.q_rad)


def test_predict_and_accuracy_with_a_camera_project_the_poses_once(em, tmp_path, monkeypatch, capsys):
    """predict --camera --interval writes each target's pixel, std, bound and whether the camera
    sees it, and accuracy --camera its figures over the workspace, from one computation of the
    pixels and their Jacobian at the poses (it was one per column: 4 for predict, 2 for accuracy)."""
    from identification.instruments import CameraMeasurement, read_camera_info
    from identification.simulation import simulate_camera

    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    ex = simulate_camera(em, TARGETS_MM, read_camera_info(tmp_path / "camera.yaml"), 40, 5, seed=3)
    cal = _calibrate(tmp_path, ex.calibration, "--camera", tmp_path / "camera.yaml")
    joints = tmp_path / "joints.csv"
    joints.write_text("q1,q2,q3,q4,q5,q6\n" + "".join(",".join(map(repr, row)) + "\n"
                                                      for row in ex.heldout.q_rad.tolist()))
    calls = []
    linearize = CameraMeasurement._linearize

    def counted(self, *args, **kwargs):
        calls.append(len(args[3]))  # the poses
        return linearize(self, *args, **kwargs)

    monkeypatch.setattr(CameraMeasurement, "_linearize", counted)
    camera = ["--camera", str(tmp_path / "camera.yaml")]
    assert main(["predict", str(cal), str(joints), "--out", str(tmp_path / "p.csv"), "--interval", "0.95",
                 *camera]) == 0
    assert calls == [5]
    calls.clear()
    capsys.readouterr()
    assert main(["accuracy", "--calibration", str(cal), "--json", *camera]) == 0
    assert json.loads(capsys.readouterr().out)["unit"] == "px"
    assert len(calls) == 1, calls
