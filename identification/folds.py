"""The rows a cross-validation uses: a seeded sample of a large data set
(:func:`cv_sample`) and its k folds (:func:`cv_folds`).

Both come from seeded generators, so a model's choice is the same on every run. They are
apart from the model selection (:mod:`identification.terms.selection`) that uses them so
that a geometric calibration, which cross-validates nothing, asks its questions ("is this
data set sampled?") without importing the joint terms (issue 22).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

__all__ = ["DEFAULT_FOLDS", "DEFAULT_SEED", "CV_MAX_POSES", "sampled", "cv_sample", "cv_folds"]

DEFAULT_FOLDS = 5
DEFAULT_SEED = 0
CV_MAX_POSES = 5_000
"""Above this many poses the models are cross-validated on a seeded sample of this many
poses: the choice is settled long before (the CV standard errors shrink as 1/sqrt(N)), and
cross-validating every candidate on 200,000 poses took 130 s and 1.6 GB. The chosen model
is then fitted on every row."""


def sampled(n_rows: int) -> bool:
    """Whether a data set of ``n_rows`` rows is cross-validated on a sample (:func:`cv_sample`)."""
    return n_rows > CV_MAX_POSES


def cv_sample(n_rows: int, seed: int = DEFAULT_SEED) -> NDArray[np.intp] | None:
    """The sorted rows to cross-validate on, or None for all of them (module constant
    :data:`CV_MAX_POSES`)."""
    if not sampled(n_rows):
        return None
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_rows, CV_MAX_POSES, replace=False)).astype(np.intp)


def cv_folds(n_rows: int, folds: int = DEFAULT_FOLDS, seed: int = DEFAULT_SEED) -> list[np.ndarray]:
    """k disjoint row sets covering 0 .. n_rows - 1, from a permutation seeded by ``seed``."""
    if folds < 2 or folds > n_rows:
        raise ParameterError(f"cross-validation needs 2 <= folds <= rows ({n_rows}), got {folds}")
    order = np.random.default_rng(seed).permutation(n_rows)
    return [np.sort(part) for part in np.array_split(order, folds)]
