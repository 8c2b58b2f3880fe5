"""The data files' plain rows are parsed at once (numpy's text reader): the same doubles as
``float()`` cell by cell (issue 22: reading 100,000 rows was 1.5 s)."""

from __future__ import annotations

import random

import numpy as np

from identification.data import _plain_numbers, _plain_row, read_measurements


def _rows() -> list[str]:
    rows = [" 1. ,\t.5, +1e-3", "-0.0,1E+308 ,  2.2250738585072014e-308", "0.1,0.2,0.30000000000000004",
            "4.9e-324,1e-400,123456789012345678901234567890"]  # blanks, signs, extremes, round-off
    rng = random.Random(0)
    for _ in range(2000):
        rows.append(",".join(repr(rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-20, 20)) for _ in range(3)))
        rows.append(",".join("%.*g" % (rng.randint(1, 20), rng.gauss(0, 1)) for _ in range(3)))
    return rows


def test_plain_rows_are_the_doubles_float_gives_to_the_bit():
    rows = _rows()
    assert all(_plain_row(3).fullmatch(r) for r in rows)
    expected = np.array([[float(c) for c in r.split(",")] for r in rows])
    assert _plain_numbers(rows, 3).tobytes() == expected.tobytes()  # -0.0 and subnormals too
    assert _plain_numbers(rows[:1], 3).tobytes() == expected[:1].tobytes()  # one row: (1, 3)


def test_a_files_rows_read_in_order_with_blanks_around_cells(tmp_path):
    path = tmp_path / "data.csv"
    header = "q1,q2,q3,q4,q5,q6,x,y,z"
    rows = ["0.1,0.2,0.3,0.4,0.5,0.6,1.5,2.5,3.5", "0.1,0.2,0.3,0.4,0.5,0.6,-1e3, 2 ,3.",
            "1,2,3,4,5,6,7,8,9"]
    path.write_text("\n".join([header, *rows]) + "\n")
    data = read_measurements(path)
    expected = np.array([[float(c) for c in r.split(",")] for r in rows])
    assert np.column_stack([data.q_rad, data.positions_mm]).tobytes() == expected.tobytes()


def test_rows_read_at_once_are_exactly_the_rows_the_plain_pattern_takes():
    """A block of rows is read by one numpy call only when every row is one _plain_row takes:
    the same numbers as the row-by-row path; a cell of the same characters that is no plain
    decimal (1e, 1.2.3, +-1, a blank inside, an empty cell), a row of another width, or a
    cell that float() takes but the pattern does not (nan, inf, 1_0, non-ASCII digits),
    leaves the block to the row-by-row path, which names the row."""
    from identification.data import _every_row_plain

    rows = _rows()
    numbered = list(enumerate(rows, start=2))
    np.testing.assert_array_equal(_every_row_plain(numbered, 3), _plain_numbers(rows, 3))
    for cell in ["1e", "1.2.3", "+-1", "1 2", "", "nan", "inf", "-Infinity", "1_0", "\u0661", "0x1p3",
                 "1e5.5", ".", "e5", "1-2"]:
        bad = rows[:5] + [f"0.5,{cell},2"] + rows[5:9]
        assert not _plain_row(3).fullmatch(bad[5])
        assert _every_row_plain(list(enumerate(bad, start=2)), 3) is None, cell
    assert _every_row_plain([(2, "1,2,3"), (3, "1,2,3,4")], 3) is None
    assert _every_row_plain([(2, "1,2,3,4"), (3, "1,2,3,4")], 3) is None



def test_a_block_with_an_empty_cell_or_another_width_is_not_tried_at_once(monkeypatch):
    """An unseen target's empty cells (a camera's, a reflector's file) or a row of another
    width send the block to the row-by-row path before numpy's reader is tried: it is read
    once, not twice."""
    from identification import data

    def not_tried(lines, width):
        raise AssertionError("numpy's reader tried")

    monkeypatch.setattr(data, "_plain_numbers", not_tried)
    for block in (["1,2,3", "4,,6"], ["1,2,3", ",5,6"], ["1,2,3", "4,5, "], ["1,2,3", "4,5"], ["1,2,3,4"]):
        assert data._every_row_plain(list(enumerate(block, start=2)), 3) is None, block


def _old_empty_cell_search(lines: list[str]) -> bool:
    """The empty-cell test _every_row_plain made before issue 22's turn 29: a regex search."""
    import re

    return re.compile(r"(?:^|,)[ \t]*(?:,|$)", re.MULTILINE).search("\n".join(lines)) is not None


def test_the_empty_cell_test_answers_as_the_regex_search_on_every_short_text():
    """_has_empty_cell of the lines joined by commas answers as the regex search of them joined
    by newlines, on every list of up to 3 lines of up to 3 characters of comma, space, tab,
    CR, a digit and a letter (empty lines, blank first and last cells, CRLF ends), and on
    random longer ones."""
    import itertools

    from identification.data import _has_empty_cell

    alphabet = [",", " ", "\t", "\r", "1", "x"]
    texts = ["".join(t) for size in range(4) for t in itertools.product(alphabet, repeat=size)]
    rng = random.Random(1)
    cases = [[t] for t in texts] + [[a, b] for a in texts[:400] for b in texts[:400]]
    cases += [[rng.choice(texts) for _ in range(3)] for _ in range(20_000)]
    cases += [["".join(rng.choices(alphabet + ["12.5"] * 4, k=rng.randint(0, 12)))
               for _ in range(rng.randint(1, 5))] for _ in range(20_000)]
    cases += [["1,2,3", "4, ,6"], ["1,2,3\r", "4,5,\r"], [" 1,2,3", "\t,5,6"], ["1,2,3", "4,5,6 \t"], [""],
              ["1,2,3", ""], ["1,2,3", " "], ["# 1,2", "1,2,3"]]
    found = {False: 0, True: 0}
    for lines in cases:
        expected = _old_empty_cell_search(lines)
        assert _has_empty_cell(",".join(lines).encode()) == expected, lines
        found[expected] += 1
    assert min(found.values()) > 10_000  # both answers well covered
