"""Hostile inputs to every command that reads a file (issue 19, items 2 and 7).

A 1e308 in every numeric column of every input kind, files in degrees or metres, joints
beyond the limits, absurd camera intrinsics and stated noises: each is refused in one line
that names the file and the line and column (or the key, or the option) and the fix, exit 2,
nothing written, within seconds; joints beyond the limits warn, and ``--strict`` refuses.
Before the one input policy (:func:`identification.checks.check_input`) these exited 0 with
garbage, crashed in LAPACK or OpenCV, printed numpy's warnings with their source lines, or
hung (``validate`` of a 1e308 position; reflector ``calibrate``): those cases run in a
subprocess with a timeout.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from identification.data import write_measurements
from identification.kinematic_errors import ErrorModel
from ta40_pin import load_ta40

from .test_instruments import CAMERA_INFO, OFFSETS_MM, TARGETS_MM

HUGE = "1e308"
JOINTS = [f"q{j + 1}" for j in range(6)]
READINGS = {"point": ["x", "y", "z"], "pose": ["x", "y", "z", "qx", "qy", "qz", "qw"],
            "reflectors": [f"{c}{k}" for k in (1, 2, 3) for c in "xyz"],
            "camera": ["u1", "v1", "u2", "v2"], "planes": ["plane"]}
"""The measurement columns after q1..q6 of each instrument's file."""
POSITIONS = {"x", "y", "z", "x1", "y1", "z1", "x2", "y2", "z2", "x3", "y3", "z3"}


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    """One calibration per instrument, its held-out file, and the other input kinds."""
    from identification.instruments import read_camera_info
    from identification.simulation import simulate, simulate_camera, simulate_planes, simulate_reflectors

    root = tmp_path_factory.mktemp("hostile")
    em = ErrorModel(load_ta40())
    (root / "camera.yaml").write_text(CAMERA_INFO)
    camera = read_camera_info(root / "camera.yaml")
    sets = {"point": simulate(em, 40, 20, 0.05, seed=2),
            "pose": simulate(em, 40, 20, 0.05, seed=2, measurement="pose", rotation_noise_deg=0.01),
            "reflectors": simulate_reflectors(em, OFFSETS_MM, 40, 20, noise=0.05, seed=1),
            "camera": simulate_camera(em, TARGETS_MM, camera, 40, 20, pixel_noise_px=0.5, seed=3)}
    for kind, ex in sets.items():
        write_measurements(root / f"{kind}.csv", ex.calibration)
        write_measurements(root / f"{kind}_held.csv", ex.heldout)
    planes = simulate_planes(em, 3, 40, 1, noise_mm=0.01, seed=3).calibration
    held = np.arange(len(planes)) % 4 == 0
    write_measurements(root / "planes.csv", planes.subset(~held))
    write_measurements(root / "planes_held.csv", planes.subset(held))
    for kind in READINGS:
        extra = ["--camera", str(root / "camera.yaml")] if kind == "camera" else []
        assert main(["calibrate", str(root / f"{kind}.csv"), "--out", str(root / f"cal_{kind}"),
                     "--model", "geometric", *extra]) == 0
    assert main(["simulate", "--out", str(root / "sim"), "--poses", "40", "--heldout", "20",
                 "--circle-points", "12"]) == 0
    assert main(["calibrate", str(root / "sim" / "calibration.csv"), "--out", str(root / "cal"),
                 "--model", "geometric"]) == 0  # the frame of the targets and repeated measurements
    held_rows = [line.split(",") for line in (root / "sim" / "heldout.csv").read_text().splitlines()[2:]]
    _write(root / "poses.csv", JOINTS, [row[:6] for row in held_rows])
    _write(root / "payload.csv", JOINTS + ["payload_kg"], [row[:6] + ["1.5"] for row in held_rows])
    _write(root / "targets.csv", ["x", "y", "z"], [row[6:9] for row in held_rows])
    _write(root / "iso.csv", JOINTS + ["x", "y", "z", "cycle"],  # 5 poses, 3 cycles 0.01 mm apart
           [row[:6] + [repr(float(v) + 0.01 * c) for v in row[6:9]] + [str(c)]
            for c in (1, 2, 3) for row in held_rows[:5]])
    (root / "circles.csv").write_text((root / "sim" / "circles.csv").read_text())
    return root


def _write(path: Path, header: list[str], rows: list[list[str]]) -> None:
    path.write_text("\n".join([",".join(header)] + [",".join(row) for row in rows]) + "\n")


def _edited(src: Path, dst: Path, column: str, value: str) -> int:
    """``src`` with ``value`` in ``column`` of its first data row where that cell is not empty;
    return that row's file line."""
    lines = src.read_text().splitlines()
    header = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    c = lines[header].split(",").index(column)
    row = next(i for i in range(header + 1, len(lines)) if lines[i].split(",")[c].strip())
    cells = lines[row].split(",")
    cells[c] = value
    lines[row] = ",".join(cells)
    dst.write_text("\n".join(lines) + "\n")
    return row + 1


def _scaled(src: Path, dst: Path, joints: float = 1.0, positions: float = 1.0) -> Path:
    """``src`` with its joint columns times ``joints`` and its position columns times ``positions``."""
    lines = [line for line in src.read_text().splitlines() if not line.startswith("#")]
    header = lines[0].split(",")
    factors = [joints if name in JOINTS else positions if name in POSITIONS else 1.0 for name in header]
    out = [lines[0]] + [",".join(cell if not cell.strip() or f == 1.0 else repr(float(cell) * f)
                                 for cell, f in zip(line.split(","), factors)) for line in lines[1:]]
    dst.write_text("\n".join(out) + "\n")
    return dst


def _command(name: str, fx: Path, data: Path, out: Path) -> list[str]:
    """The command line of consumer ``name`` reading ``data``, writing (if it writes) ``out``."""
    camera = ["--camera", str(fx / "camera.yaml")]
    kind = name.split()[-1]
    return {
        "calibrate": ["calibrate", str(data), "--out", str(out), "--model", "geometric"]
        + (camera if kind == "camera" else []),
        "validate": ["validate", str(fx / f"cal_{kind}"), str(data)] + (camera if kind == "camera" else []),
        "predict": ["predict", str(fx / "cal"), str(data), "--out", str(out)],
        "accuracy": ["accuracy", str(data)],
        "accuracy --workspace": ["accuracy", "--calibration", str(fx / "cal"),
                                 "--workspace", str(data)],
        "rehearse": ["rehearse", str(data), "--trials", "2", "--workers", "1"],
        "compensate": ["compensate", str(fx / "cal"), str(data), "--out", str(out)],
        "iso9283": ["iso9283", str(fx / "cal"), "--measurements", str(data)],
        "axes": ["axes", str(data)],
    }[name.split()[0] if name.split()[0] in ("calibrate", "validate") else name]


CASES = (
    [(f"calibrate {kind}", f"{kind}.csv", col) for kind in READINGS for col in JOINTS + READINGS[kind]]
    + [(f"validate {kind}", f"{kind}_held.csv", col) for kind in READINGS for col in JOINTS + READINGS[kind]]
    + [(command, "poses.csv", col) for command in ("predict", "accuracy", "accuracy --workspace", "rehearse")
       for col in JOINTS]
    + [("predict", "payload.csv", "payload_kg")]
    + [("compensate", "targets.csv", col) for col in "xyz"]
    + [("iso9283", "iso.csv", col) for col in JOINTS + ["x", "y", "z", "cycle"]]
    + [("axes", "circles.csv", col) for col in JOINTS + ["x", "y", "z"]]
)


def _used_to_hang(command: str, column: str) -> bool:
    """validate of a 1e308 reading, and reflector calibrate, hung in LAPACK: run them in a
    subprocess with a timeout."""
    return column not in JOINTS and (command.startswith("validate") or command == "calibrate reflectors")


def _run(args: list[str], capsys, subprocess_timeout_s: float | None = None) -> tuple[int, str]:
    """(exit code, stderr) of the command line, in this process or in a subprocess."""
    if subprocess_timeout_s is not None:
        try:
            proc = subprocess.run([sys.executable, "-m", "identification.cli", *args], capture_output=True,
                                  text=True, timeout=subprocess_timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{' '.join(args)} did not end within {subprocess_timeout_s} s")
        return proc.returncode, proc.stderr
    capsys.readouterr()
    with warnings.catch_warnings(record=True) as caught:  # what pytest would hide from stderr
        warnings.simplefilter("always")
        try:
            code = main(args)
        except SystemExit as err:  # argparse's refusal of an option
            code = int(err.code or 0)
    return code, capsys.readouterr().err + "".join(f"{w.filename}:{w.lineno}: {w.message}\n" for w in caught)


def _one_line(code: int, err: str) -> str:
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, (code, err)
    return err


@pytest.mark.parametrize("command, source, column", CASES,
                         ids=[f"{c}-{col}" for c, _, col in CASES])
def test_a_1e308_cell_in_any_column_is_refused_naming_its_line_and_column(fx, tmp_path, capsys,
                                                                        command, source, column):
    data = tmp_path / f"huge_{column}.csv"
    line = _edited(fx / source, data, column, HUGE)
    out = tmp_path / "out"
    code, err = _run(_command(command, fx, data, out), capsys,
                     30.0 if _used_to_hang(command, column) else None)
    err = _one_line(code, err)
    named = "qw" if column in ("qx", "qy", "qz") else column  # a quaternion is refused by its norm
    assert f"{data}, line {line}, column {named}:" in err, err
    assert not out.exists() and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("value", [HUGE, "1e-200"])
def test_a_stated_standard_error_whose_square_overflows_is_refused_naming_its_line_and_column(
        fx, tmp_path, capsys, value):
    """A point file's sigma_x_mm,sigma_y_mm,sigma_z_mm weigh each row by 1/sigma^2: 1e308 (its
    square infinite, the row silently weightless) and 1e-200 (its weight infinite: the fit's
    linear algebra failed) are refused in one line naming the line and column."""
    lines = [line for line in (fx / "point.csv").read_text().splitlines() if not line.startswith("#")]
    stated = tmp_path / "stated.csv"
    stated.write_text("\n".join([lines[0] + ",sigma_x_mm,sigma_y_mm,sigma_z_mm"]
                                + [line + ",0.05,0.05,0.05" for line in lines[1:]]) + "\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(stated), "--out", str(out), "--model", "geometric"]) == 0
    data = tmp_path / "glitch.csv"
    line = _edited(stated, data, "sigma_y_mm", value)
    err = _one_line(*_run(["calibrate", str(data), "--out", str(tmp_path / "glitch"), "--model", "geometric"],
                          capsys))
    assert f"{data}, line {line}, column sigma_y_mm:" in err, err
    assert not (tmp_path / "glitch").exists()


def _units_cases() -> list[tuple[str, str, str, float, float]]:
    deg, m = 180.0 / math.pi, 1e-3
    cases = []
    for kind in ("point", "pose", "reflectors"):
        cases += [(f"validate {kind}", f"{kind}_held.csv", "--angle-unit deg", deg, 1.0),
                  (f"validate {kind}", f"{kind}_held.csv", "--length-unit m", 1.0, m)]
    cases += [(command, "poses.csv", "--angle-unit deg", deg, 1.0)
              for command in ("predict", "accuracy", "accuracy --workspace", "rehearse")]
    cases += [("compensate", "targets.csv", "--length-unit m", 1.0, m)]
    for command, source in (("iso9283", "iso.csv"), ("axes", "circles.csv")):
        cases += [(command, source, "--angle-unit deg", deg, 1.0),
                  (command, source, "--length-unit m", 1.0, m)]
    return cases


@pytest.mark.parametrize("command, source, option, joints, positions", _units_cases(),
                         ids=[f"{c}-{o.split()[-1]}" for c, _, o, _, _ in _units_cases()])
def test_a_file_in_degrees_or_metres_is_refused_naming_the_option_and_read_with_it(
        fx, tmp_path, capsys, command, source, option, joints, positions):
    data = _scaled(fx / source, tmp_path / source, joints, positions)
    out = tmp_path / "out"
    args = _command(command, fx, data, out)
    err = _one_line(*_run(args, capsys))
    assert str(data) in err and f"pass {option}" in err, err
    assert not out.exists()
    code, err = _run(args + option.split(), capsys)
    assert code == 0, err


@pytest.mark.parametrize("command", ["predict", "accuracy", "validate point"])
def test_joints_beyond_the_limits_warn_and_strict_refuses_them(fx, tmp_path, capsys, command):
    """+7 rad on q1 (limits +-2.97 rad) in one row: a warning naming the row and the limits;
    ``--strict`` refuses, nothing written."""
    source = "point_held.csv" if command.startswith("validate") else "poses.csv"
    data = tmp_path / "beyond.csv"
    _edited(fx / source, data, "q1", "7.0")
    code, err = _run(_command(command, fx, data, tmp_path / "out.csv"), capsys)
    assert code == 0 and "outside the robot's limits" in err and "q1 = 7 rad" in err, err
    out = tmp_path / "strict.csv"
    err = _one_line(*_run(_command(command, fx, data, out) + ["--strict"], capsys))
    assert str(data) in err and "outside the robot's limits" in err and "--strict" in err, err
    assert not out.exists()


@pytest.mark.parametrize("old, new, named", [
    ("[1200, 0, 640,", "[.inf, 0, 640,", "key 'camera_matrix' holds inf"),
    ("[1200, 0, 640,", "[1e308, 0, 640,", "focal lengths"),
    ("0, 1210, 480,", "0, 1210, 1e308,", "principal point"),
    ("[0.05, -0.02,", "[1e308, -0.02,", "D holds 1e+308"),
    ("image_width: 1280", "image_width: 1e308", "image size"),
    ("image_height: 960", "image_height: .nan", "key 'image_height' holds nan"),
], ids=["fx inf", "fx 1e308", "cy 1e308", "k1 1e308", "width 1e308", "height nan"])
def test_camera_intrinsics_outside_their_range_are_refused_naming_the_file_and_key(
        fx, tmp_path, capsys, old, new, named):
    yaml = tmp_path / "camera.yaml"
    yaml.write_text(CAMERA_INFO.replace(old, new))
    out = tmp_path / "out"
    err = _one_line(*_run(["calibrate", str(fx / "camera.csv"), "--camera", str(yaml), "--out", str(out)],
                          capsys, 60.0))
    assert f"{yaml}: " in err and named in err, err
    assert not out.exists()


@pytest.mark.parametrize("source, options, named", [
    ("pose.csv", ["--rotation-noise-deg", "0.000001"], "--rotation-noise-deg"),
    ("pose.csv", ["--position-noise-mm", "1e308"], "--position-noise-mm"),
    ("camera.csv", ["--pixel-noise-px", "1e308"], "--pixel-noise-px"),
    ("point.csv", ["--noise-model", "tracker:radial_mm=1e308"], "radial_mm"),
    ("point.csv", ["--noise-model", "tracker:radial_mm=1e-300"], "radial_mm"),
    ("point.csv", ["--noise-model", "tracker:angular_urad=1e308"], "angular_urad"),
], ids=["rotation 1e-6 deg", "position 1e308 mm", "pixel 1e308 px", "radial 1e308", "radial 1e-300",
        "angular 1e308"])
def test_an_absurd_stated_noise_is_refused_naming_it(fx, tmp_path, capsys, source, options, named):
    """Before, 1e-6 deg kept every translation at nominal and wrote a calibration 36x worse;
    1e-300 and 1e308 ended in LAPACK errors."""
    out = tmp_path / "out"
    camera = ["--camera", str(fx / "camera.yaml")] if source == "camera.csv" else []
    err = _one_line(*_run(["calibrate", str(fx / source), "--out", str(out), "--model", "geometric",
                           *camera, *options], capsys, 120.0))
    assert named in err and re.search(r"between [0-9.e+-]+ and [0-9.e+-]+", err), err
    assert not out.exists()


@pytest.mark.parametrize("command", ["accuracy", "rehearse"])
def test_an_absurd_instrument_noise_of_a_pose_set_is_refused(fx, capsys, command):
    for value in ("1e308", "1e-300"):
        err = _one_line(*_run([command, str(fx / "poses.csv"), "--noise-mm", value], capsys))
        assert "--noise-mm" in err and "between" in err, err


def test_a_library_warning_reaches_the_user_as_one_line_without_its_source(monkeypatch, capsys):
    """The last resort: numpy's RuntimeWarning that no check prevented is one line, not the
    source line numpy's default display prints."""
    from identification.cli import verify

    def run(args):
        warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(verify, "run", run)  # the parser takes it when main builds it
    assert main(["verify"]) == 0
    err = capsys.readouterr().err
    assert err == "ta40-calib verify: warning: RuntimeWarning: overflow encountered in multiply\n", err


def test_a_fit_summary_prints_a_huge_or_tiny_number_in_four_significant_digits():
    from identification.cli.summaries import fixed

    assert (fixed(0.0110), fixed(1e300), fixed(2.5e-7)) == ("0.0110", "1e+300", "2.5e-07")


def _set(path: Path, keys: tuple, value: float) -> None:
    import json

    content = json.loads(path.read_text())
    node = content
    for key in keys[:-1]:
        node = node[key]
    node[keys[-1]] = value
    path.write_text(json.dumps(content))


TAMPERED = [
    ("model.json", ("parameters", 5, "value"), "'parameters'", ["predict", "compensate"]),
    ("model.json", ("covariance", 0, 0), "'covariance'", ["predict --interval"]),
    ("model.json", ("registration", "translation_mm", 0), "'registration.translation_mm'", ["predict"]),
    ("model.json", ("sigma",), "'sigma'", ["predict --interval"]),
    ("model.json", ("scatter_mm",), "'scatter_mm'", ["predict --interval", "accuracy"]),
    ("report.json", ("estimates", "frame1.trans_x", "value"), "'estimates.frame1.trans_x.value'",
     ["compensate", "accuracy", "axes"]),
    ("report.json", ("registration", "translation_mm", 0), "'registration.translation_mm'",
     ["compensate", "accuracy", "axes"]),
    ("report.json", ("registration", "rotation", 0, 0), "'registration.rotation'",
     ["compensate", "accuracy"]),
    ("report.json", ("sigma",), "'sigma'", ["accuracy"]),
]


TAMPERED_CASES = [(n, k, named, c) for n, k, named, commands in TAMPERED for c in commands]


@pytest.mark.parametrize("name, keys, named, command", TAMPERED_CASES,
                         ids=[f"{n}:{'.'.join(map(str, k))}-{c}" for n, k, _, c in TAMPERED_CASES])
def test_a_1e308_in_model_or_report_json_is_refused_naming_the_file_and_key(fx, tmp_path, capsys,
                                                                          name, keys, named, command):
    """A hand-edited number of a calibration directory, before it reaches LAPACK: before,
    eigenvalues that did not converge, overflow errors, numpy warnings or exit 0."""
    import shutil

    cal = tmp_path / "cal"
    shutil.copytree(fx / "cal", cal)
    _set(cal / name, keys, 1e308)
    out = tmp_path / "out.csv"
    args = {"predict": ["predict", str(cal), str(fx / "poses.csv"), "--out", str(out)],
            "predict --interval": ["predict", str(cal), str(fx / "poses.csv"), "--out", str(out),
                                   "--interval", "0.95"],
            "compensate": ["compensate", str(cal), str(fx / "targets.csv"), "--out", str(out)],
            "accuracy": ["accuracy", "--calibration", str(cal)],
            "axes": ["axes", str(fx / "circles.csv"), str(cal)]}[command]
    code, err = _run([*args, "--accept-modified"], capsys)  # past the hash check: the number is refused
    *warnings, refusal = err.strip().splitlines()  # a mismatch accepted warns first, if it got that far
    assert all("warning" in w and "does not match the calibration" in w for w in warnings), err
    _one_line(code, refusal)
    assert f"{cal / name}: key {named}" in refusal and "1e+308" in refusal, err
    assert not out.exists()


def test_a_plane_touch_left_out_as_an_outlier_is_still_written_to_poses_csv(fx, tmp_path, capsys):
    """One touch at q1 = 9000 rad (beyond the limits: a warning): the fit leaves it out, and
    poses.csv still has every row. Before, writing the record crashed (residuals of the kept
    rows against every row's tool point: shapes (89, 1) and (90, 3))."""
    data = tmp_path / "planes.csv"
    _edited(fx / "planes.csv", data, "q1", "9000")
    code, err = _run(["calibrate", str(data), "--out", str(tmp_path / "cal"), "--model", "geometric"], capsys)
    assert code == 0 and "outside the robot's limits" in err, err
    rows = (tmp_path / "cal" / "poses.csv").read_text().splitlines()[1:]
    assert len(rows) == 90 and sum(row.endswith(",1") for row in rows) >= 1


@pytest.mark.parametrize("command, source", [("calibrate", "reflectors.csv"),
                                             ("validate", "reflectors_held.csv")])
@pytest.mark.parametrize("column", ["x1", "z2", "y3"])
def test_a_reflector_reading_9_km_away_is_refused_as_a_glitch(fx, tmp_path, capsys, command, source, column):
    """Within 10 km, so past the range check, but 9 km from the other readings: a glitch, as
    for a tool point. Before, calibrate kept a dozen parameters at nominal and validate
    printed an RMS of kilometres, both exit 0."""
    data = tmp_path / source
    _edited(fx / source, data, column, "9e6")
    out = tmp_path / "out"
    err = _one_line(*_run(_command(f"{command} reflectors", fx, data, out), capsys, 60.0))
    assert f"{data}, column x{column[1]}: data rows" in err and "glitches or typos" in err, err
    assert not out.exists()


def test_a_camera_info_that_is_a_directory_is_refused_naming_it(fx, tmp_path, capsys):
    out = tmp_path / "out"
    err = _one_line(*_run(["calibrate", str(fx / "camera.csv"), "--camera", str(tmp_path), "--out", str(out)],
                          capsys))
    assert f"{tmp_path}: cannot be read as a camera_info YAML (IsADirectoryError)" in err, err
    assert not out.exists()


@pytest.mark.parametrize("args, option", [
    (["simulate", "--noise-mm", "1e308"], "--noise-mm"),
    (["simulate", "--measurement", "pose", "--rotation-noise-deg", "1e308"], "--rotation-noise-deg"),
    (["plan", "--poses", "10", "--noise-mm", "1e-300"], "--noise-mm"),
    (["iso9283", "cal", "--truth", "sim/truth.json", "--repeatability-mm", "1e308"], "--repeatability-mm"),
    (["compensate", "cal", "targets.csv", "--payload-kg", "nan"], "--payload-kg"),
    (["calibrate", "point.csv", "--model", "compliance", "--payload-kg", "1e308"], "--payload-kg"),
], ids=["simulate noise", "simulate rotation noise", "plan noise", "iso9283 repeatability",
        "compensate payload", "calibrate payload"])
def test_an_absurd_noise_or_payload_option_is_refused_before_any_work(fx, tmp_path, capsys, args, option):
    """Before: a simulation with NaN positions, ISO figures of nan and inf, a NaN payload
    accepted, an overflow warning (exit 0 or an error far from the option)."""
    out = tmp_path / "out"
    given = [str(fx / a) if (fx / a).exists() else a for a in args]
    if args[0] in ("simulate", "plan", "compensate", "calibrate"):
        given += ["--out", str(out)]
    err = _one_line(*_run(given, capsys))
    assert f"argument {option}: must be between" in err, err
    assert not out.exists()
