"""Gross outliers: injected ones are found, clean data are left alone."""

from __future__ import annotations

import numpy as np
import pytest

from identification.data import MeasurementSet
from identification.error_model import ErrorModel
from identification.estimation import calibrate
from identification.robust import calibrate_robust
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
        assert robust.threshold_mm == pytest.approx(4.5 * robust.sigma_hat_mm)


def test_workflow_reports_outlier_rows_one_based_and_can_be_turned_off(em):
    ex = simulate(em, n_poses=80, n_heldout=1, noise_mm=0.05, seed=2)
    measured = ex.calibration.positions_mm.copy()
    measured[[0, 41]] += [6.0, 0.0, 0.0]
    data = MeasurementSet(ex.calibration.q_rad, measured, "sim.csv", tuple(range(3, 83)))
    calibration = calibrate_measurements(em.robot, data)
    assert [o.row for o in calibration.outliers] == [1, 42]
    assert [o.line for o in calibration.outliers] == [3, 44]
    assert calibration.result.n_poses == 78
    everything = calibrate_measurements(em.robot, data, reject_outliers=False)
    assert everything.outliers == () and everything.result.n_poses == 80


def test_real_ur5_with_injected_outliers_keeps_its_clean_accuracy():
    """Laser-tracker data plus 25 rows (5%) displaced by 2-10 mm: all found, 0.114 mm kept."""
    from identification import load_robot, read_measurements

    from .conftest import UR5_DATA

    robot = load_robot(UR5_DATA / "robot.urdf")
    calib = read_measurements(UR5_DATA / "calib.csv", 6)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    rng = np.random.default_rng(0)
    measured = calib.positions_mm.copy()
    bad = rng.choice(len(measured), 25, replace=False)
    direction = rng.normal(size=(25, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    measured[bad] += direction * rng.uniform(2.0, 10.0, 25)[:, None]
    calibration = calibrate_measurements(robot, MeasurementSet(calib.q_rad, measured, "ur5+outliers"))
    assert {o.row - 1 for o in calibration.outliers} == set(bad.tolist())
    held_out = np.linalg.norm(calibration.result.predict_mm(valid.q_rad) - valid.positions_mm, axis=1)
    assert np.sqrt(np.mean(held_out**2)) < 0.12  # clean data: 0.114 mm; plain LS here: 0.27 mm
