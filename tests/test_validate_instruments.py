"""``ta40-calib validate`` for every instrument, and the fit's noise with its unit.

Each kind is simulated, calibrated through the command line and validated on held-out data
of its own kind: the error after calibration is at the noise level (what a perfect model
leaves on noisy readings, plus the Cramer-Rao spread of the fit), well below the nominal
arm's, in the measurement's unit; and it equals a hand computation from the written files
(Pinocchio on calibrated.urdf, report.json's instrument estimates, OpenCV's projection).
"""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from identification.cli import main
from identification.data import read_measurements, write_measurements
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from ta40_pin import load_ta40
from ta40_pin.robot import Robot

from .test_instruments import CAMERA_INFO, TARGETS_MM
from .test_instruments import OFFSETS_MM as REFLECTORS_MM


@pytest.fixture(scope="module")
def em():
    return ErrorModel(load_ta40())


def _calibrate(tmp_path, data, *options):
    write_measurements(tmp_path / "cal.csv", data)
    code = main(["calibrate", str(tmp_path / "cal.csv"), "--out", str(tmp_path / "cal"),
                 "--model", "geometric", *map(str, options)])
    assert code == 0
    return tmp_path / "cal"


def _validate(capsys, cal, heldout, *options):
    capsys.readouterr()
    assert main(["validate", str(cal), str(heldout), "--json", *map(str, options)]) == 0
    return json.loads(capsys.readouterr().out)


def _refused(capsys, *args):
    """Exit 2, one line on stderr, no traceback; the line."""
    capsys.readouterr()
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def _calibrated_tool(cal, q_rad):
    """(R (N, 3, 3), p (N, 3) mm) of the tool frame of calibrated.urdf, by Pinocchio itself
    (rooted at the instrument frame)."""
    robot = Robot.from_urdf(str(cal / "calibrated.urdf"), "tool")
    data = robot.model.createData()
    frame = robot.model.getFrameId("tool")
    rotations, positions = [], []
    for q in q_rad:
        pin.framesForwardKinematics(robot.model, data, q)
        rotations.append(data.oMf[frame].rotation.copy())
        positions.append(data.oMf[frame].translation * 1e3)
    return np.array(rotations), np.array(positions)


def _rms(values):
    return float(np.sqrt(np.mean(np.asarray(values) ** 2)))


def test_validate_compares_reflector_readings_in_mm(em, tmp_path, capsys):
    """3 reflectors, 0.05 mm per coordinate: after = the noise's 3D distance (0.087 mm)."""
    from identification.estimation import fit_data
    from identification.instruments import ReflectorsMeasurement
    from identification.simulation import simulate_reflectors

    ex = simulate_reflectors(em, REFLECTORS_MM, 80, 100, noise=0.05, seed=1)
    cal = _calibrate(tmp_path, ex.calibration)
    write_measurements(tmp_path / "heldout.csv", ex.heldout)
    check = _validate(capsys, cal, tmp_path / "heldout.csv")
    assert (check["measurement"], check["unit"]) == ("reflectors", "mm")
    seen = np.isfinite(ex.heldout.readings).reshape(100, 3, 3).all(axis=2)
    assert check["n_readings"] == int(seen.sum())
    noise_3d = 0.05 * np.sqrt(3)
    assert 0.9 < check["after"]["rms_mm"] / noise_3d < 1.25, check
    assert check["before"]["rms_mm"] > 10 * check["after"]["rms_mm"], check
    # the noise on the readings plus the fit's own spread (Cramer-Rao, same fit in memory)
    fit, _ = fit_data(em, ex.calibration, ReflectorsMeasurement(3))
    expected = np.hypot(noise_3d, fit.predicted_observation_rms(ex.heldout))
    assert 0.9 < check["after"]["rms_mm"] / expected < 1.1, (check, expected)
    # by hand: Pinocchio on calibrated.urdf, the offsets of report.json
    report = json.loads((cal / "report.json").read_text())
    offsets = np.array([[report["instrument_estimates"][f"reflector{j}.offset_{a}"]["value"] for a in "xyz"]
                        for j in (1, 2, 3)])
    rotation, position = _calibrated_tool(cal, ex.heldout.q_rad)
    predicted = position[:, None, :] + np.einsum("nij,kj->nki", rotation, offsets)
    distance = np.linalg.norm(predicted - ex.heldout.readings.reshape(100, 3, 3), axis=2)[seen]
    assert check["after"]["rms_mm"] == pytest.approx(_rms(distance), rel=1e-6)
    assert check["after"]["max_mm"] == pytest.approx(distance.max(), rel=1e-6)
    capsys.readouterr()
    assert main(["validate", str(cal), str(tmp_path / "heldout.csv")]) == 0
    line = capsys.readouterr().out
    assert line.startswith(f"held-out reflector readings (100 poses, {int(seen.sum())} readings; mm)"), line


def test_validate_compares_a_cameras_pixels_in_px(em, tmp_path, capsys):
    """2 targets, 0.5 px per coordinate: after = the noise's 2D distance (0.71 px); the
    intrinsics must be given as to calibrate; report.json's sigma is in px."""
    import cv2

    from identification.instruments import read_camera_info
    from identification.simulation import simulate_camera

    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    camera = tmp_path / "camera.yaml"
    intrinsics = read_camera_info(camera)
    ex = simulate_camera(em, TARGETS_MM, intrinsics, 80, 100, pixel_noise_px=0.5, seed=3)
    cal = _calibrate(tmp_path, ex.calibration, "--camera", camera)
    write_measurements(tmp_path / "heldout.csv", ex.heldout)
    err = _refused(capsys, "validate", cal, tmp_path / "heldout.csv")
    assert "heldout.csv" in err and "--camera" in err
    check = _validate(capsys, cal, tmp_path / "heldout.csv", "--camera", camera)
    assert (check["measurement"], check["unit"]) == ("camera", "px")
    assert set(check["after"]) == {"rms_px", "max_px"}
    noise_2d = 0.5 * np.sqrt(2)
    assert 0.9 < check["after"]["rms_px"] / noise_2d < 1.25, check
    assert check["before"]["rms_px"] > 5 * check["after"]["rms_px"], check
    # by hand: the camera pose and targets of report.json, Pinocchio on calibrated.urdf, OpenCV
    report = json.loads((cal / "report.json").read_text())
    assert (report["sigma_unit"], report["sigma_mm"]) == ("px", None)
    assert 0.45 < report["sigma"] < 0.55  # the fitted pixel noise: 0.5 px simulated
    assert main(["report", str(cal)]) == 0
    assert "pixel noise: the fit's noise scale × the stated pixel noise (px)" in (
        cal / "report" / "report.html").read_text()
    offsets = np.array([[report["instrument_estimates"][f"target{j}.offset_{a}"]["value"] for a in "xyz"]
                        for j in (1, 2)])
    rotation, position = _calibrated_tool(cal, ex.heldout.q_rad)
    in_camera = position[:, None, :] + np.einsum("nij,kj->nki", rotation, offsets)
    pixels = cv2.projectPoints(in_camera.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intrinsics.matrix,
                               intrinsics.distortion)[0].reshape(100, 2, 2)
    distance = np.linalg.norm(pixels - ex.heldout.readings.reshape(100, 2, 2), axis=2)
    seen = np.isfinite(distance)
    assert check["n_readings"] == int(seen.sum())
    assert check["after"]["rms_px"] == pytest.approx(_rms(distance[seen]), rel=1e-6)


def test_validate_takes_two_cameras_as_calibrate_does(em, tmp_path, capsys):
    """Camera 2's pixels follow camera 1's: --camera twice; once is refused, naming the file."""
    from identification.instruments import read_camera_info
    from identification.simulation import simulate_camera

    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    camera = tmp_path / "camera.yaml"
    ex = simulate_camera(em, TARGETS_MM, read_camera_info(camera), 60, 60, pixel_noise_px=0.5, seed=3,
                         second_azimuth_deg=80.0)
    cal = _calibrate(tmp_path, ex.calibration, "--camera", camera, "--camera", camera)
    write_measurements(tmp_path / "heldout.csv", ex.heldout)
    err = _refused(capsys, "validate", cal, tmp_path / "heldout.csv", "--camera", camera)
    assert "heldout.csv" in err and "2 camera(s) but 1 camera_info" in err
    check = _validate(capsys, cal, tmp_path / "heldout.csv", "--camera", camera, "--camera", camera)
    seen = np.isfinite(ex.heldout.readings[:, ::2])  # u of each (camera, target)
    assert check["unit"] == "px" and check["n_readings"] == int(seen.sum())
    assert 0.9 < check["after"]["rms_px"] / (0.5 * np.sqrt(2)) < 1.25, check
    assert check["before"]["rms_px"] > 3 * check["after"]["rms_px"], check

    # the directory reads back: a pose camera 1 does not see has camera 2's ray point in poses.csv
    import cv2

    record = CalibrationRecord.read(cal)
    pixels = ex.calibration.readings.reshape(-1, 2, 2, 2)  # pose, camera, target, (u, v)
    only_second = ~np.isfinite(pixels[:, 0]).all(axis=2).any(axis=1)
    assert only_second.sum() >= 1 and np.isfinite(record.poses.measured_mm).all()
    estimates = {e.name: e.value for e in record.instrument}
    rotation_21 = pin.exp3(np.array([estimates[f"camera2.rot_{a}"] for a in "xyz"]))
    translation_21 = np.array([estimates[f"camera2.trans_{a}"] for a in "xyz"])
    in_second = record.poses.measured_mm[only_second] @ rotation_21.T + translation_21
    intrinsics = read_camera_info(camera)
    projected = cv2.projectPoints(in_second.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intrinsics.matrix,
                                  intrinsics.distortion)[0].reshape(-1, 2)
    second = pixels[only_second, 1]
    first_seen = second[np.arange(len(second)), np.argmax(np.isfinite(second).all(axis=2), axis=1)]
    np.testing.assert_allclose(projected, first_seen, atol=1e-6)


def test_validate_compares_plane_touches_in_mm_of_plane_distance(em, tmp_path, capsys):
    """Three planes, 0.01 mm probe noise; a quarter of the touches held out: after = the
    noise (plus the fit's spread, 27 unknowns on 135 touches), before = the nominal arm."""
    from identification.instruments import PlanesMeasurement
    from identification.simulation import simulate_planes

    ex = simulate_planes(em, 3, 60, 1, noise_mm=0.01, seed=3)
    held = np.arange(len(ex.calibration)) % 4 == 0
    cal = _calibrate(tmp_path, ex.calibration.subset(~held))
    heldout = ex.calibration.subset(held)
    write_measurements(tmp_path / "heldout.csv", heldout)
    check = _validate(capsys, cal, tmp_path / "heldout.csv")
    assert (check["measurement"], check["unit"], check["n_readings"]) == ("planes", "mm", 45)
    assert 0.8 < check["after"]["rms_mm"] / 0.01 < 1.6, check
    assert check["before"]["rms_mm"] > 10 * check["after"]["rms_mm"], check
    # by hand: Pinocchio on calibrated.urdf (the robot's root frame), the planes of report.json
    report = json.loads((cal / "report.json").read_text())
    reference = report["measurement"]["reference"]
    planes = PlanesMeasurement(reference["plane_ids"], reference["normals"], reference["distances_mm"])
    values = [report["instrument_estimates"][name]["value"] for name in planes.instrument_layout.names]
    normals, distances, _ = planes.planes(np.array(values))
    _, position = _calibrated_tool(cal, heldout.q_rad)
    which = heldout.readings[:, 0].astype(int)
    off = np.einsum("ni,ni->n", position, normals[which]) - distances[which]
    assert check["after"]["rms_mm"] == pytest.approx(_rms(off), rel=1e-6)
    # a plane the calibration has not seen
    text = (tmp_path / "heldout.csv").read_text().splitlines()
    text[-1] = text[-1].rsplit(",", 1)[0] + ",7"
    (tmp_path / "other.csv").write_text("\n".join(text) + "\n")
    err = _refused(capsys, "validate", cal, tmp_path / "other.csv")
    assert "other.csv" in err and "plane ids [7] are not among [0, 1, 2]" in err, err


def test_validate_compares_poses_in_mm_and_deg(em, tmp_path, capsys):
    """0.05 mm and 0.01 deg per axis: after = their 3D sizes (0.087 mm, 0.017 deg)."""
    from identification.simulation import simulate

    ex = simulate(em, 80, 100, 0.05, seed=2, measurement="pose", rotation_noise_deg=0.01)
    cal = _calibrate(tmp_path, ex.calibration)
    write_measurements(tmp_path / "heldout.csv", ex.heldout)
    check = _validate(capsys, cal, tmp_path / "heldout.csv")
    assert (check["measurement"], check["unit"], check["orientation_unit"]) == ("pose", "mm", "deg")
    after, before = check["after"], check["before"]
    assert 0.9 < after["rms_mm"] / (0.05 * np.sqrt(3)) < 1.25, check
    assert 0.9 < after["rms_deg"] / (0.01 * np.sqrt(3)) < 1.25, check
    assert before["rms_mm"] > 10 * after["rms_mm"] and before["rms_deg"] > 3 * after["rms_deg"], check
    # by hand: Pinocchio on calibrated.urdf against the file's quaternions
    rotation, position = _calibrated_tool(cal, ex.heldout.q_rad)
    measured = read_measurements(tmp_path / "heldout.csv", 6)
    assert after["rms_mm"] == pytest.approx(_rms(np.linalg.norm(position - measured.positions_mm, axis=1)),
                                            rel=1e-6)
    angles = []
    for r, (x, y, z, w) in zip(rotation, measured.orientations_xyzw):
        e = pin.Quaternion(w, x, y, z).toRotationMatrix().T @ r
        angles.append(np.degrees(np.arccos(np.clip((np.trace(e) - 1) / 2, -1, 1))))
    assert after["rms_deg"] == pytest.approx(_rms(angles), rel=1e-5)
    capsys.readouterr()
    assert main(["validate", str(cal), str(tmp_path / "heldout.csv")]) == 0
    assert "orientation RMS" in capsys.readouterr().out


def test_validate_refuses_held_out_data_that_do_not_fit_the_calibration(em, tmp_path, capsys):
    """Another kind, another reflector count, another joint count: one line naming the file."""
    from identification.data import MeasurementSet
    from identification.simulation import simulate, simulate_reflectors

    ex = simulate_reflectors(em, REFLECTORS_MM, 60, 30, noise=0.05, seed=4)
    cal = _calibrate(tmp_path, ex.calibration)
    points = simulate(em, 10, 10, 0.05, seed=4).heldout
    write_measurements(tmp_path / "points.csv", points)
    err = _refused(capsys, "validate", cal, tmp_path / "points.csv")
    assert "points.csv" in err and "point readings" in err and "reflectors" in err and "x1,y1,z1" in err
    two = MeasurementSet(ex.heldout.q_rad, ex.heldout.readings[:, :6], kind="reflectors")
    write_measurements(tmp_path / "two.csv", two)
    err = _refused(capsys, "validate", cal, tmp_path / "two.csv")
    assert "two.csv" in err and "instrument parameters 6" in err and "estimated 9" in err
    text = (tmp_path / "two.csv").read_text().replace("q1,q2,q3,q4,q5,q6,", "q1,q2,q3,q4,q5,")
    (tmp_path / "five.csv").write_text(text)
    err = _refused(capsys, "validate", cal, tmp_path / "five.csv")
    assert "five.csv" in err and "names 5 joints but the robot's chain has 6" in err
    other = simulate_reflectors(em, REFLECTORS_MM, 10, 30, noise=0.05, seed=9)  # another arm and tracker
    write_measurements(tmp_path / "other.csv", other.heldout)
    err = _refused(capsys, "validate", cal, tmp_path / "other.csv")
    assert "other.csv" in err and "probably do not belong together" in err
    (tmp_path / "p").mkdir()
    point_cal = _calibrate(tmp_path / "p", simulate(em, 60, 10, 0.05, seed=5).calibration)
    write_measurements(tmp_path / "reflectors.csv", ex.heldout)
    err = _refused(capsys, "validate", point_cal / "calibrated.urdf", tmp_path / "reflectors.csv")
    assert "reflectors.csv" in err and "reflectors readings" in err and "q1..qn,x,y,z)" in err


def test_a_point_calibration_validates_in_mm_and_keeps_its_sigma_in_mm(em, tmp_path, capsys):
    """report.json: sigma_unit mm, sigma = sigma_mm = the fit's, sqrt(RSS / (3N - p)) from
    poses.csv; validate says mm."""
    from identification.simulation import simulate

    ex = simulate(em, 60, 30, 0.05, seed=6)
    cal = _calibrate(tmp_path, ex.calibration, "--no-outlier-rejection")
    report = json.loads((cal / "report.json").read_text())
    assert report["sigma_unit"] == "mm" and report["sigma"] == report["sigma_mm"]
    record = CalibrationRecord.read(cal)
    residual = record.poses.measured_mm - record.poses.calibrated_mm
    dof = 3 * len(residual) - len(report["identifiable_parameters"])
    assert report["sigma_mm"] == pytest.approx(np.sqrt(np.sum(residual**2) / dof), rel=1e-6)
    write_measurements(tmp_path / "heldout.csv", ex.heldout)
    check = _validate(capsys, cal, tmp_path / "heldout.csv")
    assert (check["measurement"], check["unit"]) == ("point", "mm") and "rms_mm" in check["after"]


def test_older_reports_read_their_sigma_in_the_unit_it_was_in(em, tmp_path):
    """Schema 4 held only sigma_mm, px for a camera: read as sigma in px (sigma_mm None),
    a point's as mm; model.json version 1 reads too."""
    from identification.calibrated_model import CalibratedModel
    from identification.instruments import CameraMeasurement, read_camera_info
    from identification.simulation import simulate, simulate_camera
    from identification.workflow import calibrate_measurements

    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    intrinsics = read_camera_info(tmp_path / "camera.yaml")
    robot = load_ta40()
    for kind, data, measurement in (
            ("camera", simulate_camera(em, TARGETS_MM, intrinsics, 60, 1, seed=3).calibration,
             CameraMeasurement(intrinsics, 2)),
            ("point", simulate(em, 60, 1, 0.05, seed=6).calibration, None)):
        calibration = calibrate_measurements(robot, data, measurement=measurement, model="geometric")
        record = CalibrationRecord.from_calibration(robot, calibration)
        unit = "px" if kind == "camera" else "mm"
        assert (record.sigma, record.sigma_unit) == (calibration.result.sigma_mm, unit)
        content = json.loads(record.to_json())
        for key in ("sigma", "sigma_unit"):
            del content[key]
        del content["measurement"]["reference"]
        content["schema_version"], content["sigma_mm"] = 4, record.sigma
        old = CalibrationRecord.from_json(json.dumps(content), poses=record.poses,
                                          calibrated_urdf=record.calibrated_urdf,
                                          nominal_urdf=record.nominal_urdf)
        assert old == record and old.sigma_mm == (None if kind == "camera" else record.sigma)
        model = json.loads(record.model_json)
        assert (model["sigma"], model["sigma_unit"]) == (record.sigma, unit)
        model.update(schema_version=1, sigma_mm=record.sigma)
        del model["sigma"], model["sigma_unit"]
        assert CalibratedModel.from_text(json.dumps(model), robot).sigma == record.sigma


def test_validate_predicts_an_instrument_with_the_complete_model(em, tmp_path, capsys):
    """A compliance calibration of reflectors: after is model.json's model (its joint terms
    rebuilt from the file), the same as the fit in memory predicts."""
    from identification.simulation import simulate_reflectors
    from identification.workflow import calibrate_measurements

    ex = simulate_reflectors(em, REFLECTORS_MM, 80, 60, noise=0.05, seed=7)
    write_measurements(tmp_path / "cal.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "cal.csv"), "--out", str(tmp_path / "cal"),
                 "--model", "compliance"]) == 0
    write_measurements(tmp_path / "heldout.csv", ex.heldout)
    check = _validate(capsys, tmp_path / "cal", tmp_path / "heldout.csv")
    assert check["model"] == "compliance"
    data = read_measurements(tmp_path / "cal.csv", 6)
    fit = calibrate_measurements(load_ta40(), data, model="compliance").result
    predicted = fit.predict_observations(read_measurements(tmp_path / "heldout.csv", 6))
    distance = np.linalg.norm((predicted - ex.heldout.readings).reshape(60, 3, 3), axis=2)
    assert check["after"]["rms_mm"] == pytest.approx(_rms(distance[np.isfinite(distance)]), rel=1e-6)
