"""Rows of numbers as CSV text, each number as Python writes it, for the large per-pose tables
(``poses.csv``, ``predict``'s and ``compensate``'s outputs, ``plan``'s poses): :func:`csv_table`
writes a whole table, :func:`format_rows` its lines of numbers.

An integer is written as ``str`` writes it, a float as ``repr`` does: the shortest text that
reads back to the same float. At 100,000 rows of 15 floats, ``repr`` costs 1.4-2.7 s inside
``calibrate`` on a loaded 2-core machine; orjson (Rust) writes the same digits, and the whole
table takes 0.4-0.6 s. orjson's notation is ``repr``'s where ``repr`` writes no exponent: 0 and
1e-4 <= |x| < 1e16. Any other number (orjson writes ``0.00001`` and ``1e-6`` where ``repr``
writes ``1e-05`` and ``1e-06``, and ``null`` for NaN) goes to orjson as ``repr``'s text, a
string, and its quotes are taken out afterwards. No other string is in the table, and orjson
escapes none of the characters ``repr`` writes. The text is byte for byte ``repr``'s
(tests/test_number_rows.py).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["csv_table", "format_rows"]

REPR_FIXED = (1e-4, 1e16)
"""The magnitudes (besides 0) that ``repr`` writes without an exponent: from the first, below
the second. Above, orjson's exponent notation was repr's in 5 million random floats, but the
bound is repr's own rule and costs nothing: no position or angle comes near 1e16."""


def csv_table(columns: Sequence[str], *blocks: NDArray[Any], comments: Sequence[str] = ()) -> str:
    """A whole CSV table: a ``# comment`` line per comment, the header, then the rows of ``blocks``.

    Args:
        columns: The header's column names, one per column of ``blocks``.
        blocks: The numbers, as :func:`format_rows` takes them.
        comments: Text written before the header, each of its lines after ``"# "`` (a path
            in a note may hold a newline: the line after it stays a comment).

    Returns:
        The text, every line ending in a newline.

    Raises:
        ValueError: The names are not one per column.
    """
    width = sum(1 if np.ndim(block) == 1 else np.shape(block)[1] for block in blocks)
    if width != len(columns):
        raise ValueError(f"{len(columns)} column names for {width} columns of numbers")
    lines = [line for comment in comments for line in comment.splitlines() or [""]]
    return "".join(f"# {line}\n" for line in lines) + ",".join(columns) + "\n" + format_rows(*blocks)


def format_rows(*blocks: NDArray[Any]) -> str:
    """The CSV lines of ``blocks`` side by side, each line ending in a newline ("" for no rows).

    Args:
        blocks: Each (N,) or (N, k); an integer or boolean block's numbers are written as
            integers (``str(int(x))``), any other's as ``repr(float(x))``.

    Returns:
        N lines, numbers separated by commas.
    """
    import orjson  # here only: only the commands writing a table pay for its import (about 2 ms)

    columns = [block if block.ndim == 2 else block[:, None] for block in map(np.asarray, blocks)]
    cells = np.empty((len(columns[0]), sum(c.shape[1] for c in columns)), object)  # Python ints, floats
    quoted = False
    first = 0
    for c in columns:
        into = cells[:, first:first + c.shape[1]]
        first += c.shape[1]
        if c.dtype == bool or np.issubdtype(c.dtype, np.integer):
            into[...] = c.astype(np.int64) if c.dtype == bool else c
            continue
        c = c.astype(np.float64, copy=False)
        into[...] = c
        odd = np.nonzero(_exponent_or_not_finite(c))
        if len(odd[0]):  # repr's text, a string: orjson quotes it, the quotes are taken out below
            into[odd] = [repr(x) for x in c[odd].tolist()]
            quoted = True
    if not len(cells):
        return ""
    with _collector_paused():  # until the lists are freed again
        rows = cells.tolist()
        rows.append([])  # "[[...],[...],[]]": the last line ends in its newline like the others
        del cells, into  # the rows hold the numbers now
        text = orjson.dumps(rows)
        del rows  # the numbers freed before the copies of the text (0.6 GB at 1,000,000 rows)
    text = text.replace(b"],[", b"\n")
    if quoted:
        text = text.replace(b'"', b"")
    return str(memoryview(text)[2:-2], "ascii")


@contextlib.contextmanager
def _collector_paused() -> Iterator[None]:
    """Python's cycle collector off while a list of N lists lives: each of its passes walks
    every list made so far, so building them took time growing faster than N (1,000,000 rows
    of numbers: 2.5 s instead of 0.4 s). Lists of numbers hold no cycle for it to find."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _exponent_or_not_finite(values: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Where ``values`` hold a number ``repr`` writes with an exponent, or NaN or an infinity:
    ``orjson`` writes them otherwise."""
    magnitude = np.abs(values)
    return ~((magnitude < REPR_FIXED[1]) & ((magnitude >= REPR_FIXED[0]) | (magnitude == 0)))  # NaN: True
