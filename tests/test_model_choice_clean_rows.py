"""``--model auto`` chooses on the rows the robust fit keeps, and ``--outlier-threshold K``
sets the threshold at every K (issue 18, part 3)."""

from __future__ import annotations

import numpy as np
import pytest

from identification.data import MeasurementSet, read_measurements
from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from tests.conftest import UR5_DATA

BLUNDER_ROWS = (10, 200, 400)
"""0-based rows of the real UR5's calib.csv given an 8 mm blunder each."""


def _ur5():
    robot = load_robot(UR5_DATA / "robot.urdf")
    return robot, read_measurements(UR5_DATA / "calib.csv", 6)


def _with_blunders(data: MeasurementSet, rows=BLUNDER_ROWS, size_mm: float = 8.0) -> MeasurementSet:
    """``data`` with ``size_mm`` added to each of ``rows``, in a seeded random direction."""
    positions = data.positions_mm.copy()
    directions = np.random.default_rng(0).normal(size=(len(rows), 3))
    positions[list(rows)] += size_mm * directions / np.linalg.norm(directions, axis=1)[:, None]
    return MeasurementSet(data.q_rad, positions, "<ur5 with blunders>")


def test_three_8_mm_blunders_in_the_real_ur5_rows_choose_neither_the_model_nor_its_cv():
    """Each candidate's CV with the blunders in the file is within 2% of its CV on the file
    without those rows (before: 0.64 mm for every candidate, against 0.095-0.113 mm), the
    chosen model is the same, and the selection says which rows it left out."""
    robot, data = _ur5()
    clean_rows = np.setdiff1d(np.arange(len(data)), BLUNDER_ROWS)
    without = calibrate_measurements(robot, data.subset(clean_rows), model="auto").selection
    with_blunders = calibrate_measurements(robot, _with_blunders(data), model="auto")
    selection = with_blunders.selection
    assert without is not None and selection is not None
    assert selection.chosen == without.chosen != "geometric"
    for candidate in without.candidates:
        cv = selection.candidate(candidate.name).cv_rms
        assert cv == pytest.approx(candidate.cv_rms, rel=0.02), (candidate.name, cv, candidate.cv_rms)
    assert set(BLUNDER_ROWS) <= set(selection.left_out)
    assert "leaves out as blunders: data rows 11, 201, 401" in selection.reason
    assert set(BLUNDER_ROWS) <= {o.row - 1 for o in with_blunders.outliers}


def test_with_rejection_off_every_row_is_cross_validated():
    robot, data = _ur5()
    selection = calibrate_measurements(robot, _with_blunders(data), model="auto",
                                       reject_outliers=False).selection
    assert selection is not None and selection.left_out == ()
    assert selection.candidate("geometric").cv_rms > 0.5  # the blunders' own errors, in the CV


def test_the_outlier_threshold_k_sets_the_threshold_at_every_k():
    """On normal noise (a simulated TA-40, 100 poses, 0.05 mm) the threshold is about K x the
    robust sigma for K = 3 as for 4.5 (a little more: the small-sample factor), and the
    candidates it flags there are kept (the cross-validation sees no blunder). On the real
    UR5, whose tails are heavier, the threshold still rises with K."""
    robot = load_robot()
    data = simulate(ErrorModel(robot), n_poses=100, n_heldout=1, noise_mm=0.05, seed=0).calibration
    for k in (3.0, 4.5):
        calibration = calibrate_measurements(robot, data, outlier_threshold=k)
        assert calibration.sigma_hat_mm is not None and calibration.threshold_mm is not None
        assert k < calibration.threshold_mm / calibration.sigma_hat_mm < 1.1 * k, k
        assert calibration.outliers == ()
    assert len(calibrate_measurements(robot, data, outlier_threshold=3.0).kept_candidates) > 0
    ur5, rows = _ur5()
    ratios = []
    for k in (2.0, 3.0, 4.5):
        calibration = calibrate_measurements(ur5, rows, outlier_threshold=k)
        assert calibration.sigma_hat_mm is not None and calibration.threshold_mm is not None
        ratios.append(calibration.threshold_mm / calibration.sigma_hat_mm)
        assert calibration.outliers == ()  # the real rows' tail is not blunders, at any K
    assert ratios[0] < ratios[1] < ratios[2], ratios
    assert ratios[1] < 3.5, ratios  # K = 3 is about 3 sigma, not the 4.5-sigma floor it was


@pytest.mark.parametrize("threaded", [False, True])
def test_auto_makes_the_final_robust_fit_once_beside_the_gp_and_as_after_the_selection(monkeypatch, threaded):
    """The robust fit of every row runs once, inside the model selection (beside the residual
    GP's last fold when its folds run in threads, as past 2,000 training rows: forced here on
    the UR5's 500), and the calibration is the one made when it runs after the selection (a
    selection that does not call it back: the workflow then fits after it, as before)."""
    from identification import workflow
    from identification.terms import gp_candidate
    from identification.terms import selection as S

    if threaded:
        monkeypatch.setattr(gp_candidate, "THREADED_TRAIN_ROWS", 0)

    robot, data = _ur5()
    data = _with_blunders(data)
    fits, inside = [], []
    robust_fit, select_model = workflow.robust_fit, S.select_model

    def counted(em, rows, *args, **kwargs):
        fits.append(rows is data)
        return robust_fit(em, rows, *args, **kwargs)

    def selecting(*args, **kwargs):
        inside.append(True)
        try:
            return select_model(*args, **kwargs)
        finally:
            inside.pop()

    monkeypatch.setattr(workflow, "robust_fit", counted)
    monkeypatch.setattr(S, "select_model", selecting)
    original = workflow._robust

    def final(*args):
        fits.append(("inside", bool(inside)))
        return original(*args)

    monkeypatch.setattr(workflow, "_robust", final)
    alongside = calibrate_measurements(robot, data, model="auto")
    assert fits.count(True) == 1 and ("inside", True) in fits and ("inside", False) not in fits
    monkeypatch.setattr(S, "select_model", lambda *a, alongside=None, **k: select_model(*a, **k))
    fits.clear()
    after = calibrate_measurements(robot, data, model="auto")
    assert fits.count(True) == 1 and ("inside", False) in fits
    assert alongside.result.x.tobytes() == after.result.x.tobytes() and alongside.outliers == after.outliers
    assert alongside.selection.chosen == after.selection.chosen == "harmonic+gp"
    assert alongside.residual_gp is not None and alongside.outliers  # the blunders left out
