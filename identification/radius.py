"""The radius within which a 3-D normal error falls with a given probability.

A new measurement at a pose differs from the prediction by e ~ N(0, S), S the 3 x 3 sum of
the model's position covariance J C J^T and the fit's scatter s^2 I. Write e = L z with
z ~ N(0, I) in S's eigenbasis: |e|^2 = |z|^2 u^T Lambda u, u = z / |z| uniform on the sphere
and |z|^2 ~ chi2_3 independent of it (Lambda the eigenvalues of S, mm^2). So

    P(|e| <= r) = E_u[ F3(r^2 / (u^T Lambda u)) ],   F3 the chi-square CDF with 3 degrees,
    F3(x) = erf(sqrt(x / 2)) - sqrt(2 x / pi) exp(-x / 2),

an exact CDF (a generalized chi-square's; equal eigenvalues give lambda chi2_3(P)). The
mean over the sphere is a fixed Gauss-Legendre product rule on one octant (the integrand is
even in each coordinate), and :func:`normal_radius_quantile` inverts it by Newton's method on
r^2, from Patnaik's (1949) scaled chi-square, kept between the radii of the isotropic normals
with the smallest and the largest eigenvalue, which bracket it. Tests check it against an
independent 2-D quadrature of the CDF and against draws.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

__all__ = ["normal_radius_quantile"]

Array = NDArray[np.float64]

POLAR_NODES, AZIMUTH_NODES = 64, 16
"""Gauss-Legendre nodes in cos(polar angle) on [0, 1] and in azimuth on [0, pi/2]."""
NEWTON_STEPS = 12
"""At most this many Newton steps on r^2 (quadratic convergence from a start within a few per
cent: three or four reach 1e-9 in probability)."""


@functools.cache
def _octant_rule() -> tuple[Array, Array]:
    """(u^2 (M, 3), weights (M,) summing to 1): the uniform mean over the sphere's octant."""
    c, wc = np.polynomial.legendre.leggauss(POLAR_NODES)
    a, wa = np.polynomial.legendre.leggauss(AZIMUTH_NODES)
    cos_polar, w_polar = 0.5 * (c + 1), 0.5 * wc
    azimuth, w_azimuth = np.pi / 4 * (a + 1), np.pi / 4 * wa
    cp, az = np.meshgrid(cos_polar, azimuth, indexing="ij")
    sin2 = 1 - cp**2
    squares = np.stack([sin2 * np.cos(az) ** 2, sin2 * np.sin(az) ** 2, cp**2], axis=-1).reshape(-1, 3)
    weights = np.outer(w_polar, w_azimuth).ravel() / (np.pi / 2)
    return squares, weights


def _chi2_3_cdf(x: Array) -> Array:
    from scipy import special  # imported when a bound is asked for: not with every model.json

    return np.asarray(special.erf(np.sqrt(x / 2)) - np.sqrt(2 * x / np.pi) * np.exp(-x / 2))


def _cdf_and_density(spread: Array, t: Array) -> tuple[Array, Array]:
    """P(|e|^2 <= t) and its derivative in t, (N,) each; ``spread`` (N, M) u^T Lambda u."""
    _, weights = _octant_rule()
    x = t[:, None] / spread
    density = np.sqrt(x / (2 * np.pi)) * np.exp(-x / 2) / spread  # chi2_3's, over t
    return _chi2_3_cdf(x) @ weights, density @ weights


def normal_cdf_of_radius(eigenvalues: Array, radius: Array) -> Array:
    """P(|e| <= radius[v]) (N,) for e with covariance eigenvalues (N, 3), mm^2 (module docstring)."""
    spread = np.asarray(eigenvalues, float) @ _octant_rule()[0].T  # (N, M): u^T Lambda u
    return _cdf_and_density(spread, np.asarray(radius, float) ** 2)[0]


def _chi2_quantile(probability: float, dof: Array | float) -> Array:
    """The chi-square quantile with ``dof`` degrees of freedom: 2 P^-1(dof / 2, probability)."""
    from scipy import special

    return np.asarray(2 * special.gammaincinv(np.asarray(dof) / 2, probability))


def normal_radius_quantile(covariance: Array, probability: float) -> Array:
    """r (N,) mm with P(|e| <= r) = ``probability`` for e ~ N(0, covariance[v]), covariance
    (N, 3, 3) in mm^2 (module docstring)."""
    if not 0.0 < probability < 1.0:
        raise ParameterError(f"the interval probability must be between 0 and 1 (e.g. 0.95), "
                             f"not {probability!r}")
    eigenvalues = np.linalg.eigvalsh(np.asarray(covariance, float))
    eigenvalues = np.maximum(eigenvalues, 1e-12 * eigenvalues[:, -1:] + 1e-300)
    isotropic = _chi2_quantile(probability, 3.0)
    low, high = eigenvalues[:, 0] * isotropic, eigenvalues[:, -1] * isotropic
    scale = np.sum(eigenvalues**2, axis=1) / np.sum(eigenvalues, axis=1)  # Patnaik: t ~ scale chi2_dof
    t = scale * _chi2_quantile(probability, np.sum(eigenvalues, axis=1) / scale)
    spread = eigenvalues @ _octant_rule()[0].T
    for _ in range(NEWTON_STEPS):
        cdf, density = _cdf_and_density(spread, t)
        if np.max(np.abs(cdf - probability)) < 1e-9:
            break
        t = np.clip(t - (cdf - probability) / density, low, high)
    return np.asarray(np.sqrt(t))
