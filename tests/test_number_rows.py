"""The per-pose tables are written as ``repr`` writes them, byte for byte, by orjson where its
notation is ``repr``'s (identification.number_rows). Two references: poses.csv's formatter as it
was before orjson (every float through ``repr``), and a plain formatter written here."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from identification.cli import main
from identification.number_rows import REPR_FIXED, csv_table, format_rows
from identification.pose_table import PoseTable, format_pose_table, pose_columns, read_pose_table

from .conftest import UR5_DATA

SMALLEST_SUBNORMAL = 5e-324


def repr_pose_table(table: PoseTable) -> str:
    """poses.csv's text as format_pose_table wrote it before orjson: the reference."""
    values = np.column_stack([table.q_rad, table.measured_mm, table.calibrated_mm,
                              table.nominal_registered_mm]).tolist()
    lines = [",".join(pose_columns(table.n_joints))]
    for row, line, numbers, outlier in zip(table.row.tolist(), table.line.tolist(), values,
                                           table.outlier.tolist()):
        lines.append(f"{row},{line},{','.join(map(repr, numbers))},{int(outlier)}")
    return "\n".join(lines) + "\n"


def repr_rows(*blocks: np.ndarray) -> str:
    """format_rows' text, number by number: a second formulation."""
    text = ""
    for i in range(len(blocks[0])):
        cells = []
        for block in blocks:
            whole = block.dtype == bool or np.issubdtype(block.dtype, np.integer)
            cells += [str(int(x)) if whole else repr(float(x)) for x in np.atleast_1d(block[i])]
        text += ",".join(cells) + "\n"
    return text


def boundaries() -> np.ndarray:
    """Each magnitude where repr's notation changes, its neighbours, NaN, the infinities, and their
    negatives."""
    edges = [SMALLEST_SUBNORMAL, 2.2250738585072014e-308, *REPR_FIXED, 1e-5, 1e15, 2.0 ** 53,
             1.7976931348623157e308]
    with np.errstate(over="ignore"):  # beyond the largest float: an infinity, a value too
        near = [np.nextafter(e, direction) for e in edges for direction in (0.0, np.inf)]
    values = np.array([0.0, -0.0, *edges, *near, np.nan, np.inf])
    return np.concatenate([values, -values])


def many_magnitudes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,) signed numbers from 1e-320 to 1e300, a third of them integers-as-floats or rounded
    to 9 decimals (as calibrate writes the modelled positions), with subnormals, zeros and the
    :func:`boundaries`."""
    values = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-320, 300, n)
    k = n // 6
    values[:k] = np.round(values[:k])  # tiny ones become signed zeros
    values[k:2 * k] = np.round(rng.choice([-1.0, 1.0], k) * 10.0 ** rng.uniform(0, 17, k))
    values[2 * k:3 * k] = np.round(rng.uniform(-3000, 3000, k), 9)
    values[3 * k:3 * k + 50] = rng.integers(1, 2 ** 52, 50) * SMALLEST_SUBNORMAL
    edges = boundaries()
    values[-len(edges):] = edges
    return rng.permutation(values)


def fixed_magnitudes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,) signed numbers that repr writes without an exponent (1e-4 <= |x| < 1e16), a third of
    them rounded to 9 decimals and a third integers-as-floats."""
    values = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-4, 16, n)
    values[: n // 3] = np.round(values[: n // 3], 9)
    values[n // 3: 2 * (n // 3)] = np.round(values[n // 3: 2 * (n // 3)])
    return values[np.abs(values) >= REPR_FIXED[0]]


def random_table(rng: np.random.Generator, n_rows: int, n_joints: int, values: np.ndarray) -> PoseTable:
    """A table of ``n_rows`` rows whose numbers are drawn from ``values``."""
    return table_of(rng.choice(values, (n_rows, n_joints + 9)), rng.random(n_rows) < 0.1, lines_from=3)


def table_of(numbers: np.ndarray, outlier: np.ndarray, lines_from: int = 2) -> PoseTable:
    """The table of rows ``numbers`` (N, n + 9): n joints, then the measured, calibrated and nominal
    positions."""
    n, n_rows = numbers.shape[1] - 9, len(numbers)
    return PoseTable(row=np.arange(1, n_rows + 1), line=np.arange(lines_from, n_rows + lines_from),
                     q_rad=numbers[:, :n], measured_mm=numbers[:, n:n + 3],
                     calibrated_mm=numbers[:, n + 3:n + 6], nominal_registered_mm=numbers[:, n + 6:],
                     outlier=outlier)


@pytest.mark.parametrize("seed", range(4))
def test_poses_csv_of_numbers_of_every_magnitude_is_the_text_repr_writes(seed):
    """A quarter of the rows hold a number repr writes with an exponent (or one not finite)."""
    rng = np.random.default_rng(seed)
    values = np.concatenate([many_magnitudes(rng, 20_000), fixed_magnitudes(rng, 1_000_000)])  # 1 in 50
    for n_rows, n_joints in [(0, 6), (1, 6), (2, 6), (3000, 6), (500, 7)]:
        table = random_table(rng, n_rows, n_joints, values)
        assert format_pose_table(table) == repr_pose_table(table), (n_rows, n_joints)


def test_plain_positions_with_a_number_repr_writes_with_an_exponent_here_and_there_are_repr_text():
    """One such number (or NaN, an infinity) in a few rows: the first, runs of them, the last."""
    rng = np.random.default_rng(5)
    numbers = np.round(rng.uniform(-2000, 2000, (1000, 15)), 9)
    outlier = np.zeros(1000, bool)
    special = {0: 7.3e-6, 1: -1e-300, 2: 1e16, 500: 8.5e-5, 501: np.nan, 998: np.inf, 999: -np.inf}
    for i, value in special.items():
        numbers[i, i % 15] = value
    table = table_of(numbers, outlier)
    text = format_pose_table(table)
    assert text == repr_pose_table(table)
    nan_cell = text.splitlines()[501 + 1].split(",")[2 + 501 % 15]
    assert nan_cell == "nan"  # as before (read_pose_table refuses it)


def test_format_rows_writes_integer_and_boolean_blocks_as_integers_and_floats_as_repr():
    rng = np.random.default_rng(6)
    values = many_magnitudes(rng, 3000)
    blocks = (rng.choice(values, (400, 3)), rng.integers(-10 ** 12, 10 ** 12, 400), rng.random(400) < 0.5,
              rng.uniform(-1e3, 1e3, 400).astype(np.float32), np.arange(400.0),
              rng.integers(0, 256, 400).astype(np.uint8))
    assert format_rows(*blocks) == repr_rows(*blocks)
    assert format_rows(np.empty((0, 4))) == ""
    assert format_rows(np.array([[1.0, 2.0]]), np.array([True])) == "1.0,2.0,1\n"


def test_csv_table_writes_a_comment_line_per_comment_then_the_header_then_the_rows():
    rows = np.array([[1.0, 2.5]]), np.array([False])
    assert csv_table(["a", "b", "c"], *rows, comments=["one", "two"]) == "# one\n# two\na,b,c\n1.0,2.5,0\n"
    assert csv_table(["a"], np.empty((0, 1))) == "a\n"


def test_csv_table_keeps_every_line_of_a_comment_a_comment_and_refuses_a_header_of_another_width():
    """A note naming a path with a newline in it cannot put an uncommented line above the header."""
    text = csv_table(["a"], np.array([1.0]), comments=["from /tmp/x\ny.csv", ""])
    assert text == "# from /tmp/x\n# y.csv\n# \na\n1.0\n"
    with pytest.raises(ValueError, match="3 column names for 2 columns"):
        csv_table(["a", "b", "c"], np.array([[1.0, 2.0]]))


def test_the_real_ur5_poses_csv_is_the_text_repr_writes(tmp_path):
    """The table calibrate writes on the UR5's 500 poses, formatted by both, and as written."""
    out = tmp_path / "cal"
    assert main(["calibrate", str(UR5_DATA / "calib.csv"), "--urdf", str(UR5_DATA / "robot.urdf"),
                 "--out", str(out), "--model", "geometric"]) == 0
    written = (out / "poses.csv").read_text()
    table = read_pose_table(out / "poses.csv", 6)
    assert len(table) == 500
    assert format_pose_table(table) == repr_pose_table(table) == written


def test_orjson_is_imported_only_to_write_a_table():
    """Importing the package and the modules that write tables loads no orjson."""
    child = ("import sys, identification, identification.pose_table, identification.cli.predict, "
             "identification.cli.plan, identification.cli.compensate; print('orjson' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"
