"""The on-axis rule checked against the data (identification.onaxis): the last joint's
tilts come back when the fitted tool point is off the axis and the data see them, and
stay out when they do not (at nominal-size errors, on the real UR5)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from identification.data import MeasurementSet, read_measurements
from identification.estimation import fit_data
from identification.instruments import PointMeasurement
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.onaxis import axis_rule_parameters, tilt_test
from identification.redundancy import analytical_elimination
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from tests.conftest import UR5_DATA


def _ta40():
    robot = load_robot()
    return robot, ErrorModel(robot)


def test_the_rule_removes_the_last_joints_tilts_of_the_ta40_and_nothing_off_the_axis():
    robot, em = _ta40()
    point = PointMeasurement()
    rules = analytical_elimination(em, point)
    assert axis_rule_parameters(em, point, 1.0, rules) == ("frame5.rot_x", "frame5.rot_y")
    off = ErrorModel(robot.with_tool("tool", pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04])), "target"))
    assert axis_rule_parameters(off, point, 1.0, analytical_elimination(off, point)) == ()


def test_the_score_equals_the_drop_in_the_residual_when_the_tilts_are_fitted():
    """A second formulation: the likelihood-ratio statistic, (RSS without the tilts - RSS
    with them) / s^2, is the score to first order; on a TA-40 5 mm / 1 deg from nominal."""
    robot, em = _ta40()
    ex = simulate(em, n_poses=100, n_heldout=1, noise_mm=0.02, seed=1, translation_mm=5.0, rotation_deg=1.0)
    point = PointMeasurement()
    rules = analytical_elimination(em, point)
    tilts = axis_rule_parameters(em, point, 1.0, rules)
    test = tilt_test(em, ex.calibration, point, rules, tilts)
    without, jac = fit_data(em, ex.calibration, point, rules)
    with_tilts, _ = fit_data(em, ex.calibration, point, rules.restoring(em, tilts))
    rss = [float(np.sum(fit.residuals**2)) for fit in (without, with_tilts)]
    s2 = rss[0] / (3 * len(ex.calibration) - jac.shape[1])
    assert test.restore and test.dof == 2 and test.off_axis_mm > 1.0
    ratio = (rss[0] - rss[1]) / s2 / test.score
    assert abs(ratio - 1) < 0.05, ratio


def test_on_the_axis_the_score_is_chi_square_with_two_degrees_of_freedom():
    """A true arm whose tool point stays on its last axis (the rule exact): over 40 seeds the
    score averages 2 (the mean of chi-square 2, within its chance band) and restores nothing."""
    robot, em = _ta40()
    point = PointMeasurement()
    rules = analytical_elimination(em, point)
    tilts = axis_rule_parameters(em, point, 1.0, rules)
    scores, restored = [], 0
    for seed in range(40):
        ex = simulate(em, n_poses=60, n_heldout=1, noise_mm=0.05, seed=seed)
        true_x = ex.true_x.copy()
        true_x[[6 * em.n_joints, 6 * em.n_joints + 1]] = 0.0  # tool point on joint 6's axis
        true_x[[6 * (em.n_joints - 1), 6 * (em.n_joints - 1) + 1]] = 0.0  # and that axis through it
        q = ex.calibration.q_rad
        rng = np.random.default_rng(seed)
        measured = ex.instrument.apply(em.positions_mm(true_x, q)) + rng.normal(0, 0.05, (len(q), 3))
        test = tilt_test(em, MeasurementSet(q, measured), point, rules, tilts)
        scores.append(test.score)
        restored += test.restore
    # chi-square 2: mean 2, standard deviation 2; the mean of 40 within 4 standard errors
    assert abs(np.mean(scores) - 2.0) < 4 * 2.0 / np.sqrt(40), scores
    assert restored <= 1


def test_a_tool_point_off_its_axis_by_errors_gets_the_tilts_back():
    """A TA-40 5 mm / 1 deg from nominal: with the rule the held-out error is ~15 times its
    Cramer-Rao value; the pipeline restores the tilts, says so, and reaches it."""
    robot, em = _ta40()
    ex = simulate(em, n_poses=100, n_heldout=200, noise_mm=0.02, seed=2, translation_mm=5.0, rotation_deg=1.0)
    with_rule, _ = fit_data(em, ex.calibration, "point", analytical_elimination(em, "point"))
    calibration = calibrate_measurements(robot, ex.calibration, model="geometric")
    names = calibration.result.identifiable.names
    assert "frame5.rot_x" in names and "frame5.rot_y" in names and len(names) == 27
    assert any("frame5.rot_x, frame5.rot_y identified too" in w for w in calibration.warnings)
    heldout = ex.heldout.q_rad
    restored = rms(calibration.result.predict_mm(heldout) - ex.heldout_true_mm)
    assert restored < 1.3 * calibration.result.predicted_rms_mm(heldout)
    assert rms(with_rule.predict_mm(heldout) - ex.heldout_true_mm) > 5 * restored


def test_nominal_size_errors_and_the_real_ur5_keep_the_rule():
    """Errors of 1 mm / 0.2 deg at 0.05 mm noise (the tilt x offset is micrometres, below
    what the noise lets the data see), and the real UR5 measured by a laser tracker."""
    robot, em = _ta40()
    for seed in range(4):
        ex = simulate(em, n_poses=100, n_heldout=1, noise_mm=0.05, seed=seed)
        calibration = calibrate_measurements(robot, ex.calibration, model="geometric")
        assert calibration.result.identifiable.count == 25
    ur5 = load_robot(UR5_DATA / "robot.urdf")
    calibration = calibrate_measurements(ur5, read_measurements(UR5_DATA / "calib.csv", 6), model="geometric")
    assert calibration.result.identifiable.count == 25
    assert not any("identified too" in w for w in calibration.warnings)
