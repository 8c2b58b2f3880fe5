"""What lets a calibration scale to 200,000 poses: per-pose results in a side file, a
decimated scene, and tall least squares through a blocked triangular factor (timings:
benchmarks/bench_scale.py; progress and BLAS threads: test_progress.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.data import MeasurementSet
from identification.kinematic_errors import ErrorModel
from identification.linalg import BLOCK_ROWS, hat_blocks, lstsq_from_factor, r_factor
from identification.pose_table import POSES_FILE, pose_columns, read_pose_table
from identification.record import CalibrationRecord, write_calibration
from identification.scene import scene_poses
from identification.simulation import simulate
from identification.workflow import calibrate_measurements
from ta40_pin import load_ta40


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A 120-pose TA-40 calibration with two blunders, written to a directory."""
    robot = load_ta40()
    experiment = simulate(ErrorModel(robot), 120, 1, noise_mm=0.05, seed=4)
    measured = experiment.calibration.positions_mm.copy()
    measured[[10, 77]] += [[8.0, 0.0, 0.0], [0.0, -6.0, 3.0]]
    data = MeasurementSet(experiment.calibration.q_rad, measured, "sim.csv",
                          tuple(range(3, 123)))  # as if two comment lines and a header came first
    calibration = calibrate_measurements(robot, data, model="geometric")
    out = tmp_path_factory.mktemp("scale") / "cal"
    write_calibration(out, robot, calibration)
    return out, calibration


# --------------------------------------------------------------------------- poses.csv


def test_the_side_file_reads_back_exactly_what_was_computed(calibrated):
    out, calibration = calibrated
    computed = CalibrationRecord.from_calibration(calibration.result.error_model.robot, calibration).poses
    report = json.loads((out / "report.json").read_text())
    assert report["poses"]["file"] == POSES_FILE and report["poses"]["n_rows"] == 120
    assert report["poses"]["columns"] == pose_columns(6)
    read = read_pose_table(out / POSES_FILE, 6, n_rows=120)
    for name in ("row", "line", "q_rad", "measured_mm", "calibrated_mm", "nominal_registered_mm",
                 "outlier"):
        np.testing.assert_array_equal(getattr(read, name), getattr(computed, name), err_msg=name)
    np.testing.assert_array_equal(read.q_rad, calibration.data.q_rad)  # every digit of the input
    np.testing.assert_array_equal(read.measured_mm, calibration.data.positions_mm)
    assert read.line[0] == 3 and read.row[-1] == 120
    assert sorted(np.flatnonzero(read.outlier) + 1) == [o.row for o in calibration.outliers] == [11, 78]
    kept = ~read.outlier  # the fit's residuals are measured - calibrated on the rows kept
    np.testing.assert_allclose(read.measured_mm[kept] - read.calibrated_mm[kept],
                               calibration.result.residuals_mm, atol=2e-9)


def test_report_json_holds_no_per_pose_lists(calibrated):
    out, _ = calibrated
    report = json.loads((out / "report.json").read_text())
    assert "residuals_mm" not in report

    def longest_list(node) -> int:
        if isinstance(node, dict):
            return max((longest_list(v) for v in node.values()), default=0)
        if isinstance(node, list):
            return max([len(node)] + [longest_list(v) for v in node])
        return 0

    assert longest_list(report) < 120  # nothing in it grows with the number of poses
    assert (out / POSES_FILE).read_text().splitlines()[0] == ",".join(pose_columns(6))


# --------------------------------------------------------------------------- the scene


def test_a_large_scene_is_decimated_to_at_most_n_poses_keeping_every_outlier():
    rng = np.random.default_rng(0)
    outlier = np.zeros(200_000, bool)
    outlier[rng.choice(200_000, 37, replace=False)] = True
    drawn = scene_poses(outlier, 2000)
    assert len(drawn) == 2000 and len(np.unique(drawn)) == 2000
    assert set(np.flatnonzero(outlier)) <= set(drawn.tolist())
    assert drawn[0] == 0 and np.all(np.diff(drawn) > 0)
    np.testing.assert_array_equal(drawn, scene_poses(outlier, 2000))  # the same choice every time
    gaps = np.diff(drawn[~outlier[drawn]])  # inliers evenly spread over the rows
    assert gaps.max() <= 2 * gaps.min() + 2
    np.testing.assert_array_equal(scene_poses(outlier[:1500], 2000), np.arange(1500))  # small: all
    many = np.ones(3000, bool)  # more outliers than the limit: every one of them still drawn
    np.testing.assert_array_equal(scene_poses(many, 2000), np.arange(3000))


# --------------------------------------------------------------------------- tall least squares


def test_the_blocked_factor_gives_numpys_least_squares_and_projector():
    rng = np.random.default_rng(1)
    n = 5 * BLOCK_ROWS + 7  # several blocks and a ragged last one
    a = rng.normal(size=(n, 9)) * np.logspace(0, 3, 9)
    a[:, 8] = a[:, 2] - a[:, 5]  # rank deficient: lstsq's minimum-norm solution
    y = rng.normal(size=n)
    w = rng.uniform(0.1, 1.0, n)
    r = r_factor(a, y, row_weights=w)
    b = np.column_stack([a, y]) * w[:, None]
    assert np.abs(r.T @ r - b.T @ b).max() <= 1e-12 * np.abs(b.T @ b).max()
    expected = np.linalg.lstsq(a * w[:, None], y * w, rcond=None)[0]
    np.testing.assert_allclose(lstsq_from_factor(r, n), expected, rtol=1e-9, atol=1e-12)
    continued = r_factor(a[1000:] * w[1000:, None], y[1000:] * w[1000:],
                         start=r_factor(a[:1000], y[:1000], row_weights=w[:1000]))
    assert np.abs(continued.T @ continued - b.T @ b).max() <= 1e-12 * np.abs(b.T @ b).max()
    np.testing.assert_allclose(lstsq_from_factor(continued, n), expected, rtol=1e-9, atol=1e-12)
    u = np.linalg.svd(a[: 3 * 400], full_matrices=False)[0][:, :8]
    blocks = hat_blocks(a[: 3 * 400], r_factor(a[: 3 * 400]))
    expected_blocks = np.einsum("nik,njk->nij", u.reshape(400, 3, 8), u.reshape(400, 3, 8))
    np.testing.assert_allclose(blocks, expected_blocks, atol=1e-12)


def test_a_well_conditioned_factor_from_its_gram_matrix_is_the_blocked_qrs_up_to_row_signs():
    """r_factor takes R from the Gram matrix where the column-scaled matrix is well conditioned
    (the same R^T R as the Householder TSQR within 1e-12 of its size, and its R up to the signs
    of the rows), weighted, with a right-hand side and continued from an earlier factor; an
    ill-conditioned matrix (cond of the scaled columns 1e5) gets the TSQR itself, to the bit."""
    from identification.linalg import GRAM_MAX_CONDITION, _gram, _gram_factor, blocked_qr_factor

    rng = np.random.default_rng(3)
    n = 4 * BLOCK_ROWS + 11
    a = rng.normal(size=(n, 7)) * np.logspace(0, 4, 7)  # mm and rad columns: scales 1 to 1e4
    y, w = rng.normal(size=n), rng.uniform(0.1, 1.0, n)
    start = blocked_qr_factor(a[:50], y[:50], None, np.zeros((0, 8)))
    for args, first in (((a, None, None), np.zeros((0, 7))), ((a, y, w), np.zeros((0, 8))),
                        ((a[50:], y[50:], None), start)):
        assert _gram_factor(_gram(*args, first)) is not None  # the Gram path is the one compared
        gram_r = r_factor(*args, start=first if len(first) else None)
        qr_r = blocked_qr_factor(*args, first)
        signs = np.sign(np.diag(qr_r)) * np.sign(np.diag(gram_r))
        np.testing.assert_allclose(gram_r * signs[:, None], qr_r, rtol=0, atol=1e-12 * np.abs(qr_r).max())
        np.testing.assert_allclose(gram_r.T @ gram_r, qr_r.T @ qr_r, rtol=0,
                                   atol=1e-12 * np.abs(qr_r.T @ qr_r).max())
    close = a.copy()
    close[:, 6] = close[:, 5] * 10 + 1e-5 * np.abs(close[:, 5]).max() * rng.normal(size=n)
    scaled = close / np.linalg.norm(close, axis=0)
    assert np.linalg.cond(scaled) > 10 * GRAM_MAX_CONDITION
    assert _gram_factor(_gram(close, y, None, np.zeros((0, 8)))) is None
    np.testing.assert_array_equal(r_factor(close, y), blocked_qr_factor(close, y, None, np.zeros((0, 8))))
