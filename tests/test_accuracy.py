"""Accuracy prediction after a calibration: the record's covariance rebuilt, and the report's map and
ISO 9283 section drawn from it."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from identification.accuracy import predict_from_covariance, record_covariance, record_prediction
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.report.page import render_page
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot


@functools.cache
def _record() -> CalibrationRecord:
    robot = load_robot()
    experiment = simulate(ErrorModel(robot), 80, 5, seed=21)
    return CalibrationRecord.from_calibration(robot, calibrate_measurements(robot, experiment.calibration,
                                                                            model="geometric"))


def test_the_covariance_rebuilt_from_the_record_has_the_fits_standard_deviations():
    """The fit's std (estimation._covariance, SVD of the scaled factor) against s^2 (J^T J)^-1
    rebuilt from poses.csv at the estimate: two formulations."""
    record = _record()
    _, covariance, _, _ = record_covariance(record)
    np.testing.assert_allclose(np.sqrt(np.diag(covariance)), [e.std for e in record.estimates], rtol=1e-6)


def test_the_prediction_after_calibration_is_the_error_of_the_arm_it_describes():
    """rms_mm against an independent truth: the expected tool error E|e_v|^2 = trace(D_v C D_v^T)
    of an estimate off by delta ~ N(0, C), with D_v the central finite differences of the full
    kinematic model's positions (no analytic Jacobian), and a Monte Carlo of it (numpy's
    multivariate_normal, not covariance_draws) within 4 of its standard errors (chance 6e-5)."""
    em, covariance, columns, x = record_covariance(_record())
    p = predict_from_covariance(em, covariance, columns, x, n_workspace=20)
    assert p.rms_mm == pytest.approx(np.sqrt(np.mean(p.per_pose_rms_mm**2)), rel=1e-12)
    q, step = p.workspace_q_rad, 1e-5
    differences = np.empty((len(q), 3, len(columns)))
    for m, c in enumerate(columns):
        up, down = x.copy(), x.copy()
        up[c] += step
        down[c] -= step
        differences[:, :, m] = (em.positions_mm(up, q) - em.positions_mm(down, q)) / (2 * step)
    per_pose = np.einsum("nim,mk,nik->n", differences, covariance, differences)
    np.testing.assert_allclose(p.per_pose_rms_mm, np.sqrt(per_pose), rtol=1e-6)
    draws = np.random.default_rng(5).multivariate_normal(np.zeros(len(columns)), covariance, size=4000)
    mean_square = np.mean(np.sum(np.einsum("nim,km->kni", differences, draws) ** 2, axis=2), axis=1)
    standard_error = mean_square.std(ddof=1) / np.sqrt(len(draws))
    assert abs(mean_square.mean() - p.rms_mm**2) < 4 * standard_error < 0.05 * p.rms_mm**2
    assert p.per_pose_rms_mm.min() < p.rms_mm < p.p95_mm  # 95th percentile of |e| above the RMS
    # one calibration's held-out RMS spreads less than a single pose's error
    assert p.rms_mm < p.rms_bound95_mm < p.p95_mm


def test_the_report_states_the_model_error_and_the_measured_error_over_the_calibrated_range():
    record = _record()
    p, where = record_prediction(record)
    page = " ".join(render_page(record).split())
    assert "calibrated range" in where and where in page
    assert f"RMS {p.rms_mm:.4g} mm, 95th percentile" in page
    assert p.heldout_measured_rms_mm is not None
    assert f"RMS {p.heldout_measured_rms_mm:.4g} mm, 95th percentile" in page
    assert "expected_error_map.svg" in page
    assert page.count(">P") >= 5 and "AP before" in page
