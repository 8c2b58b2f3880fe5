"""Monte-Carlo rehearsal: the full pipeline on simulated arms checks the Cramer-Rao prediction;
the same seed gives the same trials in this process, in worker processes and on a Dask cluster."""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import numpy as np
import pytest

from identification.accuracy import predict_accuracy
from identification.kinematic_errors import ErrorModel
from identification.planning import plan_poses
from identification.rehearsal import RehearsalSetup, rehearse
from identification.workflow import load_robot


@functools.cache
def _poses() -> np.ndarray:
    return plan_poses(ErrorModel(load_robot()), 30, n_candidates=600, seed=0, n_random=1).q_rad


@pytest.mark.slow
def test_the_predicted_heldout_error_and_its_95_percent_bound_hold_for_simulated_calibrations():
    """Independent check of :mod:`identification.accuracy`: 60 simulated arms (all 42 errors,
    random instrument) through calibrate's own pipeline."""
    result = rehearse(RehearsalSetup(_poses()), 60, seed=5, workers=1)
    rms = result.heldout_rms_mm
    assert result.failures == 0
    # E[RMS^2] is the prediction squared; over 60 trials chance alone moves the mean by ~5%
    assert np.mean(rms**2) / result.predicted_rms_mm**2 == pytest.approx(1.0, abs=0.2)
    assert 0.85 <= result.coverage <= 1.0


def test_the_same_seed_gives_the_same_trials_locally_in_processes_and_on_a_dask_cluster():
    distributed = pytest.importorskip("dask.distributed")
    setup = RehearsalSetup(_poses(), outlier_fraction=0.1)
    here = rehearse(setup, 4, seed=9, workers=1)
    processes = rehearse(setup, 4, seed=9, workers=2)
    with distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=2,
                                  dashboard_address=None) as cluster:
        on_dask = rehearse(setup, 4, seed=9, scheduler=cluster.scheduler_address)
    assert here.trials == processes.trials == on_dask.trials
    assert [t.index for t in on_dask.trials] == [0, 1, 2, 3]
    assert all(t.outliers_injected == 3 for t in here.trials)
    assert rehearse(setup, 4, seed=10, workers=1).trials != here.trials


def test_predict_accuracy_names_a_pose_set_that_cannot_determine_the_parameters():
    em = ErrorModel(load_robot())
    with pytest.raises(Exception, match="cannot determine all 25"):
        predict_accuracy(em, np.zeros((10, 6)))


def test_rehearse_and_accuracy_on_the_command_line(tmp_path):
    poses = tmp_path / "poses.csv"
    rows = "".join(",".join(map(repr, q)) + "\n" for q in _poses().tolist())
    poses.write_text("q1,q2,q3,q4,q5,q6\n" + rows)
    cli = [sys.executable, "-m", "identification.cli"]
    proc = subprocess.run([*cli, "rehearse", str(poses), "--trials", "3", "--json"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert len(report["heldout_rms_mm"]) == 3 and proc.stderr == ""  # no bar, no log lines off a terminal
    proc = subprocess.run([*cli, "accuracy", str(poses), "--json"], capture_output=True, text=True,
                          timeout=300)
    assert json.loads(proc.stdout)["expected_heldout_rms_mm"] == pytest.approx(report["predicted_rms_mm"])
    proc = subprocess.run([*cli, "rehearse", str(poses), "--outlier-fraction", "0.7"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2 and "outlier fraction" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
