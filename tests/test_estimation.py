"""Registration and least squares: known answers, noise-free recovery, statistics, real data."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from identification.data import read_measurements
from identification.estimation import calibrate, register_points
from identification.kinematic_errors import ErrorModel
from identification.record import write_calibration
from identification.simulation import simulate
from identification.urdf_export import calibrated_urdf
from identification.validation import validate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin import CalibrationError, ta40_from_dh
from ta40_pin.robots import load_robot_by_name

from .conftest import PLAIN_FIT_MARGIN, UR5_DATA

OFF_AXIS = pin.SE3(np.eye(3), np.array([0.06, -0.04, 0.05]))


def test_registration_recovers_a_known_rigid_transform(rng):
    points = rng.normal(0, 500, (50, 3))
    rotation = Rotation.random(random_state=1).as_matrix()
    moved = points @ rotation.T + [2500.0, -300.0, 1200.0]
    reg = register_points(points, moved)
    np.testing.assert_allclose(reg.rotation, rotation, atol=1e-12)
    np.testing.assert_allclose(reg.translation_mm, [2500.0, -300.0, 1200.0], atol=1e-9)
    assert np.linalg.det(reg.rotation) == pytest.approx(1.0)


def test_registration_refuses_collinear_points():
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    with pytest.raises(CalibrationError, match="line"):
        register_points(line, line + 1.0)


def _noise_free(robot, seed=0, **kwargs):
    em = ErrorModel(robot)
    experiment = simulate(em, n_poses=60, n_heldout=60, noise_mm=0.0, seed=seed, **kwargs)
    result = calibrate(em, experiment.calibration.q_rad, experiment.calibration.positions_mm)
    error = np.abs(result.predict_mm(experiment.heldout.q_rad) - experiment.heldout_true_mm).max()
    return result, error


@pytest.mark.parametrize("robot", [
    ta40_from_dh(tool_offset=OFF_AXIS),
    load_robot_by_name("ur5").with_tool("ee_link", OFF_AXIS, "target"),
    load_robot_by_name("panda").with_tool("panda_hand", OFF_AXIS, "target"),
], ids=["ta40", "ur5", "panda"])
def test_noise_free_data_recover_held_out_predictions_to_1e6_mm(robot):
    """Instrument 2-3 m away and turned at random; every one of the errors perturbed."""
    result, error = _noise_free(robot)
    assert result.converged
    assert result.rms_residual_mm < 1e-6
    assert error < 1e-6


def test_point_on_the_last_axis_is_recovered_to_first_order_only(ta40):
    """Rule 4 is first order: the reduced model misses micrometres (see redundancy)."""
    _, error = _noise_free(ta40)
    assert 1e-6 < error < 0.05


def test_covariance_predicts_the_held_out_error_over_seeds():
    """Cramer-Rao: mean squared held-out error over seeds matches sigma^2 tr(J C J^T).

    To first order a seed's held-out errors are J_v dx, dx ~ N(0, C), C = sigma^2 (J^T J)^-1:
    all its held-out poses share one dx, so their summed squared error is not chi-square
    with 3 x 100 degrees of freedom but sum_i lambda_i chi2_1, lambda_i the eigenvalues of
    L^T (J_v^T J_v) L (C = L L^T), computed here from the Jacobians, not from the code's
    covariance. Summed over the independent seeds, actual / predicted is
    sum lambda_i chi2_1 / sum lambda_i, which Satterthwaite's approximation makes
    chi2_K / K with K = (sum lambda)^2 / sum lambda^2 (about 23 per seed, 270 in all): the
    test accepts its central 99.8% (0.76-1.29 here).
    """
    from scipy.stats import chi2

    em = ErrorModel(ta40_from_dh(tool_offset=OFF_AXIS))
    noise_mm = 0.05
    actual, predicted, eigenvalues = [], [], []
    for seed in range(12):
        ex = simulate(em, n_poses=100, n_heldout=100, noise_mm=noise_mm, seed=seed)
        result = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
        err = result.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm
        actual.append(np.mean(np.sum(err**2, axis=1)))
        predicted.append(result.predicted_rms_mm(ex.heldout.q_rad, sigma_mm=noise_mm) ** 2)
        idx = list(result.identifiable.indices)

        def jacobian(q, result=result, idx=idx):  # instrument frame, identifiable columns
            jac = np.einsum("ij,njp->nip", result.registration.rotation, em.jacobian(result.x, q)[:, :, idx])
            return jac.reshape(-1, len(idx))

        j_cal, j_val = jacobian(ex.calibration.q_rad), jacobian(ex.heldout.q_rad)
        root = np.linalg.cholesky(noise_mm**2 * np.linalg.inv(j_cal.T @ j_cal))
        lam = np.linalg.eigvalsh(root.T @ (j_val.T @ j_val) @ root) / len(ex.heldout.q_rad)
        assert predicted[-1] == pytest.approx(lam.sum(), rel=1e-6)  # the code's prediction, recomputed
        eigenvalues.append(lam)
    lam = np.concatenate(eigenvalues)
    k = lam.sum() ** 2 / np.sum(lam**2)
    ratio = np.mean(actual) / np.mean(predicted)
    assert chi2.ppf(0.001, k) / k < ratio < chi2.ppf(0.999, k) / k, (ratio, k)


def test_residual_sigma_estimates_the_noise():
    em = ErrorModel(ta40_from_dh(tool_offset=OFF_AXIS))
    ex = simulate(em, n_poses=400, n_heldout=10, noise_mm=0.05, seed=3)
    result = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    assert result.sigma_mm == pytest.approx(0.05, rel=0.1)


def test_too_few_poses_are_refused_with_the_count_needed(ta40):
    em = ErrorModel(ta40)
    q = em.random_configurations(8)
    with pytest.raises(CalibrationError, match="at least 9 poses"):
        calibrate(em, q, em.positions_mm(np.zeros(42), q))


def _fk_mm(urdf_text, tool, q_chain, joint_names):
    model = pin.buildModelFromXML(urdf_text)
    data, fid = model.createData(), model.getFrameId(tool)
    out = []
    for q in q_chain:
        full = pin.neutral(model)
        for name, value in zip(joint_names, q):
            full[model.joints[model.getJointId(name)].idx_q] = value
        pin.framesForwardKinematics(model, data, full)
        out.append(data.oMf[fid].translation * 1e3)
    return np.array(out)


@pytest.mark.parametrize("name", ["ta40", "ur5", "panda"])
def test_plain_pinocchio_on_the_calibrated_urdf_reproduces_the_identified_model(name):
    robot = load_robot(load_robot_by_name(name).source, load_robot_by_name(name).tool_frame)
    em = ErrorModel(robot)
    ex = simulate(em, n_poses=80, n_heldout=40, noise_mm=0.05, seed=1)
    result = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    text = calibrated_urdf(result)
    fk = _fk_mm(text, robot.tool_frame, ex.heldout.q_rad, em.joint_names)
    assert np.abs(fk - result.predict_mm(ex.heldout.q_rad)).max() < 1e-6
    model = pin.buildModelFromXML(text)
    assert list(model.names) == list(robot.model.names)  # names and order kept


def test_real_ur5_calibration_matches_the_peers_accuracy(ur5_plain_rms_mm):
    """Laser-tracker data: nominal 0.94 mm held-out RMS; FIGAROH reaches 0.115 mm, and so
    does a plain least-squares fit on the same rows (conftest), within 1% of which the
    calibration must be."""
    robot = load_robot(UR5_DATA / "robot.urdf")
    calib = read_measurements(UR5_DATA / "calib.csv", 6)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    result = calibrate_measurements(robot, calib, model="geometric").result
    assert result.converged and result.identifiable.count == 25
    nominal = ErrorModel(robot).positions_mm(np.zeros(42), valid.q_rad)
    before = register_points(nominal, valid.positions_mm).apply(nominal)
    assert 0.9 < _rms(before - valid.positions_mm) < 1.0  # the data's README: 0.93 mm
    assert _rms(result.predict_mm(valid.q_rad) - valid.positions_mm) < PLAIN_FIT_MARGIN * ur5_plain_rms_mm


def _rms(diff_mm):
    return float(np.sqrt(np.mean(np.sum(diff_mm**2, axis=1))))


def test_written_calibration_validates_like_the_in_memory_one(tmp_path):
    robot = load_robot(UR5_DATA / "robot.urdf")
    calib = read_measurements(UR5_DATA / "calib.csv", 6)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    calibration = calibrate_measurements(robot, calib, model="geometric")
    result = calibration.result
    write_calibration(tmp_path / "out", robot, calibration)
    check = validate(tmp_path / "out" / "calibrated.urdf", valid, robot)
    in_memory = np.linalg.norm(result.predict_mm(valid.q_rad) - valid.positions_mm, axis=1)
    assert check.after["rms_mm"] == pytest.approx(np.sqrt(np.mean(in_memory**2)), abs=1e-9)
    assert check.before["rms_mm"] > 5 * check.after["rms_mm"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "calibrated.urdf", "model.json", "nominal.urdf", "poses.csv", "report.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_the_complete_model_validates_like_the_in_memory_fit_and_its_urdf_like_the_geometric_fit(tmp_path):
    """A model beyond geometric: validate predicts with model.json (joint terms included),
    and calibrated.urdf is the geometric-only fit of the same rows."""
    robot = load_robot(UR5_DATA / "robot.urdf")
    calib = read_measurements(UR5_DATA / "calib.csv", 6)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    calibration = calibrate_measurements(robot, calib, model="harmonic")
    write_calibration(tmp_path / "out", robot, calibration)
    check = validate(tmp_path / "out", valid)
    full = np.linalg.norm(calibration.result.predict_mm(valid.q_rad) - valid.positions_mm, axis=1)
    geometric = calibrate_measurements(robot, calib, model="geometric").result
    plain = np.linalg.norm(geometric.predict_mm(valid.q_rad) - valid.positions_mm, axis=1)
    assert check.model == "harmonic"
    assert check.after["rms_mm"] == pytest.approx(np.sqrt(np.mean(full**2)), abs=1e-9)
    assert check.after_urdf["rms_mm"] == pytest.approx(np.sqrt(np.mean(plain**2)), rel=1e-6)
    assert check.after["rms_mm"] < 0.108 < check.after_urdf["rms_mm"]  # the UR5 target


def test_a_tool_frame_on_a_moving_link_gets_a_fixed_tool_link_for_the_calibrated_urdf():
    robot = load_robot(None, "link6")  # the TA-40's last moving link
    assert robot.tool_frame == "link6_tool"
    em = ErrorModel(robot)
    ex = simulate(em, n_poses=60, n_heldout=20, noise_mm=0.0, seed=3)
    result = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    fk = _fk_mm(calibrated_urdf(result), "link6_tool", ex.heldout.q_rad, em.joint_names)
    assert np.abs(fk - result.predict_mm(ex.heldout.q_rad)).max() < 1e-6


def test_similarity_registration_recovers_a_known_scale_rotation_and_translation():
    import pinocchio as pin

    from identification.estimation import register_similarity

    rng = np.random.default_rng(11)
    model = rng.uniform(-800.0, 800.0, size=(50, 3))
    rotation = pin.exp3(np.array([0.3, -1.1, 2.0]))
    measured = (1.0 / 25.4) * model @ rotation.T + np.array([1200.0, -300.0, 40.0])
    found, scale = register_similarity(model, measured)
    assert scale == pytest.approx(1.0 / 25.4, rel=1e-12)
    np.testing.assert_allclose(found.rotation, rotation, atol=1e-12)
    np.testing.assert_allclose(found.translation_mm, [1200.0, -300.0, 40.0], atol=1e-9)
