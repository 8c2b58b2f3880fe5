"""Observability indices of a pose set, from the singular values of the identification Jacobian.

With s_1 >= ... >= s_L the singular values of the column-scaled (unit-norm columns)
identification Jacobian stacked over m poses, L identifiable parameters:

* O1 = (s_1 s_2 ... s_L)^(1/L) / sqrt(m)   Borm & Menq (D-optimality); root over L, not m
* O2 = s_L / s_1                           Driels & Pathre (inverse condition number)
* O3 = s_L                                 Nahvi et al. (E-optimality)
* O4 = s_L^2 / s_1                         Nahvi & Hollerbach (noise amplification index)
* O5 = 1 / (1/s_1 + ... + 1/s_L)           Sun & Hollerbach

These are singular values of J itself, not of J^T J. The numbering is the one of Sun &
Hollerbach's comparison ("Observability index selection for robot calibration", ICRA
2008); other papers number them differently, so the names are spelled out in every output.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["observability_indices", "INDEX_NAMES"]

INDEX_NAMES = {
    "O1": "D-optimality, (prod s)^(1/L)/sqrt(m) (Borm & Menq)",
    "O2": "inverse condition number s_L/s_1 (Driels & Pathre)",
    "O3": "smallest singular value s_L (Nahvi et al.)",
    "O4": "noise amplification s_L^2/s_1 (Nahvi & Hollerbach)",
    "O5": "1/sum(1/s_i) (Sun & Hollerbach)",
}


def observability_indices(singular_values: ArrayLike, n_poses: int) -> dict[str, float]:
    """O1..O5 from the singular values of the scaled Jacobian over ``n_poses`` poses."""
    s = np.sort(np.asarray(singular_values, float))[::-1]
    if s.size == 0 or s[-1] <= 0:
        return {name: 0.0 for name in INDEX_NAMES}
    return {
        "O1": float(np.exp(np.mean(np.log(s))) / np.sqrt(n_poses)),
        "O2": float(s[-1] / s[0]),
        "O3": float(s[-1]),
        "O4": float(s[-1] ** 2 / s[0]),
        "O5": float(1.0 / np.sum(1.0 / s)),
    }
