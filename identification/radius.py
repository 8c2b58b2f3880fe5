"""The radius within which a 3-D (a position, mm) or 2-D (a pixel, px) normal error falls
with a given probability.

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

In two dimensions (a camera's pixel: e ~ N(0, J C J^T + s^2 I), 2 x 2, px^2) the same holds
with u uniform on the circle and chi2_2, F2(x) = 1 - exp(-x / 2): the mean over the circle is
a Gauss-Legendre rule in the angle on one quadrant; equal eigenvalues give
r^2 = lambda chi2_2(P) = -2 lambda ln(1 - P) exactly.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

__all__ = ["normal_radius_quantile"]

Array = NDArray[np.float64]

POLAR_NODES, AZIMUTH_NODES = 32, 16
"""Gauss-Legendre nodes in cos(polar angle) on [0, 1] and in azimuth on [0, pi/2]."""
ANGLE_NODES = 64
"""Gauss-Legendre nodes in the angle on [0, pi/2], in two dimensions."""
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


@functools.cache
def _quadrant_rule() -> tuple[Array, Array]:
    """(u^2 (M, 2), weights (M,) summing to 1): the uniform mean over the circle's quadrant."""
    a, wa = np.polynomial.legendre.leggauss(ANGLE_NODES)
    angle = np.pi / 4 * (a + 1)
    return np.stack([np.cos(angle) ** 2, np.sin(angle) ** 2], axis=-1), wa / 2


def _rule(dimension: int) -> tuple[Array, Array]:
    if dimension not in (2, 3):
        raise ParameterError(f"a normal radius is computed in 2 or 3 dimensions, not {dimension}")
    return _octant_rule() if dimension == 3 else _quadrant_rule()


def _chi2_cdf_and_density(x: Array, dimension: int) -> tuple[Array, Array]:
    """chi2's CDF and density at ``x`` with 3 or 2 degrees of freedom (module docstring)."""
    if dimension == 2:
        return 1 - np.exp(-x / 2), np.exp(-x / 2) / 2
    from scipy import special  # imported when a bound is asked for: not with every model.json

    root = np.sqrt(0.5 * x)
    density = root * np.exp(-0.5 * x) / np.sqrt(np.pi)  # sqrt(x / (2 pi)) exp(-x / 2)
    return np.asarray(special.erf(root) - 2 * density), density


def _cdf_and_density(spread: Array, t: Array, dimension: int = 3) -> tuple[Array, Array]:
    """P(|e|^2 <= t) and its derivative in t, (N,) each; ``spread`` (N, M) u^T Lambda u."""
    _, weights = _rule(dimension)
    x = t[:, None] / spread
    cdf, density = _chi2_cdf_and_density(x, dimension)
    return cdf @ weights, (density / spread) @ weights  # the density over t


def normal_cdf_of_radius(eigenvalues: Array, radius: Array) -> Array:
    """P(|e| <= radius[v]) (N,) for e with covariance eigenvalues (N, d), d = 3 (mm^2) or 2
    (px^2) (module docstring); :data:`BLOCK_ROWS` rows at a time."""
    eigenvalues = np.asarray(eigenvalues, float)
    squares = np.broadcast_to(np.asarray(radius, float) ** 2, eigenvalues.shape[:1])
    dimension = eigenvalues.shape[-1]
    out = np.empty(len(eigenvalues))
    for rows in _blocks(len(eigenvalues)):
        spread = eigenvalues[rows] @ _rule(dimension)[0].T  # (rows, M): u^T Lambda u
        out[rows] = _cdf_and_density(spread, squares[rows], dimension)[0]
    return out


BLOCK_ROWS = 4096
"""Rows evaluated together: the rule's M nodes make (rows, M) arrays (4096 x 1024 doubles, 32 MB),
so the memory does not grow with the number of poses."""


def _blocks(count: int) -> list[slice]:
    return [slice(start, min(start + BLOCK_ROWS, count)) for start in range(0, count, BLOCK_ROWS)]


def _chi2_quantile(probability: float, dof: Array | float) -> Array:
    """The chi-square quantile with ``dof`` degrees of freedom: 2 P^-1(dof / 2, probability)."""
    from scipy import special

    return np.asarray(2 * special.gammaincinv(np.asarray(dof) / 2, probability))


def normal_radius_quantile(covariance: Array, probability: float) -> Array:
    """r (N,) with P(|e| <= r) = ``probability`` for e ~ N(0, covariance[v]), covariance
    (N, 3, 3) in mm^2 (r in mm) or (N, 2, 2) in px^2 (a pixel: r in px) (module docstring)."""
    if not 0.0 < probability < 1.0:
        raise ParameterError(f"the interval probability must be between 0 and 1 (e.g. 0.95), "
                             f"not {probability!r}")
    eigenvalues = np.linalg.eigvalsh(np.asarray(covariance, float))
    eigenvalues = np.maximum(eigenvalues, 1e-12 * eigenvalues[:, -1:] + 1e-300)
    out = np.empty(len(eigenvalues))
    for rows in _blocks(len(eigenvalues)):
        out[rows] = _radius_squared(eigenvalues[rows], probability)
    return np.sqrt(out)


def _radius_squared(eigenvalues: Array, probability: float) -> Array:
    """r^2 (N,) of :func:`normal_radius_quantile` for eigenvalues (N, d), ascending: Newton on
    the rows not yet within 1e-9 in probability."""
    dimension = eigenvalues.shape[-1]
    isotropic = _chi2_quantile(probability, float(dimension))
    low, high = eigenvalues[:, 0] * isotropic, eigenvalues[:, -1] * isotropic
    scale = np.sum(eigenvalues**2, axis=1) / np.sum(eigenvalues, axis=1)  # Patnaik: t ~ scale chi2_dof
    t = scale * _chi2_quantile(probability, np.sum(eigenvalues, axis=1) / scale)
    spread = eigenvalues @ _rule(dimension)[0].T
    active = np.arange(len(t))
    for _ in range(NEWTON_STEPS):
        cdf, density = _cdf_and_density(spread[active], t[active], dimension)
        open_ = np.abs(cdf - probability) >= 1e-9
        if not open_.any():
            break
        active, cdf, density = active[open_], cdf[open_], density[open_]
        t[active] = np.clip(t[active] - (cdf - probability) / density, low[active], high[active])
    return np.asarray(t)
