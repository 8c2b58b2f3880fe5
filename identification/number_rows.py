"""Rows of numbers as CSV text, each number as Python writes it, for the large per-pose tables
(``poses.csv``, ``predict``'s and ``compensate``'s outputs, ``plan``'s poses).

An integer is written as ``str`` writes it, a float as ``repr`` does: the shortest text that
reads back to the same float. At 100,000 rows of 15 floats, ``repr`` costs about a second;
orjson (Rust) writes the same digits about five times faster. Its notation is ``repr``'s
where ``repr`` writes no exponent, for 0 and 1e-4 <= |x| < 1e16; outside (orjson writes
``0.00001`` and ``1e-6`` where ``repr`` writes ``1e-05`` and ``1e-06``, ``null`` for NaN), a
row holding such a number is written by ``repr``, in its place. The text is the same, byte
for byte, as ``repr``'s (tests/test_number_rows.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["format_rows"]

REPR_FIXED = (1e-4, 1e16)
"""The magnitudes (besides 0) that ``repr`` writes without an exponent: from the first, below
the second."""


def format_rows(*blocks: NDArray[Any]) -> str:
    """The CSV lines of ``blocks`` side by side, each line ending in a newline ("" for no rows).

    Args:
        blocks: Each (N,) or (N, k); an integer or boolean block's numbers are written as
            integers (``str(int(x))``), any other's as ``repr(float(x))``.

    Returns:
        N lines, numbers separated by commas.
    """
    columns = [block if block.ndim == 2 else block[:, None] for block in map(np.asarray, blocks)]
    n_rows = len(columns[0])
    cells = np.empty((n_rows, sum(c.shape[1] for c in columns)), object)  # Python ints and floats
    by_repr = np.zeros(n_rows, bool)
    first = 0
    for c in columns:
        if c.dtype == bool or np.issubdtype(c.dtype, np.integer):
            cells[:, first:first + c.shape[1]] = c.astype(np.int64)
        else:
            c = c.astype(np.float64, copy=False)
            cells[:, first:first + c.shape[1]] = c
            by_repr |= _exponent_or_not_finite(c)
        first += c.shape[1]
    rows = cells.tolist()
    pieces, start = [], 0
    for i in np.flatnonzero(by_repr).tolist():
        pieces += [_fast_lines(rows[start:i]), ",".join(map(repr, rows[i])) + "\n"]
        start = i + 1
    pieces.append(_fast_lines(rows[start:]))
    return "".join(pieces)


def _exponent_or_not_finite(values: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(N,) the rows of ``values`` (N, k) holding a number ``repr`` writes with an exponent, or NaN
    or an infinity: ``orjson`` writes them otherwise."""
    magnitude = np.abs(values)
    fixed = (magnitude < REPR_FIXED[1]) & ((magnitude >= REPR_FIXED[0]) | (magnitude == 0))
    return ~fixed.all(axis=1)  # NaN compares False: not fixed


def _fast_lines(rows: list[list[int | float]]) -> str:
    """The lines of ``rows`` by orjson (every float ``repr`` writes without an exponent)."""
    import orjson  # here only: only the commands writing a table pay for its import (about 2 ms)

    if not rows:
        return ""
    return orjson.dumps(rows)[2:-2].replace(b"],[", b"\n").decode() + "\n"
