"""The Gaussian process over the physical model's residual (``<model>+gp``).

Independent checks: scikit-learn's own prediction against the numpy evaluation that
model.json's values feed; a GP with a tiny noise interpolating its data; the real UR5
against the published hybrid (Jacobi 2025: 0.1549 mm mean on test.csv) and against
conftest's plain least-squares reference on valid.csv; simulated geometric arms, where
the residual is noise and the GP must never be chosen.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.calibrated_model import CalibratedModel
from identification.data import MeasurementSet, read_measurements
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.terms.residual_gp import ResidualGP, fit_residual_gp, matern52
from identification.validation import validate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.errors import CalibrationError

from .conftest import UR5_DATA

PUBLISHED_MEAN_MM = 0.1549
"""Jacobi (2025): MDH + attention-based graph network, mean |error| on the UR5's test.csv."""
ISSUE_TEST_MEAN_MM = 0.080
"""Issue 18's target for the same figure, calibrated on calib.csv + valid.csv."""


def _smooth_residual(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """q (n, 6) rad and a smooth residual of q1 and q3 (n, 3) mm, with 0.01 mm noise."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, (n, 6))
    clean = 0.1 * np.column_stack([np.sin(3 * q[:, 0]), np.cos(2 * q[:, 2]), q[:, 0] * q[:, 2]])
    return q, clean + rng.normal(0.0, 0.01, clean.shape)


def test_the_stored_gp_predicts_as_scikit_learn_does():
    """Mean and latent variance from the stored values (numpy) equal scikit-learn's
    GaussianProcessRegressor with the same kernel, conditioned on the same rows."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    q, r = _smooth_residual(120, 0)
    gp = fit_residual_gp(q, r)
    kernel = (ConstantKernel(gp.signal_std_mm**2, "fixed") * Matern(gp.length_scales_rad, "fixed", nu=2.5)
              + WhiteKernel(gp.noise_std_mm**2, "fixed"))
    reference = GaussianProcessRegressor(kernel, optimizer=None).fit(q, r)
    q_new = np.random.default_rng(1).uniform(-1.5, 1.5, (40, 6))
    mean, std = reference.predict(q_new, return_std=True)
    assert np.abs(gp.mean_mm(q_new) - mean).max() < 1e-9
    latent = std[:, 0] ** 2 - gp.noise_std_mm**2  # sklearn's std includes the white noise
    assert np.abs(gp.variance_mm2(q_new) - latent).max() < 1e-9 * gp.signal_std_mm**2
    assert np.abs(gp.mean_mm(q_new)[:, :1] - 0.1 * np.sin(3 * q_new[:, :1])).mean() < 0.05


LBFGS_FTOL = 1e7 * np.finfo(float).eps
"""scipy's L-BFGS-B stopping rule (its default ftol, factr 1e7 times machine epsilon): it stops
after a step that lowered the objective F by at most this times max(|F|, 1). It may stop by its
projected-gradient rule instead (one of the four cases below does, after 15 iterations), where
this bound is a margin measured to hold, not a theorem."""
STEPS_APART_RTOL = 5e-3
"""How far apart (relative) the hyperparameters of two searches may be. On the cases below
(scipy 1.17), scikit-learn's search stopped one step earlier would be at most 4.4e-4 from its
optimum (its likelihood within the stopping rule's reduction, :data:`LBFGS_FTOL`), two steps
earlier 3.6e-3; a hyperparameter at its bound is the bound in both."""


@pytest.mark.parametrize(("n", "n_joints", "noise_std_mm"), [(120, 6, None), (400, 6, None), (60, 1, None),
                                                          (150, 3, 0.01)])
def test_the_hyperparameters_are_scikit_learns(n, n_joints, noise_std_mm):
    """The numpy marginal-likelihood fit (no scikit-learn import, issue 22) finds scikit-learn's
    GaussianProcessRegressor's optimum: same start, bounds and L-BFGS-B call. Its likelihood is
    scikit-learn's at scikit-learn's optimum (to 1e-9; to round-off at random points in
    test_the_likelihood_and_its_gradient_are_scikit_learns_to_round_off), its optimum no worse
    than scikit-learn's by more than the last step L-BFGS-B stops after can lower it, and its
    hyperparameters scikit-learn's within :data:`STEPS_APART_RTOL`. Not to the last digits (4e-12
    here): on another BLAS the round-off differs and either search may stop a step apart."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    from identification.terms import residual_gp as G

    q, r = _smooth_residual(n, n)
    q = q[:, :n_joints]
    sample = G._sample(n, G.ML_MAX_ROWS, np.random.default_rng(7))
    variance = float(np.mean(r * r))
    start = np.clip(np.ptp(q, axis=0) / 5.0, 0.05, 10.0)
    white = (WhiteKernel(variance / 2, (variance * 1e-6, variance * 10)) if noise_std_mm is None
             else WhiteKernel(noise_std_mm**2, "fixed"))
    kernel = ConstantKernel(variance / 2, (variance * 1e-4, variance * 1e2)) * Matern(
        start, G.LENGTH_BOUNDS_RAD, nu=2.5) + white
    reference = GaussianProcessRegressor(kernel, alpha=G.JITTER_MM2, optimizer=G._lbfgs)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=ConvergenceWarning)
        fitted = reference.fit(q[sample], r[sample]).kernel_
    found = G._maximum_likelihood(q[sample], r[sample], q, r, noise_std_mm)
    fixed_noise = None if noise_std_mm is None else noise_std_mm**2
    objective = G._NegativeLogLikelihood(q[sample], r[sample], fixed_noise)
    theirs = objective(fitted.theta)[0]  # theta: log(s^2, l_1 .. l_d[, n^2]), both
    assert theirs == pytest.approx(-reference.log_marginal_likelihood_value_, rel=1e-9, abs=0)
    ours = objective(np.log(np.r_[found[0], found[1], [found[2]] if fixed_noise is None else []]))[0]
    assert ours <= theirs + LBFGS_FTOL * max(abs(theirs), 1.0)
    expected = (float(fitted.k1.k1.constant_value), np.atleast_1d(fitted.k1.k2.length_scale).astype(float),
                float(fitted.k2.noise_level))
    assert (found[0], found[2]) == pytest.approx((expected[0], expected[2]), rel=STEPS_APART_RTOL, abs=0)
    assert found[1] == pytest.approx(expected[1], rel=STEPS_APART_RTOL, abs=0)


def test_a_gp_with_a_tiny_noise_reproduces_its_data():
    q, r = _smooth_residual(80, 2)
    gp = fit_residual_gp(q, r, noise_std_mm=1e-5)
    assert np.abs(gp.mean_mm(q) - r).max() < 1e-4
    assert gp.variance_mm2(q).max() < 1e-8


def test_the_length_scales_show_which_joints_carry_the_residual():
    q, r = _smooth_residual(150, 3)
    scales = fit_residual_gp(q, r).length_scales_rad
    assert max(scales[[0, 2]]) < 5.0 < min(scales[[1, 3, 4, 5]]), scales


def test_the_kernel_is_matern_five_halves():
    """Rasmussen & Williams eq. 4.17 at one distance, by hand."""
    a, b = np.zeros((1, 2)), np.array([[0.3, 0.4]])
    d = np.sqrt(5.0) * 0.5  # |b - a| = 0.5 rad, length 1 rad
    expected = 4.0 * (1 + d + d * d / 3) * np.exp(-d)
    assert matern52(a, b, np.ones(2), 2.0)[0, 0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("content, fragment", [
    ({"kernel": "rbf", "frame": "base"}, "must be {kernel: 'matern52'"),
    ({"kernel": "matern52", "frame": "base", "inputs_rad": [[0.0] * 5]}, "inputs_rad must be N x 6"),
])
def test_a_bad_residual_gp_entry_is_named(content, fragment):
    with pytest.raises(CalibrationError, match=fragment.replace("{", r"\{")):
        ResidualGP.from_json(content, 6)


@pytest.mark.parametrize("name, n_poses, seed", [("ta40", 100, 0), ("ta40", 100, 1), ("ta40", 100, 2),
                                                 ("ur5", 500, 1), ("panda", 500, 0)])
def test_auto_never_chooses_the_gp_on_a_geometric_arm(name, n_poses, seed):
    """The residual of a geometric arm's geometric fit is noise: the GP is cross-validated
    and does not pay (measured: its CV RMS is 0.03 to 2 standard errors above the
    geometric model's on these arms and more seeds)."""
    from ta40_pin.robots import load_robot_by_name

    robot = load_robot() if name == "ta40" else load_robot_by_name(name)
    twin = simulate(ErrorModel(robot), n_poses=n_poses, n_heldout=10, seed=seed)
    selection = calibrate_measurements(robot, twin.calibration, model="auto").selection
    assert selection is not None
    gp = [c for c in selection.candidates if c.name.endswith("+gp")]
    assert len(gp) == 1 and not gp[0].skipped and np.isfinite(gp[0].cv_rms), selection.candidates
    assert not selection.chosen.endswith("+gp"), selection


def test_auto_chooses_the_gp_for_an_error_no_joint_term_models():
    """A TA-40 whose joint 1 turns by 5 mrad per rad of joint 4 (a coupling no model has):
    the GP is chosen, and predicts the held-out poses better than its base."""
    robot = load_robot()
    em = ErrorModel(robot)
    twin = simulate(em, n_poses=150, n_heldout=100, seed=4)

    def measured(q: np.ndarray, seed: int) -> MeasurementSet:
        bent = q.copy()
        bent[:, 0] += 5e-3 * q[:, 3]
        exact = twin.instrument.apply(em.positions_mm(twin.true_x, bent))
        noise = np.random.default_rng(seed).normal(0.0, 0.05, exact.shape)
        return MeasurementSet(q, exact + noise, "<coupled>")

    calib, heldout = measured(twin.calibration.q_rad, 1), measured(twin.heldout.q_rad, 2)
    calibration = calibrate_measurements(robot, calib, model="auto")
    assert calibration.selection is not None and calibration.selection.chosen.endswith("+gp")
    assert calibration.residual_gp is not None
    record = CalibrationRecord.from_calibration(robot, calibration)
    check = validate(record, heldout)
    physical = CalibratedModel.from_result(calibration.result)
    physical_rms = rms(physical.positions_mm(heldout.q_rad) - heldout.positions_mm)
    assert check.model == calibration.selection.chosen
    assert check.after["rms_mm"] < 0.8 * physical_rms, (check.after, physical_rms)


@pytest.fixture(scope="module")
def ur5():
    robot = load_robot(UR5_DATA / "robot.urdf")
    sets = {name: read_measurements(UR5_DATA / f"{name}.csv", 6) for name in ("calib", "valid", "test")}
    return robot, sets


@pytest.fixture(scope="module")
def ur5_on_calib(ur5):
    robot, sets = ur5
    return calibrate_measurements(robot, sets["calib"], model="auto")


def test_the_ur5_calibrates_with_the_gp_ten_percent_below_the_best_geometric_fit(ur5, ur5_on_calib,
                                                                                ur5_plain_rms_mm):
    """Held out on valid.csv, against conftest's plain least-squares geometric reference."""
    robot, sets = ur5
    assert ur5_on_calib.selection is not None and ur5_on_calib.selection.chosen == "harmonic+gp"
    check = validate(CalibrationRecord.from_calibration(robot, ur5_on_calib), sets["valid"])
    assert check.model == "harmonic+gp"
    assert check.after["rms_mm"] < 0.9 * ur5_plain_rms_mm, (check.after, ur5_plain_rms_mm)


def test_the_ur5_test_poses_beat_the_published_hybrid(ur5):
    """Calibrated on calib.csv + valid.csv (1000 grid poses), the 20 random test poses."""
    robot, sets = ur5
    calib, valid = sets["calib"], sets["valid"]
    both = MeasurementSet(np.vstack([calib.q_rad, valid.q_rad]),
                          np.vstack([calib.positions_mm, valid.positions_mm]), "<calib+valid>")
    record = CalibrationRecord.from_calibration(robot, calibrate_measurements(robot, both, model="auto"))
    model = CalibratedModel.from_text(record.model_json, robot)
    errors = np.linalg.norm(model.positions_mm(sets["test"].q_rad) - sets["test"].positions_mm, axis=1)
    assert model.name == "harmonic+gp"
    assert errors.mean() <= ISSUE_TEST_MEAN_MM < PUBLISHED_MEAN_MM, errors.mean()


def test_model_json_round_trips_the_gp_and_its_predictions(ur5, ur5_on_calib, tmp_path):
    robot, sets = ur5
    record = CalibrationRecord.from_calibration(robot, ur5_on_calib)
    record.write(tmp_path / "out")
    content = json.loads((tmp_path / "out" / "model.json").read_text())
    assert content["schema_version"] == 4 and content["model"] == "harmonic+gp"
    loaded = CalibratedModel.load(tmp_path / "out")
    in_memory = CalibratedModel.from_result(ur5_on_calib.result, "harmonic+gp",
                                            residual_gp=ur5_on_calib.residual_gp)
    q = sets["test"].q_rad
    assert np.abs(loaded.positions_mm(q) - in_memory.positions_mm(q)).max() < 1e-9
    assert np.abs(loaded.position_std_mm(q) - in_memory.position_std_mm(q)).max() < 1e-9
    physical = CalibratedModel.from_result(ur5_on_calib.result)
    assert 0.005 < np.abs(loaded.positions_mm(q) - physical.positions_mm(q)).max() < 0.5  # the GP acts


def test_an_older_model_json_without_a_gp_still_reads(ur5, ur5_on_calib):
    robot, sets = ur5
    content = json.loads(CalibrationRecord.from_calibration(robot, ur5_on_calib).model_json)
    content.update(schema_version=3, model="harmonic")
    del content["residual_gp"]
    old = CalibratedModel.from_json(content, lambda urdf, tool: robot, UR5_DATA / "model.json")
    physical = CalibratedModel.from_result(ur5_on_calib.result)
    q = sets["test"].q_rad
    assert old.residual_gp is None and np.abs(old.positions_mm(q) - physical.positions_mm(q)).max() < 1e-9


def test_the_std_grows_away_from_the_calibration_poses(ur5, ur5_on_calib):
    """At a training pose the GP is known to its noise; 3 rad away on every joint, it is
    back to its prior: the position std is larger there, and near sqrt(3) s."""
    robot, sets = ur5
    model = CalibratedModel.from_result(ur5_on_calib.result, "harmonic+gp",
                                        residual_gp=ur5_on_calib.residual_gp)
    gp = ur5_on_calib.residual_gp
    q_near = sets["calib"].q_rad[:5]
    q_far = q_near + 3.0
    near, far = model.position_std_mm(q_near), model.position_std_mm(q_far)
    assert np.all(far > 1.5 * near), (near, far)
    physical = CalibratedModel.from_result(ur5_on_calib.result).position_std_mm(q_far)
    assert np.allclose(far**2 - physical**2, 3 * gp.signal_std_mm**2, rtol=0.1)


def test_the_gp_leaves_less_scatter_and_predicts_the_measured_error(ur5, ur5_on_calib):
    """With the GP, a held-out point's expected distance sqrt(3 scatter^2 + std^2) is the
    measured RMS on valid.csv within 0.8-1.25x (the issue's band), and the scatter is
    below the physical fit's sigma."""
    robot, sets = ur5
    model = CalibratedModel.from_result(ur5_on_calib.result, "harmonic+gp",
                                        residual_gp=ur5_on_calib.residual_gp)
    assert model.measured_scatter_mm is not None and model.sigma_mm is not None
    assert model.measured_scatter_mm < 0.9 * model.sigma_mm
    valid = sets["valid"]
    expected = np.sqrt(3 * model.measured_scatter_mm**2 + np.mean(model.position_std_mm(valid.q_rad) ** 2))
    measured = rms(model.positions_mm(valid.q_rad) - valid.positions_mm)
    assert 0.8 < expected / measured < 1.25, (expected, measured)


def _sagging_ur5_fit(n_poses: int, seed: int):
    """A simulated UR5 sagging 0.5 mm, its geometric fit and five folds: what gp_candidate takes."""
    from identification.estimation import fit_data
    from identification.folds import cv_folds
    from identification.instruments import PointMeasurement
    from identification.redundancy import analytical_elimination
    from identification.terms.selection import identifiable_for
    from ta40_pin.robots import load_robot_by_name

    em, point = ErrorModel(load_robot_by_name("ur5")), PointMeasurement()
    data = simulate(em, n_poses=n_poses, n_heldout=1, seed=seed, deflection_mm=0.5).calibration
    identifiable = identifiable_for(em, analytical_elimination(em, point), data, point)
    result, jac = fit_data(em, data, point, identifiable)
    return em, data, point, identifiable, result, jac, cv_folds(len(data), 5, seed=0)


def test_the_gp_cross_validation_matches_refitting_every_fold():
    """Each fold: the physical model refitted on the training rows (not the linearised step),
    a GP fitted on their residuals in the base frame (not the instrument's: the kernel is
    the same for x, y, z, so the frame must not matter), the held-out RMS after both."""
    from identification.estimation import fit_data
    from identification.terms.gp_candidate import gp_candidate
    from identification.terms.selection import Candidate

    em, data, point, identifiable, result, jac, folds = _sagging_ur5_fit(n_poses=80, seed=2)
    gp = gp_candidate(Candidate("geometric", 1, 0.0, 0.0), result, jac, data, point, folds, seed=0)
    refits = []
    for test in folds:
        train = data.subset(np.setdiff1d(np.arange(len(data)), test))
        fold, _ = fit_data(em, train, point, identifiable)
        rotation = fold.registration.rotation
        residual_base = (train.positions_mm - fold.predict_mm(train.q_rad)) @ rotation
        correction = fit_residual_gp(train.q_rad, residual_base).mean_mm(data.q_rad[test]) @ rotation.T
        refits.append(rms(fold.predict_mm(data.q_rad[test]) + correction - data.positions_mm[test]))
    assert np.allclose(gp.fold_rms, refits, rtol=1e-2), (gp.fold_rms, refits)


def test_a_model_json_with_a_broken_gp_names_the_key(ur5, ur5_on_calib):
    from identification.calibrated_model import ModelFileError

    robot, _ = ur5
    content = json.loads(CalibrationRecord.from_calibration(robot, ur5_on_calib).model_json)
    content["residual_gp"]["alpha_per_mm"] = content["residual_gp"]["alpha_per_mm"][:-1]
    with pytest.raises(ModelFileError) as caught:
        CalibratedModel.from_json(content, lambda urdf, tool: robot, UR5_DATA / "model.json")
    assert caught.value.key == "residual_gp" and "alpha_per_mm N x 3" in str(caught.value)


def test_a_gp_model_asked_for_pose_readings_says_it_models_tool_points():
    robot = load_robot()
    experiment = simulate(ErrorModel(robot), 40, 1, seed=2, measurement="pose")
    with pytest.raises(CalibrationError, match="models tool points: measure x,y,z or choose 'geometric'"):
        calibrate_measurements(robot, experiment.calibration, model="geometric+gp")


def test_auto_on_pose_readings_logs_why_the_gp_was_not_cross_validated(caplog):
    """The GP candidate skipped on pose readings is logged with its reason, not as "CV RMS nan"."""
    robot = load_robot()
    experiment = simulate(ErrorModel(robot), 60, 1, seed=2, measurement="pose")
    with caplog.at_level("INFO", logger="identification.terms.selection"):
        calibrate_measurements(robot, experiment.calibration, model="auto")
    gp_lines = [r.getMessage() for r in caplog.records if "+gp" in r.getMessage()]
    assert len(gp_lines) == 1 and "not cross-validated: the residual GP models tool points" in gp_lines[0]


@pytest.mark.parametrize("n_joints", [1, 2, 6, 7, 8, 9])
def test_the_kernel_summed_joint_by_joint_equals_the_broadcast_sum_to_the_bit(n_joints):
    """matern52's d^2 accumulated joint by joint (issue 22: a quarter of the time) is numpy's
    np.sum over the joints exactly, so model.json and every prediction are unchanged."""
    rng = np.random.default_rng(n_joints)
    a, b = rng.uniform(-2, 2, (70, n_joints)), rng.uniform(-2, 2, (50, n_joints))
    scales = rng.uniform(0.1, 3.0, n_joints)
    diff = (a[:, None, :] - b[None, :, :]) / scales
    d = np.sqrt(5.0 * np.sum(diff * diff, axis=2))
    assert np.array_equal(matern52(a, b, scales, 0.3), 0.3**2 * (1.0 + d + d * d / 3.0) * np.exp(-d))


@pytest.mark.parametrize(("n_joints", "noise_std_mm"), [(1, None), (2, None), (6, None), (6, 0.01), (7, None),
                                                     (9, None)])
def test_the_likelihood_and_its_gradient_are_scikit_learns_to_round_off(n_joints, noise_std_mm):
    """The marginal likelihood's trace terms come from one matrix alpha alpha^T - m K^-1 per
    step (issue 22: a quarter of the time of scikit-learn's (N, N, m) and (N, N, len(theta))
    contraction): the value and gradient are scikit-learn's to round-off, on random cases."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    from identification.terms import residual_gp as G

    rng = np.random.default_rng(n_joints)
    q = rng.uniform(-1.0, 1.0, (90, n_joints))
    r = rng.normal(0.0, 0.1, (90, 3))  # a residual of no joint in particular: value and gradient only
    fixed = None if noise_std_mm is None else noise_std_mm**2
    white = WhiteKernel(1e-4) if fixed is None else WhiteKernel(fixed, "fixed")
    kernel = ConstantKernel(1.0) * Matern(np.ones(n_joints) if n_joints > 1 else 1.0, nu=2.5) + white
    reference = GaussianProcessRegressor(kernel, alpha=G.JITTER_MM2, optimizer=None).fit(q, r)
    objective = G._NegativeLogLikelihood(q, r, fixed)
    for _ in range(4):
        noise = [rng.uniform(1e-5, 1e-2)] if fixed is None else []
        theta = np.log(np.concatenate([[rng.uniform(1e-3, 0.1)], rng.uniform(0.05, 5.0, n_joints), noise]))
        expected, expected_gradient = reference.log_marginal_likelihood(theta, eval_gradient=True)
        value, gradient = objective(theta)
        assert value == pytest.approx(-expected, rel=1e-11, abs=0)
        assert np.abs(gradient + expected_gradient).max() <= 1e-11 * np.abs(expected_gradient).max()


def test_predictions_in_chunks_are_the_whole_products_to_the_bit(monkeypatch):
    """The mean is made a chunk of poses at a time (issue 22: a million poses on 2,000
    inputs would be a 16 GB kernel), with the numbers of the one product."""
    from identification.terms import residual_gp as G

    monkeypatch.setattr(G, "PREDICT_CHUNK_ROWS", 64)
    q, r = _smooth_residual(300, 4)
    gp = fit_residual_gp(q, r)
    q_new = np.random.default_rng(5).uniform(-1.5, 1.5, (64 * 3 + 1, 6))
    assert len(G._row_chunks(len(q_new))) == 4
    k = matern52(q_new, gp.inputs_rad, gp.length_scales_rad, gp.signal_std_mm)
    assert np.array_equal(gp.mean_mm(q_new), k @ gp.alpha_per_mm)


def test_the_gp_folds_give_the_same_figures_in_one_thread_or_several(monkeypatch):
    """The GP's large folds run in threads (issue 22): the CV figures are those of the folds
    run one after the other, to the bit, whichever thread ran which fold."""
    from identification.terms import gp_candidate as C
    from identification.terms.selection import Candidate

    _, data, point, _, result, jac, folds = _sagging_ur5_fit(n_poses=120, seed=3)
    base = Candidate("geometric", 1, 0.0, 0.0)
    found = {"sequential": C.gp_candidate(base, result, jac, data, point, folds, seed=0)}
    monkeypatch.setattr(C, "THREADED_TRAIN_ROWS", 0)
    for threads in (1, 2, 5):
        monkeypatch.setattr(C, "FOLD_THREADS", threads)
        found[threads] = C.gp_candidate(base, result, jac, data, point, folds, seed=0)
    assert found["sequential"] == found[1] == found[2] == found[5] and np.isfinite(found[1].cv_rms)


@pytest.mark.parametrize("threaded", [False, True])
def test_the_callers_work_alongside_the_gp_folds_runs_once_beside_the_last_fold(monkeypatch, threaded):
    """gp_candidate's ``alongside`` (the final fit, issue 22) runs once in threads, beside the
    last fold: that fold waits for it (it would wait in vain, and fail, if ``alongside`` came
    after every fold); in one thread, not at all (select_model calls it after the GP's log
    line). The CV figures are those without it."""
    import threading

    from identification.terms import gp_candidate as C
    from identification.terms.selection import Candidate

    _, data, point, _, result, jac, folds = _sagging_ur5_fit(n_poses=120, seed=3)
    base = Candidate("geometric", 1, 0.0, 0.0)
    alone = C.gp_candidate(base, result, jac, data, point, folds, seed=0)
    if threaded:
        monkeypatch.setattr(C, "THREADED_TRAIN_ROWS", 0)
        monkeypatch.setattr(C, "FOLD_THREADS", 2)
    release, lock, started, seen = threading.Event(), threading.Lock(), [], []
    fit = C.fit_in_blas_scope

    def last_fold_waits(*args):
        with lock:
            started.append(1)
            last = len(started) == len(folds)
        if last and threaded:
            assert release.wait(30), "alongside did not run beside the last fold"
        return fit(*args)

    monkeypatch.setattr(C, "fit_in_blas_scope", last_fold_waits)
    found = C.gp_candidate(base, result, jac, data, point, folds, seed=0,
                           alongside=lambda: (seen.append(len(started)), release.set()))
    assert found == alone and len(folds) == 5
    assert (len(seen) == 1 and seen[0] >= 4) if threaded else seen == []


@pytest.mark.parametrize(("n", "n_joints"), [(1, 6), (255, 6), (257, 1), (600, 7), (520, 9)])
def test_the_symmetric_kernel_is_the_full_product_to_the_bit(n, n_joints):
    """symmetric_matern52 (issue 22: block by block up to the diagonal, mirrored) is
    matern52(x, x) exactly, so every GP's Cholesky factor and alpha are unchanged."""
    from identification.terms.residual_gp import symmetric_matern52

    rng = np.random.default_rng(n)
    x, scales = rng.uniform(-3, 3, (n, n_joints)), rng.uniform(0.01, 100.0, n_joints)
    assert np.array_equal(symmetric_matern52(x, scales, 0.2), matern52(x, x, scales, 0.2))


@pytest.mark.parametrize(("n_joints", "noise_std_mm"), [(1, None), (6, None), (6, 0.01), (9, None)])
def test_the_likelihood_reused_between_steps_is_a_fresh_one_to_the_bit(n_joints, noise_std_mm):
    """The search keeps what does not change with theta from step to step (issue 22): each
    step's value and gradient are those of a fresh objective exactly, whatever the steps before."""
    from identification.terms import residual_gp as G

    rng = np.random.default_rng(0)
    q = rng.uniform(-1.0, 1.0, (90, n_joints))
    r = rng.normal(0.0, 0.1, (90, 3))
    fixed = None if noise_std_mm is None else noise_std_mm**2
    reused = G._NegativeLogLikelihood(q, r, fixed)
    for _ in range(4):
        noise = [[1e-4]] if fixed is None else []
        theta = np.log(np.concatenate([[0.01], rng.uniform(0.05, 5.0, n_joints)] + noise))
        value, gradient = reused(theta)
        fresh_value, fresh_gradient = G._NegativeLogLikelihood(q, r, fixed)(theta)
        assert value == fresh_value and np.array_equal(gradient, fresh_gradient)


def test_the_likelihood_gradient_is_the_finite_difference_of_its_value():
    """The analytic gradient in log theta (signal variance, six length scales, noise) is the
    central difference of the value."""
    from identification.terms import residual_gp as G

    q, r = _smooth_residual(60, seed=11)
    objective = G._NegativeLogLikelihood(q, r, None)
    theta = np.log(np.array([0.01, 0.5, 2.0, 0.3, 1.0, 5.0, 0.8, 1e-4]))
    _, gradient = objective(theta)
    h = 1e-6
    numeric = [(objective(theta + h * e)[0] - objective(theta - h * e)[0]) / (2 * h)
               for e in np.eye(len(theta))]
    assert np.allclose(gradient, numeric, rtol=1e-6, atol=1e-6 * np.abs(gradient).max())
