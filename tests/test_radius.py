"""The radius of a 3-D (a position) or 2-D (a camera's pixel) normal error at a probability,
against independent computations: the chi-square quantile where the covariance is isotropic
(in 2-D its closed form -2 lambda ln(1 - P)), a quadrature of the exact CDF where it is not,
and fresh normal draws."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, optimize, special, stats

from identification.radius import normal_radius_quantile
from ta40_pin.errors import ParameterError


def _exact_cdf(t: float, eigenvalues: np.ndarray) -> float:
    """P(l1 z1^2 + l2 z2^2 + l3 z3^2 <= t) by a 2-D quadrature of the exact conditional:
    given z2, z3 inside the ellipse l2 z2^2 + l3 z3^2 <= t, P(l1 z1^2 <= t - ...) is an erf.
    With z2 = sqrt(t / l2) r cos(phi), z3 = sqrt(t / l3) r sin(phi) the region is the unit disc
    (a quarter of it, by symmetry)."""
    l1, l2, l3 = eigenvalues

    def integrand(r: float, phi: float) -> float:
        z2, z3 = np.sqrt(t / l2) * r * np.cos(phi), np.sqrt(t / l3) * r * np.sin(phi)
        density = np.exp(-0.5 * (z2**2 + z3**2)) / (2 * np.pi)
        return float(special.erf(np.sqrt(t * (1 - r**2) / (2 * l1))) * density * t / np.sqrt(l2 * l3) * r)

    value, _ = integrate.dblquad(integrand, 0.0, np.pi / 2, 0.0, 1.0, epsabs=1e-10, epsrel=1e-9)
    return 4 * value


def _exact_radius(eigenvalues: np.ndarray, probability: float) -> float:
    top = 50.0 * float(eigenvalues.sum())
    t = optimize.brentq(lambda s: _exact_cdf(s, eigenvalues) - probability, 1e-9 * top, top, xtol=1e-12)
    return float(np.sqrt(t))


def _covariance(eigenvalues, seed: int) -> np.ndarray:
    """A covariance with those eigenvalues, turned by a random rotation."""
    rotation, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return rotation @ np.diag(eigenvalues) @ rotation.T


@pytest.mark.parametrize("probability", [0.5, 0.9, 0.95, 0.99])
def test_the_radius_of_an_isotropic_normal_is_the_chi_square_quantile(probability):
    variance_mm2 = 0.05**2
    radius = normal_radius_quantile(np.eye(3)[None] * variance_mm2, probability)
    exact = np.sqrt(variance_mm2 * stats.chi2.ppf(probability, 3))
    assert radius[0] == pytest.approx(exact, rel=1e-4)


@pytest.mark.parametrize("eigenvalues", [(0.003, 0.0029, 0.0035), (0.1, 0.01, 0.001), (4.0, 0.003, 0.003)])
@pytest.mark.parametrize("probability", [0.9, 0.95])
def test_the_radius_of_an_anisotropic_normal_matches_a_quadrature_of_its_exact_cdf(eigenvalues, probability):
    lam = np.array(eigenvalues)
    radius = normal_radius_quantile(_covariance(lam, 3)[None], probability)[0]
    assert radius == pytest.approx(_exact_radius(lam, probability), rel=1e-4)


def test_the_radius_holds_the_stated_share_of_fresh_normal_draws():
    """An empirical check with draws of its own (another seed, another generator call)."""
    covariances = np.stack([_covariance((0.02, 0.005, 0.001), seed) for seed in range(4)])
    radius = normal_radius_quantile(covariances, 0.95)
    rng = np.random.default_rng(77)
    for covariance, r in zip(covariances, radius):
        draws = rng.multivariate_normal(np.zeros(3), covariance, 200_000)
        assert np.mean(np.linalg.norm(draws, axis=1) <= r) == pytest.approx(0.95, abs=0.003)


def _exact_cdf_2d(t: float, eigenvalues: np.ndarray) -> float:
    """P(l1 z1^2 + l2 z2^2 <= t) by a 1-D quadrature over z2 of the exact conditional erf."""
    l1, l2 = eigenvalues
    edge = np.sqrt(t / l2)

    def integrand(z2: float) -> float:
        return float(special.erf(np.sqrt(max(t - l2 * z2**2, 0.0) / (2 * l1))) * stats.norm.pdf(z2))

    return 2 * integrate.quad(integrand, 0.0, edge, epsabs=1e-12, epsrel=1e-10)[0]


def _covariance_2d(eigenvalues, seed: int) -> np.ndarray:
    angle = np.random.default_rng(seed).uniform(0, np.pi)
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return turn @ np.diag(eigenvalues) @ turn.T


@pytest.mark.parametrize("probability", [0.5, 0.9, 0.95, 0.99])
def test_the_radius_of_an_isotropic_pixel_normal_is_its_closed_form(probability):
    variance_px2 = 0.3**2
    radius = normal_radius_quantile(np.eye(2)[None] * variance_px2, probability)
    assert radius[0] == pytest.approx(np.sqrt(-2 * variance_px2 * np.log(1 - probability)), rel=1e-6)


@pytest.mark.parametrize("eigenvalues", [(0.09, 0.1), (1.0, 0.01), (0.25, 0.0009)])
@pytest.mark.parametrize("probability", [0.9, 0.95])
def test_the_radius_of_an_anisotropic_pixel_normal_matches_a_quadrature_of_its_exact_cdf(eigenvalues,
                                                                                        probability):
    lam = np.array(eigenvalues)
    radius = normal_radius_quantile(_covariance_2d(lam, 5)[None], probability)[0]
    assert _exact_cdf_2d(radius**2, lam) == pytest.approx(probability, abs=1e-6)


def test_the_pixel_radius_holds_the_stated_share_of_fresh_normal_draws():
    covariances = np.stack([_covariance_2d((0.2, 0.02), seed) for seed in range(4)])
    radius = normal_radius_quantile(covariances, 0.95)
    rng = np.random.default_rng(78)
    for covariance, r in zip(covariances, radius):
        draws = rng.multivariate_normal(np.zeros(2), covariance, 200_000)
        assert np.mean(np.linalg.norm(draws, axis=1) <= r) == pytest.approx(0.95, abs=0.003)


def test_a_probability_outside_zero_one_is_refused_by_name():
    with pytest.raises(ParameterError, match="interval probability"):
        normal_radius_quantile(np.eye(3)[None], 1.5)


def test_rows_across_blocks_get_the_radius_each_would_get_alone(monkeypatch):
    """The quantile is computed BLOCK_ROWS rows at a time, Newton continuing only on the rows
    not yet converged: each row's radius is the one it gets alone."""
    import identification.radius as radius_module

    rng = np.random.default_rng(3)
    covariances = np.array([_covariance(lam, seed) for seed, lam in
                            enumerate(rng.uniform(0.01, 1.0, (23, 3)))])
    alone = np.array([normal_radius_quantile(c[None], 0.95)[0] for c in covariances])
    monkeypatch.setattr(radius_module, "BLOCK_ROWS", 5)
    np.testing.assert_allclose(normal_radius_quantile(covariances, 0.95), alone, rtol=1e-9)
    assert radius_module.normal_cdf_of_radius(np.linalg.eigvalsh(covariances), alone) == pytest.approx(0.95,
                                                                                                       abs=1e-8)
