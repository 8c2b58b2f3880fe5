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
