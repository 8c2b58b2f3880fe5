"""The accuracy a calibration states is the accuracy it has on held-out data: for every model
``auto`` can choose, on simulated twins (points and poses) and on the shared UR5; and for a
camera, in px, on camera twins (geometric and compliance, a rigid and a sagging arm).

Two statements are checked against held-out measurements the fit never saw:

* the expected held-out measured RMS (``accuracy --calibration``'s ``heldout_measured_rms_mm``,
  over the calibrated range) is within 0.8-1.25x of the RMS of |measured - predicted|;
* the 95% ``bound_mm`` of ``predict --interval 0.95`` holds 90-99% of the held-out points.

The held-out error is computed here from the measurements and the predicted positions
alone (for a camera: the measured pixels against cv2's projection of the calibrated targets);
the bound and the expectation come from the calibration.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json

import numpy as np
import pytest

from identification.accuracy import record_prediction
from identification.calibrated_model import CalibratedModel
from identification.cli import main
from identification.data import read_measurements
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.terms.nongeometric import MODELS
from identification.workflow import calibrate_measurements, load_robot

from .conftest import UR5_DATA

TWINS = {
    "geometric": {},
    "compliance": {"deflection_mm": 0.5},
    "harmonic1": {"harmonic_mrad": 0.1},  # its second harmonics are model error in the scatter
    "harmonic": {"harmonic_mrad": 0.2},
    "full": {"deflection_mm": 0.5, "harmonic_mrad": 0.2},
    "coupled": {"harmonic_mrad": 0.2},  # harmonics and couplings; the truth's couplings are zero
}
"""The true arm each model is calibrated on (identification.simulation.simulate)."""


def _heldout_rms(errors_mm: np.ndarray) -> float:
    return float(np.sqrt(np.mean(errors_mm**2)))


@functools.cache
def _twin(model_name: str, measurement: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(expected held-out measured RMS, held-out errors |m - p| (N,), 95% bounds (N,)), mm, of a
    TA-40 twin calibrated with ``model_name`` from 120 poses at 0.05 mm noise, 400 held out."""
    robot = load_robot()
    ex = simulate(ErrorModel(robot), 120, 400, noise_mm=0.05, seed=1, measurement=measurement,
                  **TWINS[model_name])
    record = CalibrationRecord.from_calibration(
        robot, calibrate_measurements(robot, ex.calibration, model=model_name, measurement=measurement))
    prediction, where = record_prediction(record)
    assert "calibrated range (model.json)" in where
    model = CalibratedModel.from_text(record.model_json, robot)
    errors = np.linalg.norm(model.positions_mm(ex.heldout.q_rad) - ex.heldout.positions_mm, axis=1)
    assert prediction.heldout_measured_rms_mm is not None
    return prediction.heldout_measured_rms_mm, errors, model.bound_mm(ex.heldout.q_rad, 0.95)


def test_the_twins_cover_every_model_auto_can_choose():
    assert set(TWINS) == set(MODELS)


@pytest.mark.parametrize("measurement", ["point", "pose"])
@pytest.mark.parametrize("model_name", MODELS)
def test_the_expected_heldout_measured_rms_is_what_a_twin_measures(model_name, measurement):
    expected, errors, _ = _twin(model_name, measurement)
    ratio = expected / _heldout_rms(errors)
    print(f"{model_name} {measurement}: expected {expected:.4f} mm, measured {_heldout_rms(errors):.4f} mm, "
          f"ratio {ratio:.3f}")
    assert 0.8 <= ratio <= 1.25


@pytest.mark.parametrize("measurement", ["point", "pose"])
@pytest.mark.parametrize("model_name", MODELS)
def test_the_95_percent_bound_holds_90_to_99_percent_of_a_twins_heldout_points(model_name, measurement):
    _, errors, bound = _twin(model_name, measurement)
    coverage = float(np.mean(errors <= bound))
    print(f"{model_name} {measurement}: 95% bound covers {coverage:.3f}")
    assert 0.90 <= coverage <= 0.99


def test_the_model_error_alone_would_be_too_optimistic_on_a_twin():
    """The parameters' uncertainty is below the measured held-out error: the scatter matters."""
    robot = load_robot()
    ex = simulate(ErrorModel(robot), 120, 400, noise_mm=0.05, seed=1)
    record = CalibrationRecord.from_calibration(robot, calibrate_measurements(robot, ex.calibration))
    prediction, _ = record_prediction(record)
    _, errors, _ = _twin("geometric", "point")
    assert prediction.rms_mm < 0.5 * _heldout_rms(errors)


HALVES = {"calib": "valid", "valid": "calib"}
"""The shared UR5's held-out halves: calibrated on one file, held out the other."""


@pytest.fixture(scope="module", params=sorted(HALVES))
def ur5(tmp_path_factory, request):
    """(calibration directory, held-out errors |m - p| (N,), bound_mm (N,), held-out file), mm:
    the shared UR5 calibrated on one half with the default model, the other half predicted by
    the command line."""
    out = tmp_path_factory.mktemp("ur5")
    assert main(["calibrate", str(UR5_DATA / f"{request.param}.csv"), "--urdf", str(UR5_DATA / "robot.urdf"),
                 "--out", str(out / "cal")]) == 0
    heldout = UR5_DATA / f"{HALVES[request.param]}.csv"
    valid = read_measurements(heldout, 6)
    joints = out / "valid_q.csv"
    np.savetxt(joints, valid.q_rad, delimiter=",", header="q1,q2,q3,q4,q5,q6", comments="", fmt="%.12g")
    assert main(["predict", str(out / "cal"), str(joints), "--out", str(out / "p.csv"),
                 "--interval", "0.95"]) == 0
    lines = [line for line in (out / "p.csv").read_text().splitlines() if not line.startswith("#")]
    assert lines[0].split(",")[-2:] == ["std_mm", "bound_mm"]
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return out / "cal", np.linalg.norm(table[:, 6:9] - valid.positions_mm, axis=1), table[:, 10], heldout


def test_on_the_shared_ur5_the_expected_measured_rms_is_what_validate_measures(ur5, capsys):
    cal, errors, _, heldout = ur5
    capsys.readouterr()
    assert main(["accuracy", "--calibration", str(cal), "--json"]) == 0
    stated = json.loads(capsys.readouterr().out)
    assert main(["validate", str(cal), str(heldout), "--json"]) == 0
    measured = json.loads(capsys.readouterr().out)["after"]["rms_mm"]
    assert measured == pytest.approx(_heldout_rms(errors), rel=1e-9)  # predict and validate agree
    ratio = stated["heldout_measured_rms_mm"] / measured
    print(f"UR5: model error {stated['model_error_rms_mm']:.4f} mm, expected measured "
          f"{stated['heldout_measured_rms_mm']:.4f} mm, validate {measured:.4f} mm, ratio {ratio:.3f}")
    assert 0.8 <= ratio <= 1.25
    assert stated["model_error_rms_mm"] < stated["heldout_measured_rms_mm"]


def test_on_the_shared_ur5_the_95_percent_bound_holds_90_to_99_percent_of_the_other_half(ur5):
    _, errors, bound, heldout = ur5
    coverage = float(np.mean(errors <= bound))
    print(f"UR5: 95% bound covers {coverage:.3f} of {heldout.name}")
    assert 0.90 <= coverage <= 0.99


def test_a_variance_added_to_the_position_covariance_reaches_std_and_bound():
    """A residual model's variance (say, a Gaussian process's) goes into one place,
    position_covariance_mm2: std_mm and bound_mm both read it."""
    from identification.radius import normal_radius_quantile

    robot = load_robot()
    ex = simulate(ErrorModel(robot), 60, 20, seed=5)
    model = CalibratedModel.from_result(calibrate_measurements(robot, ex.calibration).result, "geometric")
    extra_mm2 = np.diag([0.04, 0.01, 0.0])

    class WithResidualModel(CalibratedModel):
        def position_covariance_mm2(self, q_rad, payload_kg=None):
            return super().position_covariance_mm2(q_rad, payload_kg) + extra_mm2

    import dataclasses

    wider = WithResidualModel(**{f.name: getattr(model, f.name) for f in dataclasses.fields(model)})
    q = ex.heldout.q_rad
    np.testing.assert_allclose(wider.position_std_mm(q) ** 2, model.position_std_mm(q) ** 2 + 0.05, rtol=1e-9)
    scatter_mm2 = model.measured_scatter_mm**2 * np.eye(3)
    by_hand = normal_radius_quantile(model.position_covariance_mm2(q) + extra_mm2 + scatter_mm2, 0.9)
    np.testing.assert_allclose(wider.bound_mm(q, 0.9), by_hand, rtol=1e-9)
    assert np.all(wider.bound_mm(q, 0.9) > model.bound_mm(q, 0.9))


def test_each_reflectors_95_percent_bound_holds_90_to_99_percent_of_its_heldout_readings(tmp_path):
    """Three reflectors (tests.test_instruments.OFFSETS_MM), 0.05 mm noise, hidden in some
    poses: predict --interval 0.95 against the held-out readings seen."""
    from identification.data import write_measurements
    from identification.simulation import simulate_reflectors

    from .test_instruments import OFFSETS_MM

    ex = simulate_reflectors(ErrorModel(load_robot()), OFFSETS_MM, 80, 300, noise=0.05, seed=2)
    write_measurements(tmp_path / "cal.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "cal.csv"), "--out", str(tmp_path / "cal"),
                 "--model", "geometric"]) == 0
    joints = tmp_path / "q.csv"
    np.savetxt(joints, ex.heldout.q_rad, delimiter=",", header="q1,q2,q3,q4,q5,q6", comments="", fmt="%.12g")
    assert main(["predict", str(tmp_path / "cal"), str(joints), "--out", str(tmp_path / "p.csv"),
                 "--interval", "0.95"]) == 0
    lines = [line for line in (tmp_path / "p.csv").read_text().splitlines() if not line.startswith("#")]
    assert lines[0].split(",")[6:11] == ["x1", "y1", "z1", "std1_mm", "bound1_mm"]
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])[:, 6:].reshape(300, 3, 5)
    errors = np.linalg.norm(table[..., :3] - ex.heldout.readings.reshape(300, 3, 3), axis=2)
    seen = np.isfinite(errors)
    coverage = float(np.mean(errors[seen] <= table[..., 4][seen]))
    print(f"reflectors: 95% bound covers {coverage:.3f} of {seen.sum()} held-out readings")
    assert 0.90 <= coverage <= 0.99


IDEAL_CAMERA_INFO = """image_width: 1280
image_height: 960
camera_matrix: {rows: 3, cols: 3, data: [1200, 0, 640, 0, 1200, 480, 0, 0, 1]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}
"""
"""identification.instruments.CameraIntrinsics.ideal() as a camera_info file."""
CAMERA_TWINS = {
    "rigid-geometric": {"model": "geometric", "deflection_mm": 0.0},
    "sagging-geometric": {"model": "geometric", "deflection_mm": 1.5},  # the sag is model error: scatter
    "sagging-compliance": {"model": "compliance", "deflection_mm": 1.5},
    "last-axis-target": {"model": "geometric", "deflection_mm": 0.0, "targets": [[0.0, 0.0, 0.0]],
                         "camera_info": IDEAL_CAMERA_INFO},  # tests/test_no_false_refusals.py's twin
}
"""Camera twins (simulate_camera: 100 poses, 400 held out, 0.3 px): the true arm (rigid, or
bent under gravity by 1.5 mm RMS at the tool) and the model each is calibrated with; two
targets (tests.test_instruments.TARGETS_MM) seen through a distorting camera unless said."""


@pytest.fixture(scope="module")
def camera_root(tmp_path_factory):
    return tmp_path_factory.mktemp("camera_twins")


@functools.cache
def _camera_twin(root, name: str) -> tuple[dict, np.ndarray, np.ndarray]:
    """(accuracy --calibration --camera --json, held-out reading errors |m - p| (R,) px, their
    95% bound_px (R,)) of a camera twin calibrated and predicted by the command line. The
    errors are computed here: the measured pixels against the projection (cv2) of the
    calibrated targets' positions in the camera frame."""
    from identification.data import write_measurements
    from identification.instruments import read_camera_info
    from identification.instruments.camera import project
    from identification.simulation import simulate_camera

    from .test_instruments import CAMERA_INFO, TARGETS_MM

    twin = CAMERA_TWINS[name]
    directory = root / name
    directory.mkdir()
    camera = directory / "camera.yaml"
    camera.write_text(twin.get("camera_info", CAMERA_INFO))
    targets = twin.get("targets", TARGETS_MM)
    ex = simulate_camera(ErrorModel(load_robot()), targets, read_camera_info(camera), 100, 400,
                         pixel_noise_px=0.3, seed=0, deflection_mm=twin["deflection_mm"])
    write_measurements(directory / "cal.csv", ex.calibration)
    assert main(["calibrate", str(directory / "cal.csv"), "--out", str(directory / "cal"), "--camera",
                 str(camera), "--pixel-noise-px", "0.3", "--model", twin["model"]]) == 0
    joints = directory / "q.csv"
    np.savetxt(joints, ex.heldout.q_rad, delimiter=",", header="q1,q2,q3,q4,q5,q6", comments="", fmt="%.12g")
    assert main(["predict", str(directory / "cal"), str(joints), "--out", str(directory / "p.csv"),
                 "--camera", str(camera), "--interval", "0.95"]) == 0
    lines = [line for line in (directory / "p.csv").read_text().splitlines() if not line.startswith("#")]
    assert lines[0].split(",")[6:10] == ["u1", "v1", "std1_px", "bound1_px"]
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])[:, 6:]
    table = table.reshape(400, len(targets), 4)
    points = CalibratedModel.load(directory / "cal").target_positions_mm(ex.heldout.q_rad)
    pixels = project(points.reshape(-1, 3), read_camera_info(camera))[0].reshape(400, len(targets), 2)
    measured = ex.heldout.readings.reshape(400, len(targets), 2)
    seen = np.isfinite(measured).all(axis=2)
    np.testing.assert_allclose(table[..., :2][seen], pixels[seen], atol=1e-6)  # predict's pixels
    errors = np.linalg.norm(measured - pixels, axis=2)
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert main(["accuracy", "--calibration", str(directory / "cal"), "--camera", str(camera),
                     "--json"]) == 0
    return json.loads(out.getvalue()), errors[seen], table[..., 3][seen]


@pytest.mark.parametrize("name", sorted(CAMERA_TWINS))
def test_a_cameras_expected_heldout_px_rms_is_what_its_twin_measures(camera_root, name):
    stated, errors, _ = _camera_twin(camera_root, name)
    assert stated["unit"] == "px"
    measured = _heldout_rms(errors)
    ratio = stated["heldout_measured_rms_px"] / measured
    print(f"camera {name}: model error {stated['model_error_rms_px']:.4f} px, expected measured "
          f"{stated['heldout_measured_rms_px']:.4f} px, measured {measured:.4f} px over {len(errors)} "
          f"readings, ratio {ratio:.3f}")
    assert 0.8 <= ratio <= 1.25
    assert stated["model_error_rms_px"] < stated["heldout_measured_rms_px"]


@pytest.mark.parametrize("name", sorted(CAMERA_TWINS))
def test_a_cameras_95_percent_px_bound_holds_90_to_99_percent_of_its_heldout_readings(camera_root, name):
    _, errors, bound = _camera_twin(camera_root, name)
    coverage = float(np.mean(errors <= bound))
    print(f"camera {name}: 95% bound covers {coverage:.3f} of {len(errors)} held-out readings")
    assert 0.90 <= coverage <= 0.99


def test_a_cameras_pixel_covariance_is_the_spread_of_pixels_under_draws_of_its_parameters():
    """J C J^T (target_pixel_covariance_px2) against the sample covariance of the exact
    projection (cv2) of the targets (the tool placement's position plus its rotation times
    the offset, in the camera frame) of arms whose identified parameters and offsets are
    drawn from C: the Jacobian's columns are the covariance's (parameters, then offsets)."""
    from identification.instruments import CameraIntrinsics, CameraMeasurement
    from identification.instruments.camera import project
    from identification.simulation import simulate_camera

    from .test_instruments import TARGETS_MM

    robot, camera = load_robot(), CameraIntrinsics.ideal()
    ex = simulate_camera(ErrorModel(robot), TARGETS_MM, camera, 60, 5, pixel_noise_px=0.3, seed=4)
    fit = calibrate_measurements(robot, ex.calibration, measurement=CameraMeasurement(camera, 2, 0.3),
                                 model="geometric")
    model = CalibratedModel.from_text(CalibrationRecord.from_calibration(robot, fit).model_json, robot)
    q = ex.heldout.q_rad
    rng = np.random.default_rng(9)
    draws = rng.multivariate_normal(np.zeros(len(model.target_covariance)), model.target_covariance, 2000)
    p = len(model.identified)
    pixels = []
    for delta in draws:
        x = model.x.copy()
        x[list(model.identified)] += delta[:p]
        tool = model.error_model.placements(x, q)
        offsets = model.target_offsets_mm + delta[p:].reshape(-1, 3)
        targets = tool[:, None, :3, 3] + np.einsum("nij,kj->nki", tool[:, :3, :3], offsets)
        in_camera = targets @ model.rotation.T + model.translation_mm
        pixels.append(project(in_camera.reshape(-1, 3), camera)[0].reshape(len(q), 2, 2))
    spread = np.einsum("dnki,dnkj->nkij", *(2 * [np.array(pixels) - np.mean(pixels, axis=0)])) / len(draws)
    stated = model.target_pixel_covariance_px2(q, camera)
    traces = [np.trace(c, axis1=2, axis2=3) for c in (spread, stated)]
    np.testing.assert_allclose(*traces, rtol=0.1)
    np.testing.assert_allclose(spread, stated, atol=0.1 * np.max(np.abs(stated)))


def test_a_two_camera_calibrations_px_accuracy_is_refused_in_one_line(tmp_path, capsys):
    """model.json holds no covariance of camera 2's pose: one camera's accuracy is stated."""
    from identification.data import write_measurements
    from identification.instruments import read_camera_info
    from identification.simulation import simulate_camera

    from .test_instruments import CAMERA_INFO, TARGETS_MM

    camera = tmp_path / "camera.yaml"
    camera.write_text(CAMERA_INFO)
    ex = simulate_camera(ErrorModel(load_robot()), TARGETS_MM, read_camera_info(camera), 60, 5,
                         pixel_noise_px=0.3, seed=1, second_azimuth_deg=90.0)
    write_measurements(tmp_path / "cal.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "cal.csv"), "--out", str(tmp_path / "cal"),
                 "--camera", str(camera), "--camera", str(camera), "--model", "geometric"]) == 0
    capsys.readouterr()
    code = main(["accuracy", "--calibration", str(tmp_path / "cal"), "--camera", str(camera)])
    stderr = capsys.readouterr().err
    assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    assert "two cameras" in stderr, stderr


def test_over_the_data_s_own_poses_the_ur5_statement_is_what_the_other_half_measures(ur5, capsys):
    """``--workspace data`` states the error at the joint combinations the fit saw (a grid's
    box holds combinations it never visited): within 0.8-1.25x of the other half's RMS too,
    and below the box's statement."""
    cal, errors, _, _ = ur5
    stated = {}
    for workspace in ("calibrated", "data"):
        capsys.readouterr()
        assert main(["accuracy", "--calibration", str(cal), "--workspace", workspace, "--json"]) == 0
        stated[workspace] = json.loads(capsys.readouterr().out)
    assert "poses the fit kept" in stated["data"]["workspace"]
    ratio = stated["data"]["heldout_measured_rms_mm"] / _heldout_rms(errors)
    print(f"UR5 over the data's poses: expected measured {stated['data']['heldout_measured_rms_mm']:.4f} mm, "
          f"ratio {ratio:.3f}")
    assert 0.8 <= ratio <= 1.25
    assert stated["data"]["model_error_rms_mm"] < stated["calibrated"]["model_error_rms_mm"]
