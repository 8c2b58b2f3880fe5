"""Parameters a data set cannot determine: kept at nominal, named, and blamed on the right cause."""

from __future__ import annotations

import numpy as np
import pytest

from identification.determinability import undetermined_parameters
from identification.estimation import calibrate
from identification.kinematic_errors import ErrorModel
from identification.redundancy import IdentifiableSet, analytical_elimination
from identification.reference import plain_fit
from identification.simulation import simulate
from identification.workflow import UnobservableError, calibrate_measurements, load_robot
from ta40_pin.robots import load_robot_by_name


def _rms(predicted, measured):
    return float(np.sqrt(np.mean(np.sum((predicted - measured) ** 2, axis=1))))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ta40", "panda"])
def test_a_torso_that_hardly_moves_is_named_and_its_parameters_kept_at_nominal(name):
    """Joint 1 spread over 1e-4 rad (a 7R torso): the default fits, blames joint 1, and
    predicts held-out poses as well as a plain complete least-squares fit."""
    robot = load_robot_by_name(name)
    robot = load_robot(robot.urdf, robot.tool_frame) if name != "ta40" else load_robot()
    em = ErrorModel(robot)
    ex = simulate(em, n_poses=100, n_heldout=300, noise_mm=0.05, seed=3, frozen_joints={0: 1e-4})
    calibration = calibrate_measurements(robot, ex.calibration, model="geometric")
    assert calibration.result.converged and calibration.fixed
    assert {u.cause for u in calibration.undetermined} == {"joint"}
    assert all("(q1) moves by only" in u.reason for u in calibration.undetermined)
    assert any("kept at nominal" in w and "measure with it moving" in w for w in calibration.warnings)
    assert np.all(np.isfinite(calibration.result.std))
    ours = _rms(calibration.result.predict_mm(ex.heldout.q_rad), ex.heldout.positions_mm)
    ref = plain_fit(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    assert ours <= 1.01 * _rms(ref.predict_mm(ex.heldout.q_rad), ex.heldout.positions_mm)
    with pytest.raises(UnobservableError, match=r"cannot determine .*q1\) moves by only"):
        calibrate_measurements(robot, ex.calibration, strict=True, model="geometric")


def test_a_redundant_parameter_left_in_is_called_structural_and_the_fit_still_converges():
    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=60, n_heldout=100, noise_mm=0.05, seed=2)
    everything = IdentifiableSet(tuple(em.names), tuple(range(em.n_parameters)), (), "position", "all")
    flagged = undetermined_parameters(em, everything, ex.calibration.q_rad, ex.calibration.positions_mm)
    assert len(flagged) == em.n_parameters - analytical_elimination(em).count
    assert {u.cause for u in flagged} == {"structural"}
    assert all("measure more varied poses" not in u.reason for u in flagged)
    full = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm, everything)
    reduced = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    assert full.converged
    assert np.isinf(full.std).any() and not np.isinf(reduced.std).any()
    # The same fit up to the on-axis rule, which is first order: micrometres at these errors.
    gap = full.predict_mm(ex.heldout.q_rad) - reduced.predict_mm(ex.heldout.q_rad)
    assert np.abs(gap).max() < 0.2 * ex.noise_mm


def test_the_wrist_centre_as_tool_is_structural_not_the_poses_fault():
    """TA-40 tool frame5 (the wrist centre, on the axes of joints 4 and 5): rules and rank
    agree at 19, so a calibration neither refuses nor asks for more varied poses."""
    robot = load_robot(None, "frame5")
    em = ErrorModel(robot)
    assert analytical_elimination(em).count == 19
    ex = simulate(em, n_poses=80, n_heldout=1, noise_mm=0.05, seed=1)
    calibration = calibrate_measurements(robot, ex.calibration, model="geometric")
    assert calibration.undetermined == () and calibration.result.identifiable.count == 19
    assert not any("varied poses" in w for w in calibration.warnings)


def test_too_few_poses_with_no_joint_to_blame_say_so():
    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=8, n_heldout=1, noise_mm=0.05, seed=0)  # 24 equations, 25 parameters
    flagged = undetermined_parameters(em, analytical_elimination(em), ex.calibration.q_rad)
    assert flagged and {u.cause for u in flagged} == {"poses"}
    assert all("these 8 poses are too few or too alike" in u.reason for u in flagged)


def test_well_spread_poses_leave_nothing_undetermined():
    for name in ("ta40", "ur5", "panda"):
        robot = load_robot_by_name(name)
        em = ErrorModel(robot)
        ex = simulate(em, n_poses=60, n_heldout=1, noise_mm=0.05, seed=0)
        assert undetermined_parameters(em, analytical_elimination(em), ex.calibration.q_rad,
                                       ex.calibration.positions_mm) == ()


def test_the_noise_levels_factor_stands_for_the_design_jacobians_for_unit_weight_points():
    """The noise-free test reuses the factor of the noise level's Jacobian (registered,
    instrument frame) for a point with unit weights: it has the design Jacobian's J^T J,
    and the same parameters come out undetermined as with the design Jacobian's own factor,
    on data with a joint that hardly moves (several flagged) and on well spread data."""
    from identification.determinability import (
        _design_factor,
        _jacobian,
        _noise_level,
        _undetermined,
        plausible_error_bounds,
    )
    from identification.instruments import PointMeasurement
    from identification.linalg import r_factor

    em = ErrorModel(load_robot())
    model = PointMeasurement()
    for frozen in ({1: 1e-4}, {}):
        ex = simulate(em, n_poses=60, n_heldout=1, noise_mm=0.05, seed=4, frozen_joints=frozen)
        data = ex.calibration
        identifiable = analytical_elimination(em, model)
        level = _noise_level(em, model, data, identifiable)
        sigma, linearized = level.sigma(), level.factor
        recomputed = r_factor(_jacobian(em, identifiable, data.q_rad, None, model))
        assert _design_factor(em, identifiable, data.q_rad, None, model, linearized) is linearized
        gram, reference = linearized.T @ linearized, recomputed.T @ recomputed
        np.testing.assert_allclose(gram, reference, rtol=0, atol=1e-9 * np.abs(reference).max())
        layout, bounds = em.layout.subset(identifiable.indices), plausible_error_bounds(em)
        shared = _undetermined(linearized, layout, sigma, bounds)
        assert shared == _undetermined(recomputed, layout, sigma, bounds)
        assert bool(shared) == bool(frozen)


def test_a_measurement_model_derived_from_the_point_gets_its_own_design_factor():
    """The reuse is for the plain point model only: a subclass (its own linearisation, as
    the architecture example's tracker) or a point with a noise model gets the design
    Jacobian's factor, computed afresh."""
    from identification.determinability import _design_factor, _jacobian
    from identification.instruments import PointMeasurement
    from identification.linalg import r_factor

    class Derived(PointMeasurement):
        pass

    em = ErrorModel(load_robot())
    identifiable = analytical_elimination(em, PointMeasurement())
    q = em.random_configurations(30, seed=2)
    stand_in = np.eye(identifiable.count)
    fresh = r_factor(_jacobian(em, identifiable, q, None, PointMeasurement()))
    assert _design_factor(em, identifiable, q, None, PointMeasurement(), stand_in) is stand_in
    np.testing.assert_array_equal(_design_factor(em, identifiable, q, None, Derived(), stand_in), fresh)
    assert _design_factor(em, identifiable, q, None, PointMeasurement(), None) is not stand_in


@pytest.mark.parametrize("noise", [None, "tracker"])
def test_a_fit_from_the_determinability_tests_linearisation_is_the_fit_from_nominal_to_the_bit(noise,
                                                                                             monkeypatch):
    """fit_data given the noise-level test's linearisation at the registered nominal arm (its
    registration and first evaluation, not computed again) returns the same fit, bit for bit,
    as without it: for the same columns (the evaluation reused), for fewer columns (only the
    registration reused), and for a whitened point (a tracker's noise model)."""
    from identification.determinability import determinability
    from identification.estimation import fit_data
    from identification.instruments import PointMeasurement, TrackerNoise

    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=300, n_heldout=1, noise_mm=0.05, seed=5)
    model = PointMeasurement() if noise is None else PointMeasurement(noise=TrackerNoise())
    identifiable = analytical_elimination(em, model)
    found = determinability(em, identifiable, ex.calibration.q_rad, ex.calibration, model)
    assert found.undetermined == () and found.nominal is not None
    assert found.nominal.columns == identifiable.indices
    calls = []
    linearize = PointMeasurement.linearize
    monkeypatch.setattr(PointMeasurement, "linearize", lambda *a, **k: calls.append(1) or linearize(*a, **k))
    for kept, saved in ((identifiable, 1), (identifiable.without([identifiable.names[3]], "a test"), 0)):
        plain, plain_jac = fit_data(em, ex.calibration, model, kept)
        evaluations = len(calls)
        shared, shared_jac = fit_data(em, ex.calibration, model, kept, nominal=found.nominal)
        assert len(calls) - evaluations == evaluations - saved  # one pose block: a call per evaluation
        calls.clear()
        assert np.array_equal(shared_jac, plain_jac) and shared.iterations == plain.iterations
        for name in ("x", "std", "covariance", "residuals", "instrument", "singular_values"):
            assert np.array_equal(getattr(shared, name), getattr(plain, name)), name
        assert np.array_equal(shared.registration.rotation, plain.registration.rotation)
        assert np.array_equal(shared.registration.translation_mm, plain.registration.translation_mm)


@pytest.mark.parametrize("rows", ["fewer", "pose"])
def test_a_nominal_linearisation_of_other_rows_is_refused_naming_it(rows):
    """fit_data's ``nominal`` is the linearisation of the rows it fits: one of other rows (fewer
    of them, or a point's rows given to a pose fit) is refused, naming it, not taken as the
    fit's first evaluation."""
    from identification.determinability import determinability
    from identification.estimation import fit_data
    from identification.instruments import PointMeasurement, PoseMeasurement
    from ta40_pin.errors import InputShapeError

    em = ErrorModel(load_robot())
    ex = simulate(em, n_poses=60, n_heldout=1, seed=5, measurement="pose")
    point = PointMeasurement()
    identifiable = analytical_elimination(em, point)
    found = determinability(em, identifiable, ex.calibration.q_rad, ex.calibration, point)
    data, model = ((ex.calibration.subset(np.arange(50)), point) if rows == "fewer"
                   else (ex.calibration, PoseMeasurement()))
    with pytest.raises(InputShapeError, match="nominal"):
        fit_data(em, data, model, analytical_elimination(em, model), nominal=found.nominal)


def test_the_noise_levels_bound_gives_the_same_parameters_as_the_noise_level_itself():
    """The noise-level test skips the hat blocks when an upper bound of sigma_hat flags nothing
    (module docstring, *the bound*): the bound is above sigma_hat, close to it with many poses,
    and determinability names the same parameters as the test at sigma_hat itself, on twins
    with well spread poses, with a joint that hardly moves, with few poses, and on the real UR5."""
    from identification.data import read_measurements
    from identification.determinability import (
        _design_factor,
        _noise_level,
        _undetermined,
        determinability,
        plausible_error_bounds,
    )
    from identification.instruments import PointMeasurement
    from tests.conftest import UR5_DATA

    ta40 = ErrorModel(load_robot())
    ur5 = ErrorModel(load_robot(UR5_DATA / "robot.urdf"))
    twins = ((3000, 0.05, 0, {}), (300, 0.5, 1, {}), (200, 0.05, 2, {1: 1e-4}), (12, 0.05, 3, {}))
    cases = [(ta40, simulate(ta40, n_poses=n, n_heldout=1, noise_mm=noise, seed=seed,
                             frozen_joints=frozen).calibration) for n, noise, seed, frozen in twins]
    cases.append((ur5, read_measurements(UR5_DATA / "calib.csv", 6)))
    model, flagged = PointMeasurement(), []
    for em, data in cases:
        identifiable = analytical_elimination(em, model)
        level = _noise_level(em, model, data, identifiable)
        sigma, bound = level.sigma(), level.sigma_bound()
        assert sigma <= bound
        if len(data) >= 3000:  # 3 N rows for 25 columns: the bound 12% above it; 0.3% at 100,000
            assert bound <= 1.2 * sigma
        layout, limits = em.layout.subset(identifiable.indices), plausible_error_bounds(em)
        factor = _design_factor(em, identifiable, data.q_rad, None, model, level.factor)
        at_sigma = _undetermined(factor, layout, sigma, limits)
        found = determinability(em, identifiable, data.q_rad, data, model).undetermined
        assert [u.parameter for u in found] == at_sigma, len(data)
        flagged.append(bool(at_sigma))
    assert flagged == [False, False, True, False, False], flagged  # both ways through the test
