"""Observability indices: known answers, and the root taken over parameters, not poses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.observability import observability_indices
from identification.pose_table import read_pose_table


def test_known_singular_values_give_the_textbook_indices():
    got = observability_indices([1.0, 4.0, 2.0], n_poses=4)
    assert got["O1"] == pytest.approx(8.0 ** (1 / 3) / 2.0)  # (4*2*1)^(1/L), L = 3
    assert got["O2"] == pytest.approx(0.25)
    assert got["O3"] == pytest.approx(1.0)
    assert got["O4"] == pytest.approx(0.25)
    assert got["O5"] == pytest.approx(1 / (1 / 4 + 1 / 2 + 1))


def test_doubling_the_poses_with_copies_leaves_o1_unchanged():
    """Stacking each pose twice multiplies every s by sqrt(2); O1 divides by sqrt(m)."""
    s = np.array([3.0, 1.0, 0.5])
    assert observability_indices(s * np.sqrt(2), 20)["O1"] == pytest.approx(
        observability_indices(s, 10)["O1"])


def test_report_carries_the_pose_set_observability(tmp_path):
    from .test_cli import run

    assert run("simulate", "--out", tmp_path / "sim", "--poses", "40")[0] == 0
    assert run("calibrate", tmp_path / "sim" / "calibration.csv", "--out", tmp_path / "cal")[0] == 0
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    s = report["observability"]["singular_values"]
    assert len(s) == len(report["identifiable_parameters"])
    assert report["observability"]["indices"]["O2"] == pytest.approx(min(s) / max(s))
    poses = read_pose_table(tmp_path / "cal" / report["poses"]["file"], 6)
    assert len(poses.q_rad) == 40 == len(poses.outlier) == report["poses"]["n_rows"]
