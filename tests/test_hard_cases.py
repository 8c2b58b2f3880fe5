"""The hard cases of benchmarks/bench_hard_cases.py, seed 0: every one succeeds with no rows
flagged and at most 1.01x the held-out RMS of a plain complete least-squares fit (scipy), both
against the simulation's noise-free held-out positions (the real UR5's: its measured valid.csv)."""

from __future__ import annotations

import sys

import pytest

from .conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import bench_hard_cases as bench  # noqa: E402

CASES = [(case, name) for case in bench.CASES for name in bench.ROBOTS_PER_CASE[case]]


@pytest.fixture(scope="module")
def arms():
    return bench.robots()


@pytest.mark.parametrize("case, name", CASES, ids=[f"{c}-{n}" for c, n in CASES])
def test_default_calibration_matches_a_plain_complete_fit(arms, case, name):
    from identification.kinematic_errors import ErrorModel
    from identification.simulation import simulate

    ex = simulate(ErrorModel(arms[name]), n_heldout=300, seed=0, **bench.CASES[case])
    row = bench.compare(arms[name], ex.calibration, ex.heldout, ex.heldout_true_mm)
    assert row["succeeded"], row
    assert row["rows_flagged"] == 0
    assert row["ratio"] <= 1.01, row


def test_the_real_ur5_subsampled_to_50_poses_matches_a_plain_complete_fit(arms):
    from identification.data import MeasurementSet, read_measurements

    calib = read_measurements(bench.UR5_DATA / "calib.csv", 6)
    valid = read_measurements(bench.UR5_DATA / "valid.csv", 6)
    sub = MeasurementSet(calib.q_rad[::10], calib.positions_mm[::10], "calib.csv[::10]")
    row = bench.compare(arms["ur5"], sub, valid)
    assert row["succeeded"] and row["rows_flagged"] == 0 and row["ratio"] <= 1.01, row
