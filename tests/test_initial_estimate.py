"""Circle point analysis as the fit's initial estimate (identification.axes.initial_estimate,
``calibrate --initial axes``): exact from noise-free circles, and from noisy circles a
start from which the fit reaches the same solution as from the nominal arm, in no more
iterations, for arms far from nominal."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from identification.axes import initial_estimate
from identification.cli import main
from identification.data import MeasurementSet, read_measurements, write_measurements
from identification.estimation import fit_data, register_points
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.redundancy import analytical_elimination
from identification.simulation import circle_configurations, random_errors, random_instrument, simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.robots import load_robot_by_name


def _robot(name: str):
    if name == "ta40":
        return load_robot()
    if name == "ta40-off-axis":  # a target 80 mm off the last axis: every joint traces a circle
        return load_robot().with_tool("tool", pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04])), "target")
    robot = load_robot_by_name(name)
    return load_robot(robot.urdf, robot.tool_frame)


def test_circle_configurations_move_one_joint_at_a_time_within_its_limits():
    em = ErrorModel(load_robot())
    q0 = em.random_configurations(1, 5)[0]
    q = circle_configurations(em, q0, steps=7, sweep_rad=0.8)
    assert q.shape == (7 * em.n_joints, em.n_joints)
    for j in range(em.n_joints):
        block = q[7 * j: 7 * (j + 1)]
        np.testing.assert_array_equal(np.delete(block, j, axis=1), np.tile(np.delete(q0, j), (7, 1)))
        assert len(np.unique(block[:, j])) > 1
        assert np.all(block[:, j] >= em.lower_rad[j]) and np.all(block[:, j] <= em.upper_rad[j])


@pytest.mark.parametrize("name", ["ta40", "ta40-off-axis", "ur5", "panda"])
def test_the_estimate_is_the_true_arm_from_noise_free_circles(name):
    """Errors of 5 mm / 1 deg, an instrument 2-3 m away turned at random: the estimate's tool
    points equal the true arm's at poses all over the workspace, not only on its circles."""
    em = ErrorModel(_robot(name))
    rng = np.random.default_rng(0)
    true_x, instrument = random_errors(em, rng, 5.0, 1.0), random_instrument(rng)
    q_circles = circle_configurations(em, em.random_configurations(1, 4)[0])
    circles = MeasurementSet(q_circles, instrument.apply(em.positions_mm(true_x, q_circles)), "<circles>")
    q = em.random_configurations(300, 1)
    estimate = initial_estimate(em, circles, analytical_elimination(em, "point"), q)
    assert [c.joint for c in estimate.circles] == list(range(em.n_joints)) and not estimate.without_circle
    truth = instrument.apply(em.positions_mm(true_x, q))
    reg = estimate.start.registration
    assert rms(reg.apply(em.positions_mm(estimate.errors, q)) - truth) < 1e-8
    assert estimate.circle_rms_mm < 1e-8
    if name == "ta40-off-axis":  # no approximate rule: the identifiable errors are exact too
        assert rms(reg.apply(em.positions_mm(estimate.start.x, q)) - truth) < 1e-8


def test_circles_swept_from_different_configurations_give_the_true_arm_too():
    """Each joint swept from a configuration of its own (as a user records them, one joint
    after the other, not back at one home pose): noise-free, the estimate is still exact."""
    em = ErrorModel(_robot("ta40-off-axis"))
    rng = np.random.default_rng(3)
    true_x, instrument = random_errors(em, rng, 5.0, 1.0), random_instrument(rng)
    homes = em.random_configurations(em.n_joints, 8)
    sweeps = [circle_configurations(em, home)[9 * j: 9 * (j + 1)] for j, home in enumerate(homes)]
    q_circles = np.vstack(sweeps)
    circles = MeasurementSet(q_circles, instrument.apply(em.positions_mm(true_x, q_circles)), "<circles>")
    q = em.random_configurations(300, 1)
    estimate = initial_estimate(em, circles, analytical_elimination(em, "point"), q)
    assert len(estimate.circles) == em.n_joints
    predicted = estimate.start.registration.apply(em.positions_mm(estimate.start.x, q))
    assert rms(predicted - instrument.apply(em.positions_mm(true_x, q))) < 1e-8


def _far_from_nominal(seed: int, noise_mm: float = 0.02):
    """A TA-40 5 mm / 1 deg from nominal, 60 poses and circles of 9 points per joint."""
    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=60, n_heldout=100, noise_mm=noise_mm, seed=seed, translation_mm=5.0,
                  rotation_deg=1.0, circle_points=9)
    return em, ex


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_fit_from_circles_reaches_the_same_solution_in_no_more_iterations(seed):
    """Within one iteration: which stopping test ends a fit (the step below xtol or the cost change
    below ftol) can move its count by one on a last-bit change of the Jacobian (seed 3: the fit from
    nominal stopped after 5 iterations by ftol, then after 4 by xtol once the Jacobian was summed in
    another order; the fit from the circles took 5 both times, to the same solution)."""
    em, ex = _far_from_nominal(seed)
    kept = analytical_elimination(em, "point")
    estimate = initial_estimate(em, ex.circles, kept, ex.calibration.q_rad)
    q, measured = ex.calibration.q_rad, ex.calibration.positions_mm
    nominal = em.positions_mm(np.zeros(em.n_parameters), q)
    nominal_rms = rms(register_points(nominal, measured).apply(nominal) - measured)
    start = estimate.start
    start_rms = rms(start.registration.apply(em.positions_mm(start.x, q)) - measured)
    assert start_rms < 0.1 * nominal_rms, (start_rms, nominal_rms)  # ~1 mm against ~20-40 mm

    from_nominal, _ = fit_data(em, ex.calibration, "point", kept)
    from_circles, _ = fit_data(em, ex.calibration, "point", kept, start=start)
    assert from_nominal.converged and from_circles.converged
    assert from_circles.iterations <= from_nominal.iterations + 1
    heldout = ex.heldout.q_rad
    np.testing.assert_allclose(from_circles.predict_mm(heldout), from_nominal.predict_mm(heldout), atol=1e-5)


def test_a_joint_without_a_circle_keeps_its_nominal_placement_and_the_fit_its_solution():
    em, ex = _far_from_nominal(1)
    circles = ex.circles
    moving_q3 = np.flatnonzero(np.any(circles.q_rad[:, [2]] != circles.q_rad[0, [2]], axis=1))
    without_q3 = circles.subset(np.setdiff1d(np.arange(len(circles)), moving_q3))
    kept = analytical_elimination(em, "point")
    estimate = initial_estimate(em, without_q3, kept, ex.calibration.q_rad)
    assert 2 in estimate.without_circle and 2 not in [c.joint for c in estimate.circles]
    from_nominal, _ = fit_data(em, ex.calibration, "point", kept)
    from_circles, _ = fit_data(em, ex.calibration, "point", kept, start=estimate.start)
    heldout = ex.heldout.q_rad
    np.testing.assert_allclose(from_circles.predict_mm(heldout), from_nominal.predict_mm(heldout), atol=1e-5)


def test_the_pipeline_from_circles_finds_the_same_calibration():
    """calibrate_measurements with circles: the default pipeline (outliers, model choice)
    gives the same model, the same estimates and keeps the estimate it started from."""
    em, ex = _far_from_nominal(2, noise_mm=0.05)
    robot = em.robot
    plain = calibrate_measurements(robot, ex.calibration, model="auto")
    started = calibrate_measurements(robot, ex.calibration, model="auto", circles=ex.circles)
    assert plain.initial is None and started.initial is not None
    assert started.initial.source == "<simulated circles>"
    assert started.selection.chosen == plain.selection.chosen
    assert started.outliers == plain.outliers
    np.testing.assert_allclose(started.result.predict_mm(ex.heldout.q_rad),
                               plain.result.predict_mm(ex.heldout.q_rad), atol=1e-5)


def test_a_pose_calibration_from_circles_finds_the_same_calibration():
    """Full-pose data (the circles are positions): the same estimates from either start."""
    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=60, n_heldout=50, noise_mm=0.02, seed=3, translation_mm=5.0, rotation_deg=1.0,
                  measurement="pose", circle_points=9)
    plain = calibrate_measurements(em.robot, ex.calibration, model="geometric")
    started = calibrate_measurements(em.robot, ex.calibration, model="geometric", circles=ex.circles)
    assert started.result.identifiable.count == 30 and started.result.converged
    assert started.result.iterations <= plain.result.iterations
    np.testing.assert_allclose(started.result.x, plain.result.x, atol=1e-7)


def test_calibrate_initial_axes_from_the_command_line(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path / "sim"), "--circle-points", "9", "--seed", "4"]) == 0
    assert "circles.csv (54 points)" in capsys.readouterr().out
    data, circles = tmp_path / "sim" / "calibration.csv", tmp_path / "sim" / "circles.csv"
    assert main(["calibrate", str(data), "--out", str(tmp_path / "plain"), "--model", "geometric"]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(data), "--out", str(tmp_path / "axes"), "--model", "geometric",
                 "--circles", str(circles)]) == 0
    out = capsys.readouterr().out
    assert f"initial estimate: circle point analysis of {circles}" in out
    assert "axes of q1, q2, q3, q4, q5" in out  # the TA-40's tool point is on joint 6's axis
    plain, axes = (CalibrationRecord.read(tmp_path / name) for name in ("plain", "axes"))
    assert [e.name for e in axes.estimates] == [e.name for e in plain.estimates]
    np.testing.assert_allclose([e.value for e in axes.estimates], [e.value for e in plain.estimates],
                               atol=1e-6)
    reports = [json.loads((tmp_path / name / "report.json").read_text()) for name in ("plain", "axes")]
    assert reports[1]["converged"] and reports[1]["iterations"] <= reports[0]["iterations"]
    assert reports[0]["initial_estimate"] == {"kind": "nominal"}
    started = reports[1]["initial_estimate"]
    assert started["kind"] == "axes" and started["circles"] == str(circles)
    assert started["joints"] == ["q1", "q2", "q3", "q4", "q5"] and started["without_circle"] == ["q6"]
    assert axes.initial.circle_rms_mm == started["circle_rms_mm"] < 1.0
    assert main(["report", str(tmp_path / "axes")]) == 0
    page = (tmp_path / "axes" / "report" / "report.html").read_text()
    assert f"circle point analysis of {circles}" in page


def test_calibrate_initial_axes_refuses_what_it_cannot_use(tmp_path, capsys):
    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=40, n_heldout=1, seed=5, circle_points=9)
    write_measurements(tmp_path / "calib.csv", ex.calibration)
    write_measurements(tmp_path / "circles.csv", ex.circles)
    # random poses hold no circle
    assert main(["calibrate", str(tmp_path / "calib.csv"), "--initial", "axes",
                 "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "no circle" in err and err.count(str(tmp_path / "calib.csv")) == 1
    # a circle file of another arm (five joint columns)
    rows = read_measurements(tmp_path / "circles.csv", 6)
    write_measurements(tmp_path / "five.csv", MeasurementSet(rows.q_rad[:, :5], rows.positions_mm))
    assert main(["calibrate", str(tmp_path / "calib.csv"), "--circles", str(tmp_path / "five.csv"),
                 "--out", str(tmp_path / "b")]) == 2
    assert "five.csv" in capsys.readouterr().err
    # reflectors: their offsets need a start the circles do not give
    from identification.simulation import simulate_reflectors

    reflectors = simulate_reflectors(em, np.array([[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0]]), n_poses=40,
                                     n_heldout=1, seed=1)
    write_measurements(tmp_path / "reflectors.csv", reflectors.calibration)
    assert main(["calibrate", str(tmp_path / "reflectors.csv"), "--circles", str(tmp_path / "circles.csv"),
                 "--out", str(tmp_path / "c")]) == 2
    assert "point and pose measurements" in capsys.readouterr().err
    for name in "abc":
        assert not (tmp_path / name).exists()


def test_circles_from_another_instrument_position_are_not_used_and_circles_in_cm_are_refused():
    """The circles pass the data's checks (a unit is named), and a start farther from the data
    than the registered nominal arm (the tracker moved between the sessions) is not used."""
    from identification.estimation import Registration
    from ta40_pin.errors import CalibrationError

    em, ex = _far_from_nominal(1)
    moved = Registration(pin.exp3(np.array([0.0, 0.0, 0.8])), np.array([900.0, -400.0, 50.0]))
    elsewhere = MeasurementSet(ex.circles.q_rad, moved.apply(ex.circles.positions_mm), "<moved circles>")
    plain = calibrate_measurements(em.robot, ex.calibration, model="geometric")
    started = calibrate_measurements(em.robot, ex.calibration, model="geometric", circles=elsewhere)
    assert started.initial is None
    assert any("<moved circles>" in w and "not used as the start" in w for w in started.warnings)
    np.testing.assert_allclose(started.result.x, plain.result.x, atol=1e-9)
    used = calibrate_measurements(em.robot, ex.calibration, model="geometric", circles=ex.circles)
    assert used.initial is not None and used.initial.data_rms_mm < 0.1 * used.initial.nominal_rms_mm
    in_cm = MeasurementSet(ex.circles.q_rad, ex.circles.positions_mm / 10.0, "<circles in cm>")
    with pytest.raises(CalibrationError, match=r"<circles in cm>.*--length-unit cm"):
        calibrate_measurements(em.robot, ex.calibration, model="geometric", circles=in_cm)
