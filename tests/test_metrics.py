"""The one RMS helper (identification.metrics.rms), against known answers, and the rule
that it is the only one: no other sqrt-of-mean in the packages, benchmarks or notebooks; the
median and quantiles, against numpy's to the bit."""

from __future__ import annotations

import re

import numpy as np
import pytest

from identification.metrics import median, quantiles, rms

from .conftest import REPO


def _samples(rng: np.random.Generator, n: int) -> np.ndarray:
    """n values over ten decades, with ties, a NaN or an inf now and then."""
    values = rng.standard_normal(n) * 10 ** rng.uniform(-5, 5)
    if rng.random() < 0.2:
        values = np.round(values, 1)
    for special in (np.nan, np.inf):
        if n > 3 and rng.random() < 0.1:
            values[rng.integers(n)] = special
    return values


@pytest.mark.parametrize("seed", range(4))
def test_median_and_quantiles_are_numpys_to_the_bit(seed):
    """Any count (even, odd, one), ties, NaN and inf; along axis 0 of rows too."""
    rng = np.random.default_rng(seed)
    for trial in range(300):
        values = _samples(rng, int(rng.integers(1, 80)) if trial % 10 else int(rng.integers(1, 3000)))
        q = [0.25, 0.75] if trial % 3 else [*rng.uniform(0, 1, 4), 0.0, 0.5, 1.0]
        with np.errstate(invalid="ignore"):
            np.testing.assert_array_equal(quantiles(values, q), np.quantile(values, q))
        np.testing.assert_array_equal(median(values), np.median(values))
        rows = np.c_[values, -values, 3 * values]
        np.testing.assert_array_equal(median(rows, axis=0), np.median(rows, axis=0))


def test_rms_of_values_and_of_distances_given_as_differences():
    assert rms([1.0, 7.0]) == pytest.approx(5.0)  # sqrt((1 + 49) / 2)
    assert rms(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 5.0]])) == pytest.approx(5.0)  # both rows 5 long
    assert rms(np.array([[6.0, 8.0], [0.0, 0.0]])) == pytest.approx(np.sqrt(50.0))  # 10 and 0
    assert np.isnan(rms(np.zeros((0, 3))))


def test_rms_of_row_norms_is_the_rms_distance():
    d = np.random.default_rng(1).normal(size=(50, 3))
    assert rms(d) == pytest.approx(rms(np.linalg.norm(d, axis=1)), rel=1e-14)


SQRT_OF_MEAN = re.compile(r"sqrt\(\s*(np\.)?mean\(|sqrt\(\(.*\)\.mean\(\)\)|sqrt\(np\.mean\(")


def test_no_other_rms_copy_in_the_packages_benchmarks_or_notebooks():
    allowed = {REPO / "identification" / "metrics.py"}
    folders = ("ta40_pin", "identification", "benchmarks", "notebooks")
    copies = [f"{path.relative_to(REPO)}:{n}" for folder in folders for path in (REPO / folder).rglob("*.py")
              if path not in allowed
              for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
              if SQRT_OF_MEAN.search(line)]
    assert copies == [], f"an RMS computed by hand (use identification.metrics.rms): {copies}"
