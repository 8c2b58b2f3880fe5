"""The in-house Levenberg-Marquardt against scipy's MINPACK on the same problems."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from identification.estimation import register_points
from identification.kinematic_errors import ErrorModel
from identification.redundancy import analytical_elimination
from identification.simulation import simulate
from identification.solver import levenberg_marquardt
from ta40_pin import load_ta40


def _rosenbrock(x):
    r = np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])
    jac = np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])
    return r, jac


def test_rosenbrock_from_far_away_reaches_the_known_minimum():
    solution = levenberg_marquardt(_rosenbrock, np.array([-1.2, 1.0]))
    assert solution.converged
    np.testing.assert_allclose(solution.x, [1.0, 1.0], atol=1e-10)


def _exponential_fit():
    t = np.linspace(0, 4, 40)
    y = 3.0 * np.exp(-1.3 * t) + 0.5 + 0.01 * np.random.default_rng(0).normal(size=t.size)

    def fun(p):
        e = np.exp(-p[1] * t)
        r = p[0] * e + p[2] - y
        return r, np.stack([e, -p[0] * t * e, np.ones_like(t)], axis=1)

    return fun


@pytest.mark.parametrize("x0", [[1.0, 1.0, 0.0], [10.0, 0.1, -3.0]])
def test_noisy_fit_matches_minpack(x0):
    fun = _exponential_fit()
    ours = levenberg_marquardt(fun, np.array(x0))
    ref = scipy.optimize.least_squares(lambda p: fun(p)[0], x0, jac=lambda p: fun(p)[1],
                                       method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert ours.converged
    np.testing.assert_allclose(ours.x, ref.x, rtol=1e-8)


def _registered_problem(em, q, measured, idx):
    """(residual, Jacobian) of the parameters ``idx`` over the registered nominal model."""
    reg = register_points(em.positions_mm(np.zeros(em.n_parameters), q), measured)

    def fun(y):
        x = np.zeros(em.n_parameters)
        x[idx] = y
        p, jac = em.evaluate(x, q)
        jac_instrument = np.einsum("ij,njp->nip", reg.rotation, jac[:, :, idx])
        return (reg.apply(p) - measured).ravel(), jac_instrument.reshape(-1, len(idx))

    return fun


def test_calibration_problem_matches_minpack():
    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=60, n_heldout=1, noise_mm=0.05, seed=2)
    q, measured = ex.calibration.q_rad, ex.calibration.positions_mm
    idx = list(analytical_elimination(em).indices)
    fun = _registered_problem(em, q, measured, idx)
    ours = levenberg_marquardt(fun, np.zeros(len(idx)))
    ref = scipy.optimize.least_squares(lambda y: fun(y)[0], np.zeros(len(idx)),
                                       jac=lambda y: fun(y)[1], method="lm", x_scale="jac",
                                       xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert ours.converged
    assert ours.cost == pytest.approx(2 * ref.cost, rel=1e-10)  # scipy's cost is half the sum
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-8)


def test_a_budget_too_small_is_reported_as_not_converged():
    solution = levenberg_marquardt(_rosenbrock, np.array([-1.2, 1.0]), max_evaluations=3)
    assert not solution.converged
    assert "without converging" in solution.message


def _frozen_torso_problem(complete: bool):
    """A TA-40 whose joint 1 moves by 1e-4 rad, as a residual function over the registered
    nominal model; ``complete``: all 42 errors but the exactly zero columns."""
    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=100, n_heldout=1, noise_mm=0.05, seed=1, frozen_joints={0: 1e-4})
    q, measured = ex.calibration.q_rad, ex.calibration.positions_mm
    jac0 = em.jacobian(np.zeros(42), q).reshape(-1, 42)
    idx = np.flatnonzero(np.linalg.norm(jac0, axis=0) > 1e-9) if complete else np.array(
        analytical_elimination(em).indices)
    return _registered_problem(em, q, measured, idx), len(idx)


@pytest.mark.slow
@pytest.mark.parametrize("complete", [False, True], ids=["identifiable set", "complete redundant model"])
def test_an_ill_conditioned_real_arm_problem_converges_where_scipy_does(complete):
    """A near-frozen joint (condition number ~1e5, or a rank-deficient complete model): the
    solver converges within its adaptive budget to scipy's trust-region cost."""
    fun, p = _frozen_torso_problem(complete)
    ours = levenberg_marquardt(fun, np.zeros(p))
    ref = scipy.optimize.least_squares(lambda y: fun(y)[0], np.zeros(p), jac=lambda y: fun(y)[1],
                                       x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    assert ref.success and ours.converged, ours.message
    assert ours.evaluations < 100 * (p + 1)
    assert ours.cost <= 2 * ref.cost * (1 + 1e-6)


def test_a_duplicated_column_does_not_stop_the_solver():
    t = np.linspace(0.0, 1.0, 30)
    y = 2.0 + 3.0 * t + 0.01 * np.random.default_rng(1).normal(size=30)

    def fun(p):  # p[0] and p[1] are the same parameter: only their sum is determined
        r = p[0] + p[1] + p[2] * t - y
        return r, np.stack([np.ones_like(t), np.ones_like(t), t], axis=1)

    solution = levenberg_marquardt(fun, np.zeros(3))
    assert solution.converged
    ref = np.polyfit(t, y, 1)
    assert solution.x[0] + solution.x[1] == pytest.approx(ref[1], abs=1e-9)
    assert solution.x[2] == pytest.approx(ref[0], abs=1e-9)
