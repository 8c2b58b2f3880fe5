"""Drift judged on hard twins (``history --diff``): a re-measure of only 18 poses, a joint that
hardly moved in one of the two calibrations (whose chi-square was a false alarm), and the
chi-square's false alarms over 20 pairs of calibrations of one unchanged arm.

The verdict is right or "cannot tell", never a false "drifted" nor a false "within
tolerance": right against the truth the test computes itself, the true arms' RMS tool change
over the two calibrations' common workspace after the best rigid alignment (scipy's Kabsch,
not the library's). The twins are those of tests/test_history.py (80 poses, 0.05 mm noise).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from identification import history
from identification.calibrated_model import CalibratedModel
from identification.data import MeasurementSet
from identification.simulation import simulate

from .test_history import NOISE_MM, _calibrated, _drifted_x, _truth

TOLERANCE_MM = 0.15
STILL_RAD = 0.001
"""The half-range of the joint that hardly moves (it stands at 0.3 rad)."""


def _remeasure(true_x: np.ndarray, seed: int, n_poses: int = 80, still: int | None = None) -> MeasurementSet:
    """The true arm ``true_x`` measured again at ``n_poses`` new poses; joint ``still`` (index)
    kept within STILL_RAD of 0.3 rad."""
    _, em, experiment = _truth()
    q = simulate(em, n_poses, 5, seed=seed).calibration.q_rad
    if still is not None:
        q[:, still] = 0.3 + np.random.default_rng([seed, 3]).uniform(-STILL_RAD, STILL_RAD, n_poses)
    points = experiment.instrument.apply(em.positions_mm(true_x, q))
    return MeasurementSet(q, points + np.random.default_rng([seed, 2]).normal(0.0, NOISE_MM, points.shape))


def _true_change_mm(directory_a: Path, directory_b: Path, x_a: np.ndarray, x_b: np.ndarray) -> float:
    """The true arms' RMS tool change over the common calibrated workspace, rigidly aligned."""
    _, em, _ = _truth()
    ranges = [CalibratedModel.load(d).calibrated_range for d in (directory_a, directory_b)]
    lower = np.max([r.lower for r in ranges], axis=0)
    upper = np.maximum(np.min([r.upper for r in ranges], axis=0), lower)
    q = np.random.default_rng(1).uniform(lower, upper, (2000, len(lower)))
    a, b = em.positions_mm(x_a, q), em.positions_mm(x_b, q)
    rotation, _ = Rotation.align_vectors(a - a.mean(axis=0), b - b.mean(axis=0))
    aligned = rotation.apply(b - b.mean(axis=0)) + a.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum((aligned - a) ** 2, axis=1))))


def _judged(verdict: str, true_mm: float) -> bool:
    """The verdict is "cannot tell" or right about the true change."""
    return {"drifted": true_mm > TOLERANCE_MM, "within tolerance": true_mm <= TOLERANCE_MM,
            "cannot tell": True}[verdict]


@pytest.fixture(scope="module")
def first(tmp_path_factory) -> Path:
    _, _, experiment = _truth()
    return _calibrated(tmp_path_factory.mktemp("twins") / "first", experiment.calibration)


def _diff(work: Path, first: Path, data: MeasurementSet) -> tuple[history.Drift, Path]:
    """The drift from ``first`` to the calibration of ``data`` (both in a new history in ``work``)."""
    work.mkdir()
    directory = _calibrated(work / "b", data)
    a, b = history.append(work / "h.db", first, "ta40"), history.append(work / "h.db", directory, "ta40")
    return history.diff(work / "h.db", a, b, TOLERANCE_MM), directory


def test_a_re_measure_of_18_poses_is_judged_right_or_cannot_tell(tmp_path, first):
    """18 poses (54 coordinates for 25 parameters): the verdict may not conclude, but is never
    wrong, for the same arm and for the arm 0.3 mm stretched."""
    _, em, experiment = _truth()
    for true_x, seed in ((experiment.true_x, 101), (_drifted_x(em, experiment.true_x), 102)):
        drift, directory = _diff(tmp_path / str(seed), first, _remeasure(true_x, seed, n_poses=18))
        assert drift.b.poses == 18
        true = _true_change_mm(first, directory, experiment.true_x, true_x)
        assert _judged(drift.verdict, true), (drift.verdict, true, drift.change_rms_mm, drift.uncertainty_mm)


STILL_CASES = [(1, "frame2.trans_x", 0.3), (2, "frame3.trans_x", 0.3), (3, "frame4.trans_y", 0.3),
               (4, "frame5.rot_y", 0.0005)]
"""(the joint that hardly moves in the re-measure, the drifted parameter next to it, by how much)."""


@pytest.mark.parametrize("still, parameter, change", STILL_CASES,
                         ids=[f"q{j + 1}" for j, _, _ in STILL_CASES])
def test_a_joint_that_hardly_moved_in_one_calibration_is_judged_right_or_cannot_tell(tmp_path, first, still,
                                                                                    parameter, change):
    """Joint ``still`` within 1 mrad in the re-measure (its parameters poorly determined, some
    kept at nominal): the same arm, and the arm with the parameter next to that joint drifted,
    are each judged right over the common workspace, or "cannot tell"; and the same arm's
    chi-square is no alarm at 0.001 (it was 4e5 on 19 degrees of freedom, p = 0, before the
    chi-square left out the directions the common workspace hardly sees: history.SEEN_FRACTION;
    measured p: 0.19, 0.0035, 0.38, 0.46)."""
    _, em, experiment = _truth()
    drifted = experiment.true_x.copy()
    drifted[em.layout.index(parameter)] += change
    for name, true_x in (("same", experiment.true_x), ("drifted", drifted)):
        drift, directory = _diff(tmp_path / name, first, _remeasure(true_x, 200 + still, still=still))
        true = _true_change_mm(first, directory, experiment.true_x, true_x)
        assert _judged(drift.verdict, true), (drift.verdict, true, drift.change_rms_mm, drift.uncertainty_mm)
        if name == "same":
            assert drift.p_value > 1e-3, (drift.chi2, drift.dof)


PAIRS = 20
ALPHA = 0.05
MOST_ALARMS = 4
"""Of PAIRS no-drift pairs, the chi-square's p-value falls below ALPHA in Binomial(20, 0.05)
of them if it is chi2(dof): 1 expected; more than 4 has a chance of 0.26%."""


def test_the_drift_chi_square_raises_false_alarms_at_its_stated_rate_and_the_verdict_none(tmp_path):
    """20 pairs of independent calibrations of one unchanged arm (80 poses each, new poses and
    noise for each): p < 0.05 in at most 4 (1 expected; measured: 1), no verdict "drifted"
    (d - 2u > 0.15 mm where d is about 0.03 mm), and the mean chi-square per degree of
    freedom in 0.6..1.4 (its std over 20 pairs of chi2(19) is 0.07; measured 0.84: u, and
    so the chi-square's covariance, is a slight overestimate)."""
    _, _, experiment = _truth()
    db = tmp_path / "h.db"
    drifts = []
    for k in range(PAIRS):
        a, b = (history.append(db, _calibrated(tmp_path / f"{side}{k}", _remeasure(experiment.true_x, seed)),
                               "ta40") for side, seed in (("a", 1000 + 2 * k), ("b", 1001 + 2 * k)))
        drifts.append(history.diff(db, a, b, TOLERANCE_MM))
    alarms = sum(d.p_value < ALPHA for d in drifts)
    assert alarms <= MOST_ALARMS, [d.p_value for d in drifts]
    assert not [d for d in drifts if d.verdict == "drifted"]
    per_dof = np.mean([d.chi2 / d.dof for d in drifts])
    assert 0.6 < per_dof < 1.4, per_dof
