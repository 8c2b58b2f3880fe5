"""Gross outliers: injected ones are found, clean data are left alone."""

from __future__ import annotations

import numpy as np
import pytest

from identification.data import MeasurementSet
from identification.estimation import calibrate
from identification.kinematic_errors import ErrorModel
from identification.redundancy import analytical_elimination
from identification.robust import (
    _cauchy_irls,
    calibrate_robust,
    chi3_sf,
    outlier_candidates,
    press,
    small_sample_factor,
    standardized_distances,
)
from identification.simulation import simulate
from identification.workflow import calibrate_measurements
from ta40_pin import load_ta40


@pytest.fixture(scope="module")
def em():
    return ErrorModel(load_ta40())


def _with_outliers(ex, fraction, seed):
    """Displace ``fraction`` of the rows by 2-10 mm in random directions."""
    rng = np.random.default_rng(seed)
    measured = ex.calibration.positions_mm.copy()
    bad = rng.choice(len(measured), int(round(fraction * len(measured))), replace=False)
    direction = rng.normal(size=(len(bad), 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    measured[bad] += direction * rng.uniform(2.0, 10.0, len(bad))[:, None]
    return measured, set(int(i) for i in bad)


def _held_out_rms(result, ex):
    err = result.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


@pytest.mark.parametrize("fraction", [0.05, 0.2])
def test_injected_outliers_are_found_and_the_fit_stays_close_to_the_clean_one(em, fraction):
    for seed in range(3):
        ex = simulate(em, n_poses=100, n_heldout=200, noise_mm=0.05, seed=seed)
        measured, bad = _with_outliers(ex, fraction, seed + 50)
        robust = calibrate_robust(em, ex.calibration.q_rad, measured)
        assert set(robust.outliers) == bad
        clean = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
        plain = calibrate(em, ex.calibration.q_rad, measured)
        assert _held_out_rms(robust.result, ex) < 1.5 * _held_out_rms(clean, ex)
        assert _held_out_rms(plain, ex) > 5 * _held_out_rms(clean, ex)  # they did matter


def test_clean_data_lose_almost_nothing(em):
    flagged = 0
    for seed in range(5):
        ex = simulate(em, n_poses=200, n_heldout=1, noise_mm=0.05, seed=seed)
        flagged += len(calibrate_robust(em, ex.calibration.q_rad, ex.calibration.positions_mm).outliers)
    assert flagged <= 0.01 * 5 * 200


def test_threshold_follows_the_noise_level_not_a_fixed_length(em):
    for noise in (0.01, 0.2):
        ex = simulate(em, n_poses=150, n_heldout=1, noise_mm=noise, seed=1)
        robust = calibrate_robust(em, ex.calibration.q_rad, ex.calibration.positions_mm)
        assert robust.sigma_hat_mm == pytest.approx(noise, rel=0.25)
        k_n = small_sample_factor(4.5, (3 * 150 - 25) / 3)
        assert k_n * robust.sigma_hat_mm <= robust.threshold_mm < 1.2 * k_n * robust.sigma_hat_mm


def test_chi3_survival_function_matches_scipy():
    import scipy.stats

    for x in (0.5, 1.5382, 3.0, 4.5, 7.0):
        assert chi3_sf(x) == pytest.approx(scipy.stats.chi.sf(x, 3), rel=1e-12)
    assert scipy.stats.chi.median(3) == pytest.approx(1.5382, abs=1e-4)


def test_the_written_out_gauss_hermite_rule_is_numpys_20_point_rule_to_the_bit():
    """small_sample_factor's quadrature: hermegauss(20), the weights normalised."""
    from identification import robust

    nodes, weights = np.polynomial.hermite_e.hermegauss(20)
    np.testing.assert_array_equal(robust._GH_NODES, nodes)
    np.testing.assert_array_equal(robust._GH_WEIGHTS, weights / weights.sum())


def test_small_sample_factor_gives_the_stated_rate_for_a_median_of_n_values():
    """Monte Carlo, independent of the quadrature: n chi_3 values, sigma from their median."""
    rng = np.random.default_rng(3)
    for n, tolerance in ((10, 0.4), (30, 0.25), (100, 0.15)):
        k_n = small_sample_factor(4.5, n)
        assert k_n > 4.5
        chi = np.sqrt(rng.chisquare(3, size=(300_000, n + 1)))
        sigma_hat = np.median(chi[:, 1:], axis=1) / 1.5382
        rate = float(np.mean(chi[:, 0] > k_n * sigma_hat))  # a fresh value against each sigma_hat
        assert rate == pytest.approx(chi3_sf(4.5), rel=tolerance)
        assert float(np.mean(chi[:, 0] > 4.5 * sigma_hat)) > 1.5 * chi3_sf(4.5)  # K alone: too many


def _linear_problem(em, n, seed):
    idx = list(analytical_elimination(em).indices)
    q = em.random_configurations(n, seed=seed)
    return em.jacobian(np.zeros(em.n_parameters), q)[:, :, idx].reshape(-1, len(idx))


def test_standardized_residual_covariance_matches_monte_carlo_for_a_weighted_fit(em):
    """C_ii of the weighted fit's residuals against their sample covariance."""
    jac = _linear_problem(em, 20, seed=4)
    rng = np.random.default_rng(5)
    weights = rng.uniform(0.05, 1.0, 20)
    w3 = np.repeat(weights, 3)
    noise = rng.normal(size=(40_000, 60))
    delta = np.linalg.lstsq(jac * np.sqrt(w3)[:, None], (noise * np.sqrt(w3)).T, rcond=None)[0]
    residuals = noise - (jac @ delta).T
    u = np.array([standardized_distances(jac, r.reshape(20, 3), weights)[0] for r in residuals[:4000]])
    # Standardised with the right covariance, each distance is chi_3: mean sqrt(8/pi) = 1.5958.
    assert np.mean(u, axis=0) == pytest.approx(np.full(20, np.sqrt(8 / np.pi)), rel=0.05)
    assert np.mean(u**2) == pytest.approx(3.0, rel=0.02)


def test_press_equals_explicit_leave_one_out_refits(em):
    jac = _linear_problem(em, 15, seed=6)
    rng = np.random.default_rng(7)
    residuals = rng.normal(size=(15, 3))
    fitted = np.ones(15, bool)
    fitted[[2, 9]] = False
    closed = press(jac, residuals, fitted)
    for i in range(15):
        assert closed[i] == pytest.approx(_refit_error(jac, residuals, fitted, i), rel=1e-8)


def _refit_error(jac: np.ndarray, residuals: np.ndarray, fitted: np.ndarray, i: int) -> float:
    """Pose i's squared prediction error from an explicit least-squares fit of the ``fitted``
    poses other than i."""
    train = fitted.copy()
    train[i] = False
    rows = np.repeat(train, 3)
    delta = np.linalg.lstsq(jac[rows], residuals[train].ravel(), rcond=None)[0]
    error = residuals[i] - jac[3 * i: 3 * i + 3] @ delta
    return float(error @ error)


@pytest.mark.parametrize("every", [True, False])
def test_press_of_every_row_and_of_a_pose_only_it_determines(em, every):
    """press on every row (its path without copies) and on some, with a pose that alone
    determines a direction (a column only its rows have: leverage 1): that pose cannot be
    predicted (inf), every other pose's error is its explicit leave-one-out refit's."""
    jac = np.column_stack([_linear_problem(em, 15, seed=8), np.zeros(45)])
    jac[3:6, -1] = [1.0, -2.0, 0.5]  # pose 1 alone
    residuals = np.random.default_rng(9).normal(size=(15, 3))
    fitted = np.ones(15, bool)
    if not every:
        fitted[[4, 11]] = False
    closed = press(jac, residuals, fitted)
    assert closed[1] == np.inf
    for i in set(range(15)) - {1}:
        assert closed[i] == pytest.approx(_refit_error(jac, residuals, fitted, i), rel=1e-8)


@pytest.mark.slow
def test_clean_gaussian_rows_are_candidates_at_the_stated_rate_at_small_n(em):
    """The candidate test on the linearised problem (what calibrate_robust runs), with 3N - p
    residual dof: over 190,000 clean rows (3,000 calibrations of 30 poses, 1,000 of 100) the
    false flags are within a factor 2 of P(chi_3 > 4.5) = 1.5e-4 per row, E = 28.6 flags.

    Chance rate: if the rate is exactly the stated one, the count is binomial(190,000, 1.5e-4)
    (rows independent), and it falls outside [E/2, 2E] = [14.3, 57.2] with probability
    0.2% + 1e-6 (scipy.stats.binom); a rate 3x the stated one passes with probability 0.06%,
    one a third of it with 6%."""
    flags, rows = 0, 0
    for n_poses, trials in ((30, 3000), (100, 1000)):
        rng = np.random.default_rng(n_poses)
        for t in range(trials):
            if t % 100 == 0:
                jac = _linear_problem(em, n_poses, seed=t + n_poses)
                basis = np.linalg.svd(jac, full_matrices=False)[0]
            noise = rng.normal(0.0, 0.05, 3 * n_poses)
            residuals = (noise - basis @ (basis.T @ noise)).reshape(n_poses, 3)
            robust, weights = _cauchy_irls(jac, residuals)
            u, leverage = standardized_distances(jac, robust, weights)
            flags += len(outlier_candidates(u, leverage, jac.shape[1]).rows)
            rows += n_poses
    expected = chi3_sf(4.5) * rows
    assert 0.5 * expected <= flags <= 2.0 * expected, (flags, expected)


def test_gravity_deflection_tails_are_not_blunders(em):
    """0.3 mm of unmodelled gravity sag: at most 1% of rows dropped, held-out within 1.01x."""
    for seed in range(3):
        ex = simulate(em, n_poses=200, n_heldout=300, noise_mm=0.03, seed=seed, deflection_mm=0.3)
        q, p = ex.calibration.q_rad, ex.calibration.positions_mm
        robust = calibrate_robust(em, q, p)
        assert len(robust.outliers) <= 2
        everything = calibrate(em, q, p)
        assert _held_out_rms(robust.result, ex) <= 1.01 * _held_out_rms(everything, ex)


def test_model_error_candidates_are_kept_when_leaving_them_out_does_not_help(em):
    """A harsher twin (1 mm of sag, little noise): whatever crosses the threshold stays in
    unless the leave-one-out error says otherwise, and the report says why."""
    ex = simulate(em, n_poses=150, n_heldout=300, noise_mm=0.01, seed=4, deflection_mm=1.0)
    robust = calibrate_robust(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    everything = calibrate(em, ex.calibration.q_rad, ex.calibration.positions_mm)
    assert _held_out_rms(robust.result, ex) <= 1.01 * _held_out_rms(everything, ex)
    if robust.kept_candidates and not robust.outliers:
        assert robust.decision.startswith("kept:")


def test_few_poses_never_turn_a_solvable_problem_into_a_refused_one(em):
    for seed in range(4):
        ex = simulate(em, n_poses=18, n_heldout=200, noise_mm=0.3, seed=seed)
        calibration = calibrate_measurements(em.robot, ex.calibration, model="geometric")
        assert calibration.result.converged and calibration.outliers == ()
        assert np.all(np.isfinite(calibration.result.std))


def test_workflow_reports_outlier_rows_one_based_and_can_be_turned_off(em):
    ex = simulate(em, n_poses=80, n_heldout=1, noise_mm=0.05, seed=2)
    measured = ex.calibration.positions_mm.copy()
    measured[[0, 41]] += [6.0, 0.0, 0.0]
    data = MeasurementSet(ex.calibration.q_rad, measured, "sim.csv", tuple(range(3, 83)))
    calibration = calibrate_measurements(em.robot, data, model="geometric")
    assert [o.row for o in calibration.outliers] == [1, 42]
    assert [o.line for o in calibration.outliers] == [3, 44]
    assert calibration.result.n_poses == 78
    everything = calibrate_measurements(em.robot, data, reject_outliers=False, model="geometric")
    assert everything.outliers == () and everything.result.n_poses == 80


def test_the_summary_names_the_rows_left_out_also_when_other_candidates_were_kept(em, capsys):
    """calibrate's text summary: rows left out are listed whether or not other candidates were
    kept; with candidates kept and none left out it says neither "no outliers" nor a list (the
    warning on stderr says what was kept)."""
    import dataclasses

    from identification.cli.summaries import print_calibration
    from identification.workflow import Outlier

    ex = simulate(em, n_poses=80, n_heldout=1, noise_mm=0.05, seed=2)
    measured = ex.calibration.positions_mm.copy()
    measured[[0, 41]] += [6.0, 0.0, 0.0]
    calibration = calibrate_measurements(em.robot, MeasurementSet(ex.calibration.q_rad, measured, "sim.csv"),
                                         model="geometric")
    kept = (Outlier(7, 7, 0.4),)
    print_calibration(dataclasses.replace(calibration, kept_candidates=kept), None)
    assert "2 outliers left out: row 1 (" in capsys.readouterr().out
    print_calibration(dataclasses.replace(calibration, outliers=(), kept_candidates=kept), None)
    out = capsys.readouterr().out
    assert "no outliers" not in out and "left out" not in out


def test_real_ur5_with_injected_outliers_keeps_its_clean_accuracy():
    """Laser-tracker data plus 25 rows (5%) displaced by 2-10 mm: all found, and the
    held-out RMS within 1% of a plain least-squares fit on the 475 clean rows (conftest)."""
    from identification import load_robot, read_measurements

    from .conftest import PLAIN_FIT_MARGIN, UR5_DATA, plain_heldout_rms_mm

    robot = load_robot(UR5_DATA / "robot.urdf")
    calib = read_measurements(UR5_DATA / "calib.csv", 6)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    rng = np.random.default_rng(0)
    measured = calib.positions_mm.copy()
    bad = rng.choice(len(measured), 25, replace=False)
    direction = rng.normal(size=(25, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    measured[bad] += direction * rng.uniform(2.0, 10.0, 25)[:, None]
    calibration = calibrate_measurements(robot, MeasurementSet(calib.q_rad, measured, "ur5+outliers"),
                                         model="geometric")
    assert {o.row - 1 for o in calibration.outliers} == set(bad.tolist())
    held_out = np.linalg.norm(calibration.result.predict_mm(valid.q_rad) - valid.positions_mm, axis=1)
    clean = np.setdiff1d(np.arange(len(measured)), bad)
    plain_clean_mm = plain_heldout_rms_mm(robot, calib, valid, clean)  # 0.1144 mm; on every row 0.27 mm
    assert np.sqrt(np.mean(held_out**2)) < PLAIN_FIT_MARGIN * plain_clean_mm


def test_the_reweighting_hands_on_the_factor_of_its_last_weights(em):
    """The factor the Cauchy reweighting returns is that of W^(1/2) J for the weights it
    returns (the same J^T W J as a factor computed afresh), and the standardised distances
    and leverages it gives are those of the recomputed factor."""
    from identification.linalg import r_factor
    from identification.robust import _cauchy_irls_factored

    rng = np.random.default_rng(5)
    jac = rng.normal(size=(3 * 400, 12))
    residuals = rng.normal(0, 0.05, (400, 3))
    residuals[[7, 90]] += 3.0  # two blunders: some weights far from 1
    e, weights, factor = _cauchy_irls_factored(jac, residuals)
    plain_e, plain_weights = _cauchy_irls(jac, residuals)
    np.testing.assert_array_equal(e, plain_e)
    np.testing.assert_array_equal(weights, plain_weights)
    assert factor is not None and weights.min() < 0.1
    fresh = r_factor(jac, row_weights=np.repeat(np.sqrt(weights), 3))
    np.testing.assert_allclose(factor.T @ factor, fresh.T @ fresh, rtol=1e-12, atol=1e-10)
    u, leverage = standardized_distances(jac, e, weights, factor)
    u_fresh, leverage_fresh = standardized_distances(jac, e, weights)
    np.testing.assert_allclose(u, u_fresh, rtol=1e-9)
    np.testing.assert_allclose(leverage, leverage_fresh, rtol=1e-9)


def test_the_warning_for_kept_candidates_counts_them_and_says_why_when_others_were_left_out():
    """When the fit leaves some candidates out and keeps others, the warning counts the kept ones
    as kept (it said "2 rows ... were left out: ..." of the 2 kept), and names the rows left out."""
    from identification.robust import RobustCalibration
    from identification.workflow import _kept_warning

    decision = "left out: the leave-one-out prediction error drops from 0.3 to 0.1 mm without them"
    partial = RobustCalibration(None, (3, 9, 12), (6.0, 5.0, 4.0), 0.05, 0.2, kept_candidates=(20, 30),
                                decision=decision)
    text = _kept_warning("sim.csv", 2, partial, "mm")
    assert text.startswith("sim.csv: 2 rows beyond the outlier threshold (0.2 mm) were kept: "
                           "3 rows beyond it left out: the leave-one-out")
    assert text.endswith("leaving these out too does not lower that error")
    only_kept = RobustCalibration(None, (), (), 0.05, 0.2, kept_candidates=(20,), decision="kept: they look "
                                  "like the data's own tail")
    expected = ("sim.csv: 1 row beyond the outlier threshold (0.2 mm) was kept: they look like the data's "
                "own tail")
    assert _kept_warning("sim.csv", 1, only_kept, "mm") == expected


@pytest.mark.parametrize("n_poses, fraction", [(2000, 0.0), (2000, 0.02), (40, 0.05), (12, 0.0)])
def test_the_leverage_bound_judges_the_same_poses_as_the_leverage(em, n_poses, fraction):
    """The robust fit judges a pose by its leverage only through ``leverage <= MAX_LEVERAGE``,
    and takes each pose's upper bound instead when every bound settles it (robust._judged_distances):
    the bounds are above the leverages, and the same poses are judged, with the same distances
    to the bit, on twins with many poses (the bound used), with blunders, and with few (the
    leverages themselves)."""
    from identification.estimation import fit_data
    from identification.linalg import leverage_bounds
    from identification.redundancy import column_scales
    from identification.robust import (
        MAX_LEVERAGE,
        _cauchy_irls_factored,
        _judged_distances,
        whitened_residuals,
    )

    ex = simulate(em, n_poses=n_poses, n_heldout=1, noise_mm=0.05, seed=7)
    measured, _ = _with_outliers(ex, fraction, 8)
    data = MeasurementSet(ex.calibration.q_rad, measured)
    fit, jac = fit_data(em, data, "point")
    robust, weights, factor = _cauchy_irls_factored(jac, whitened_residuals(fit, data))
    u, leverage = standardized_distances(jac, robust, weights, factor)
    judged_u, judged_leverage = _judged_distances(jac, robust, weights, factor, fit.singular_values)
    np.testing.assert_array_equal(judged_u, u)
    np.testing.assert_array_equal(judged_leverage <= MAX_LEVERAGE, leverage <= MAX_LEVERAGE)
    bounds = leverage_bounds(jac, column_scales(jac), fit.singular_values)
    assert np.all(bounds >= leverage)
    assert (bounds.max() <= MAX_LEVERAGE) == (n_poses >= 2000)  # which way the test went


def test_blocks_near_the_identity_are_solved_as_lu_solves_them(monkeypatch):
    """The leave-one-out and distance solves (:func:`identification.linalg.solve_near_identity`):
    Cramer's rule for 3 x 3 blocks near the identity, LU for the rest, the numbers of
    ``np.linalg.solve`` within a few eps; a singular block far from I is refused as LU refuses it."""
    from identification.linalg import solve_near_identity

    rng = np.random.default_rng(5)
    a = rng.normal(size=(2000, 3, 3)) * 0.2
    shrink = np.where(np.arange(2000) < 1900, 0.3, 40.0)  # the last 100 far from the identity
    blocks = np.eye(3) - shrink[:, None, None] * (a @ a.transpose(0, 2, 1))
    b = rng.normal(size=(2000, 3))
    expected = np.linalg.solve(blocks, b[..., None])[..., 0]
    lu_blocks: list[int] = []
    lu = np.linalg.solve

    def counted(a_, b_):
        lu_blocks.append(len(a_))
        return lu(a_, b_)

    monkeypatch.setattr(np.linalg, "solve", counted)
    got = solve_near_identity(blocks, b)
    monkeypatch.undo()
    assert lu_blocks == [100]  # the 1,900 blocks near I by Cramer's rule, only the far ones by LU
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14 * np.abs(expected).max())
    blocks[-1] = np.diag([1.0, 1.0, 0.0]) - 2.0 * np.eye(3)
    blocks[-1, 2, 2] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        solve_near_identity(blocks, b)
    six = np.tile(2.0 * np.eye(6), (4, 1, 1))
    np.testing.assert_array_equal(solve_near_identity(six, np.ones((4, 6))), np.full((4, 6), 0.5))
