"""The one root-mean-square of the project: of values, or of distances given as differences.

``rms(distances)`` for (N,) values and ``rms(differences)`` for (N, k) rows (per-pose
position differences, say) is the RMS of the rows' Euclidean norms: sqrt(mean_i |d_i|^2),
the RMS distance. Every RMS the packages, benchmarks and notebooks print or store is this
one, so the numbers agree to the last bit wherever they are shown.

:func:`median` and :func:`quantiles` are numpy's ``median`` and ``quantile`` (its default, linear
method), bit for bit, without the import of ``numpy.ma`` that numpy's first call of either makes
(10 ms of a 1,000-pose calibration's 0.3 s after the imports; issue 22). tests/test_metrics.py
checks them against numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rms", "median", "quantiles"]


def rms(values: ArrayLike) -> float:
    """sqrt(mean of squares) over the first axis: of the values (N,), or of the rows'
    squared norms for (N, k); NaN when there are none."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return float("nan")
    squares = v**2 if v.ndim == 1 else np.sum(v**2, axis=1)
    return float(np.sqrt(np.mean(squares)))


def median(values: ArrayLike, axis: int | None = None) -> NDArray[np.float64]:
    """``np.median(values, axis)`` of floats (of them all for None): the middle value of a
    partition, or the mean of the middle two; NaN where one is NaN."""
    v = np.asarray(values, dtype=float)
    if axis is None:
        v, axis = v.ravel(), 0
    n = v.shape[axis]
    if n == 0:
        return np.asarray(np.median(v, axis=axis))  # NaN, with numpy's warning
    half = n // 2
    middle = [half - 1, half] if n % 2 == 0 else [half]
    part = np.partition(v, middle + [n - 1], axis=axis)  # NaN sorts last
    value = np.mean(np.take(part, middle, axis=axis), axis=axis)
    last = np.take(part, n - 1, axis=axis)
    return np.asarray(np.where(np.isnan(last), last, value), dtype=np.float64)


def quantiles(values: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """``np.quantile(values, q)`` of floats (all of them), linear between order statistics
    (Hyndman and Fan's 7th): at virtual index (n - 1) q, the lerp that is exact at both ends;
    NaN if a value is NaN."""
    v = np.asarray(values, dtype=float).ravel()
    n, q = len(v), np.asarray(q, dtype=float)
    if n == 0:
        return np.asarray(np.quantile(v, q))  # numpy's refusal
    virtual = (n - 1) * q
    previous, following = np.floor(virtual), np.floor(virtual) + 1
    previous[virtual >= n - 1], following[virtual >= n - 1] = -1, -1
    previous[virtual < 0], following[virtual < 0] = 0, 0
    previous, following = previous.astype(np.intp), following.astype(np.intp)
    part = np.partition(v, sorted({0, n - 1} | {int(i) % n for i in np.r_[previous, following]}))
    gamma = virtual - previous
    a, b = part[previous], part[following]
    difference = b - a
    value = np.where(gamma >= 0.5, b - difference * (1 - gamma), a + difference * gamma)
    return np.asarray(np.full_like(value, np.nan) if np.isnan(part[n - 1]) else value, dtype=np.float64)
