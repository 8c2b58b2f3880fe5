"""The in-house Levenberg-Marquardt against scipy's MINPACK on the same problems."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from identification.error_model import ErrorModel
from identification.estimation import register_points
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


def test_calibration_problem_matches_minpack():
    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=60, n_heldout=1, noise_mm=0.05, seed=2)
    q, measured = ex.calibration.q_rad, ex.calibration.positions_mm
    idx = list(analytical_elimination(em).indices)
    reg = register_points(em.positions_mm(np.zeros(42), q), measured)

    def fun(y):
        x = np.zeros(42)
        x[idx] = y
        p, jac = em.evaluate(x, q)
        jac_instrument = np.einsum("ij,njp->nip", reg.rotation, jac[:, :, idx])
        return (reg.apply(p) - measured).ravel(), jac_instrument.reshape(-1, len(idx))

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
