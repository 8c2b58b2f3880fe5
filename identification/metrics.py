"""The one root-mean-square of the project: of values, or of distances given as differences.

``rms(distances)`` for (N,) values and ``rms(differences)`` for (N, k) rows (per-pose
position differences, say) is the RMS of the rows' Euclidean norms: sqrt(mean_i |d_i|^2),
the RMS distance. Every RMS the packages, benchmarks and notebooks print or store is this
one, so the numbers agree to the last bit wherever they are shown.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["rms"]


def rms(values: ArrayLike) -> float:
    """sqrt(mean of squares) over the first axis: of the values (N,), or of the rows'
    squared norms for (N, k); NaN when there are none."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return float("nan")
    squares = v**2 if v.ndim == 1 else np.sum(v**2, axis=1)
    return float(np.sqrt(np.mean(squares)))
