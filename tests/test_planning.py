"""Pose planning: the exchange's rank-r updates against full recomputation, plans against random sets."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import subprocess
import sys

import numpy as np
import pytest

from identification import planning as P
from identification.kinematic_errors import ErrorModel
from identification.redundancy import analytical_elimination
from identification.workflow import load_robot


@functools.cache
def _em() -> ErrorModel:
    return ErrorModel(load_robot())


@functools.cache
def _design() -> P.Design:
    em = _em()
    return P.design(em, P.candidate_poses(em, 300, seed=1), P.candidate_poses(em, 100, seed=2))


def test_rank_r_updates_equal_the_recomputed_determinant_trace_and_inverse():
    d = _design()
    chosen = np.arange(20)
    info = np.einsum("nip,niq->pq", d.rows[chosen], d.rows[chosen])
    inverse = np.linalg.inv(info)
    others = np.arange(20, 40)
    gains = P._log_det_gain(d.rows[others], inverse, 1.0)
    traces = P._trace_gain(d.rows[others], inverse, d.workspace, 1.0)
    base_logdet, base_trace = np.linalg.slogdet(info)[1], np.trace(inverse @ d.workspace)
    for c, gain, trace in zip(others, gains, traces):
        updated = info + d.rows[c].T @ d.rows[c]
        assert gain == pytest.approx(np.linalg.slogdet(updated)[1] - base_logdet, abs=1e-9)
        assert trace == pytest.approx(base_trace - np.trace(np.linalg.solve(updated, d.workspace)), rel=1e-7)
        np.testing.assert_allclose(P._woodbury(inverse, d.rows[c], 1.0), np.linalg.inv(updated),
                                   rtol=1e-7, atol=1e-12 * np.abs(inverse).max())
    removed = P._woodbury(inverse, d.rows[3], -1.0)
    rest = np.delete(chosen, 3)
    np.testing.assert_allclose(removed, np.linalg.inv(np.einsum("nip,niq->pq", d.rows[rest], d.rows[rest])),
                               rtol=1e-6, atol=1e-10 * np.abs(removed).max())


def test_the_predicted_heldout_error_is_the_cramer_rao_rms_of_the_unscaled_jacobian():
    """Second formulation: sigma^2 mean_v tr(J_v (J^T J)^-1 J_v^T) on the raw Jacobian, mm."""
    em = _em()
    q, workspace = P.candidate_poses(em, 40, seed=3), P.candidate_poses(em, 60, seed=4)
    d = P.design(em, q, workspace, noise_mm=0.07)
    columns = analytical_elimination(em, "point").indices
    jac = em.jacobian(np.zeros(em.n_parameters), q, columns=columns).reshape(-1, len(columns))
    jv = em.jacobian(np.zeros(em.n_parameters), workspace, columns=columns)
    cov = 0.07**2 * np.linalg.inv(jac.T @ jac)
    expected = np.sqrt(np.mean(np.einsum("nip,pq,niq->n", jv, cov, jv)))
    assert P.predicted_rms_mm(d, np.arange(40)) == pytest.approx(expected, rel=1e-9)


@functools.cache
def _plan(criterion: str) -> P.Plan:
    return P.plan_poses(_em(), 30, criterion, n_candidates=1500, seed=0, n_random=100)


def test_a_d_optimal_plan_of_30_beats_every_one_of_100_random_sets():
    plan = _plan("d-optimal")
    assert plan.q_rad.shape == (30, 6)
    assert plan.indices["O1"] > plan.random_indices["O1"].max()
    assert plan.predicted_rms_mm < plan.random_rms_mm.min()
    assert plan.improvement > 0.10  # 15% at 5000 candidates (README); the 25% target is not met


def test_exchanging_on_o4_or_o5_only_improves_the_d_optimal_start():
    start = _plan("d-optimal").indices
    for criterion, key in (("o4", "O4"), ("o5", "O5")):
        assert _plan(criterion).indices[key] >= start[key] * (1 - 1e-12)


def test_workspace_constraints_hold_for_every_planned_pose():
    em = _em()
    constraints = P.Constraints(min_z_mm=300.0, instrument_position_mm=(2000.0, 0.0, 0.0),
                                instrument_range_mm=(1000.0, 3500.0))
    plan = P.plan_poses(em, 15, n_candidates=400, seed=2, constraints=constraints, n_random=5)
    tool = em.positions_mm(np.zeros(em.n_parameters), plan.q_rad)
    distance = np.linalg.norm(tool - [2000.0, 0.0, 0.0], axis=1)
    assert tool[:, 2].min() >= 300.0 and distance.min() >= 1000.0 and distance.max() <= 3500.0
    assert np.all(plan.q_rad >= em.lower_rad) and np.all(plan.q_rad <= em.upper_rad)


def test_plan_writes_q1_to_qn_in_rad_and_refuses_bad_options_in_one_line(tmp_path):
    out = tmp_path / "poses.csv"
    cmd = [sys.executable, "-m", "identification.cli", "plan", "--poses", "12", "--candidates", "300",
           "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "median of 100 random sets of 12" in proc.stdout
    lines = [line for line in out.read_text().splitlines() if not line.startswith("#")]
    assert lines[0] == "q1,q2,q3,q4,q5,q6" and len(lines) == 13
    q = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert np.all(q >= _em().lower_rad) and np.all(q <= _em().upper_rad)
    for bad, message in ((["--poses", "5"], "plan at least 9 poses"),
                         (["--poses", "12", "--instrument-range", "1,2"], "--instrument-position")):
        proc = subprocess.run([*cmd[:4], *bad, "--out", str(tmp_path / "bad.csv")], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "bad.csv").exists()


def test_the_command_line_lists_the_planning_criteria_without_importing_pinocchio():
    code = ("import sys; from identification.cli import _parser; _parser(); "
            "print(sorted(m for m in ('pinocchio', 'numpy', 'scipy', 'dask', 'tqdm') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert out.strip() == "[]"
    from identification.cli.plan import CRITERIA

    assert CRITERIA == P.CRITERIA


def test_a_full_pose_instrument_plans_the_30_parameters_and_predicts_less_error_than_a_point():
    em = _em()
    pose = P.plan_poses(em, 12, n_candidates=300, measurement="pose", seed=4, n_random=10)
    point = P.plan_poses(em, 12, n_candidates=300, measurement="point", seed=4, n_random=10)
    assert (pose.identifiable.count, point.identifiable.count) == (30, 25)
    assert pose.predicted_rms_mm < point.predicted_rms_mm  # orientations add information
    assert pose.predicted_rms_mm < pose.random_median_rms_mm


def test_the_design_bound_is_below_every_exact_design_of_a_tiny_problem():
    """Known answer: exhaustive search over every 3 of 10 candidates (2 rows, 3 parameters)."""
    rng = np.random.default_rng(5)
    rows = rng.normal(size=(10, 2, 3)) * np.array([1.0, 3.0, 0.2])
    v = rng.normal(size=(4, 3))
    tiny = dataclasses.replace(_design(), rows=rows, workspace=v.T @ v / 4)
    bound = P.design_bound(tiny, iterations=2000)
    assert bound.lower <= bound.phi and bound.phi - bound.lower < 1e-3 * bound.phi  # converged certificate
    exact = [P.predicted_rms_mm(tiny, np.array(s)) for s in itertools.combinations(range(10), 3)]
    assert bound.rms_mm(3) <= min(exact)
    assert bound.rms_mm(3) > 0.5 * min(exact)  # and not trivially loose


def test_no_planned_set_of_the_ta40_beats_the_design_bound():
    bound = P.design_bound(P.pool_design(_em(), 1500, seed=0))
    plan = _plan("heldout")
    assert bound.rms_mm(30) <= plan.predicted_rms_mm
    assert bound.rms_mm(30) <= plan.random_rms_mm.min()
    # README: the 25% at M = 30 is out of reach for any set of these candidates (17% is the
    # most), and the DETMAX plan is within 5% of the bound
    assert 1.0 - bound.rms_mm(30) / plan.random_median_rms_mm < 0.20
    assert plan.predicted_rms_mm < 1.05 * bound.rms_mm(30)


@pytest.mark.parametrize("criterion", ["o4", "o5"])
def test_the_spectral_bounds_hold_and_pick_the_pose_a_full_eigendecomposition_picks(criterion):
    """O4/O5 exchange (issue 22): both Schur-Horn bounds (the O(p^2) one and the tight one) are
    above every candidate's exact value, for an addition and for a member's removal, and the
    pose they lead to is np.argmax over every candidate's eigenvalues."""
    d = P.pool_design(_em(), 600, "point", seed=2)
    pool = P._Candidates.of(d.rows)
    for m in (30, 60):
        chosen = np.random.default_rng(m).choice(len(d.rows), m, replace=False)
        info = pool.blocks[chosen].sum(axis=0)
        others = np.setdiff1d(np.arange(len(d.rows)), chosen)
        for sign, which in ((1.0, others), (-1.0, chosen)):
            exact = P._spectral(criterion)(P._scaled_eigenvalues(info[None] + sign * pool.blocks[which]))
            for tight in (False, True):
                bound = P._spectral_upper_bound(info, d.rows[which], pool.squares[which], criterion, sign,
                                                tight)
                assert np.all(bound >= exact * (1 - 1e-12))
            assert P._best_change(info, pool, which, criterion, sign) == which[np.argmax(exact)]


@functools.cache
def _default_plan_of_30() -> tuple[P.Plan, float]:
    """``plan --poses 30`` (heldout, 5,000 candidates, seed 0) and the certified bound of its pool (mm)."""
    em = _em()
    plan = P.plan_poses(em, 30, n_random=5)
    pool = P.pool_design(em, 5000, "point", 0, None, 0.05, 500, plan.identifiable)
    return plan, P.design_bound(pool).rms_mm(30)


def _fresh_rms_mm(plan: P.Plan, errors: np.ndarray, fresh_q: np.ndarray) -> float:
    """The plan's Cramer-Rao RMS (0.05 mm noise) over the poses ``fresh_q``, with the Jacobian of
    the arm that carries ``errors``."""
    em, columns = _em(), list(plan.identifiable.indices)
    rows = em.jacobian(errors, plan.q_rad, columns=columns) / 0.05
    fresh = em.jacobian(errors, fresh_q, columns=columns)
    information = np.einsum("nip,niq->pq", rows, rows)
    moment = np.einsum("nip,niq->pq", fresh, fresh) / len(fresh_q)
    return float(np.sqrt(np.trace(np.linalg.solve(information, moment))))


def test_a_plan_holds_its_prediction_on_poses_it_has_never_seen_on_a_perturbed_arm():
    """The exchange minimises the predicted held-out error over its own workspace sample; on a
    fresh sample of 5,000 poses (another seed), with the Jacobian of an arm that carries every
    error (1 mm, 0.2 deg) rather than the nominal one it planned on, the 30-pose plan's
    Cramer-Rao RMS stays within 2% of what it stated and within 5% of the design bound (the
    continuous optimum, which no set of 30 beats): it does not fit its validation sample.
    Measured: stated 0.0454, fresh 0.0455, bound 0.0445 mm (1.02x)."""
    from identification.simulation import random_errors

    plan, bound = _default_plan_of_30()
    fresh_q = P.candidate_poses(_em(), 5000, seed=424242)
    for seed in range(2):
        rms = _fresh_rms_mm(plan, random_errors(_em(), np.random.default_rng(seed), 1.0, 0.2), fresh_q)
        assert abs(rms / plan.predicted_rms_mm - 1) < 0.02
        assert bound <= rms < 1.05 * bound


def test_a_plan_of_30_is_within_5_percent_of_the_bound_on_400_uniform_poses_it_never_saw():
    """Issue 22 item 4, as its independent check ran it: 400 poses uniform within the joint
    limits that neither the candidates nor the workspace sample hold (seed 8675309), the true
    Jacobian (of the nominal arm the plan was made on, and of an arm that carries every error,
    1 mm and 0.2 deg), and the 30-pose plan's Cramer-Rao RMS over them within 5% of the
    certified bound. Measured: 1.021x on both arms (0.0454 against 0.0445 mm), and 1.021 to
    1.026x on 400 poses of six other seeds; the issue's check had seen 1.063x."""
    from identification.simulation import random_errors

    plan, bound = _default_plan_of_30()
    fresh_q = P.candidate_poses(_em(), 400, seed=8675309)
    arms = [np.zeros(_em().n_parameters), random_errors(_em(), np.random.default_rng(11), 1.0, 0.2)]
    for errors in arms:
        assert _fresh_rms_mm(plan, errors, fresh_q) < 1.05 * bound


@pytest.mark.parametrize("criterion", ["heldout", "o5"])
def test_as_many_poses_as_candidates_plans_every_candidate(criterion):
    """``plan --poses K --candidates K`` stopped with 'internal error: attempt to get argmax of an
    empty sequence': the exchange looked for a candidate to add when none was left. Every
    candidate is the plan, and its predicted RMS is that of the whole pool."""
    plan = P.plan_poses(_em(), 20, criterion, n_candidates=20, seed=3, n_random=2)
    assert plan.selected.tolist() == list(range(20))
    assert np.isfinite(plan.predicted_rms_mm) and plan.predicted_rms_mm > 0
