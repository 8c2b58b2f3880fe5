"""The command line, run as a user runs it: exit status, one-line errors, no partial output."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from .conftest import UR5_DATA


def run(*args, cwd=None):
    proc = subprocess.run(
        [sys.executable, "-m", "identification.cli", *map(str, args)],
        capture_output=True, text=True, cwd=cwd, timeout=300,
    )
    return proc.returncode, proc.stdout, proc.stderr


def test_demo_simulates_calibrates_and_validates(tmp_path):
    code, out, err = run("demo", "--out", tmp_path / "demo")
    assert code == 0, err
    assert "identifiable parameters: 25 of 42" in out
    assert "held-out (100 poses)" in out and "Cramer-Rao" in out
    assert (tmp_path / "demo" / "calibration" / "calibrated.urdf").exists()


def test_simulate_calibrate_validate_round_trip(tmp_path):
    code, _, err = run("simulate", "--out", tmp_path / "sim", "--poses", "60", "--seed", "4")
    assert code == 0, err
    code, out, err = run("calibrate", tmp_path / "sim" / "calibration.csv", "--out", tmp_path / "cal")
    assert code == 0, err
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    for key in ("identifiable_parameters", "estimates", "rms_residual_mm", "max_residual_mm",
                "n_poses", "converged"):
        assert key in report
    assert report["n_poses"] == 60 and report["converged"] is True
    name = report["identifiable_parameters"][0]
    assert set(report["estimates"][name]) == {"value", "std", "unit"}
    code, out, err = run("validate", tmp_path / "cal" / "calibrated.urdf",
                         tmp_path / "sim" / "heldout.csv", "--json")
    assert code == 0, err
    check = json.loads(out)
    assert check["after"]["rms_mm"] < 0.2 < check["before"]["rms_mm"]


def test_calibrate_real_ur5_from_the_command_line(tmp_path):
    code, out, err = run("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf",
                         "--out", tmp_path / "ur5")
    assert code == 0, err
    code, out, err = run("validate", tmp_path / "ur5" / "calibrated.urdf", UR5_DATA / "valid.csv",
                         "--json")
    assert code == 0, err
    assert json.loads(out)["after"]["rms_mm"] < 0.12


def _header(n=6):
    return ",".join([f"q{i + 1}" for i in range(n)] + ["x", "y", "z"])


BAD_FILES = {
    "empty": ("", "empty"),
    "header only": (_header() + "\n", "no data rows"),
    "wrong header": ("a,b,c\n1,2,3\n", "header must be"),
    "too many joints": (_header(7) + "\n" + ",".join(["0"] * 10) + "\n", "names 7 joints"),
    "non-numeric": (_header() + "\n0,0,0,0,abc,0,1,2,3\n", "line 2, column q5"),
    "nan": (_header() + "\n0,0,0,0,0,0,nan,2,3\n", "column x"),
    "short row": (_header() + "\n0,0,0,0,0,0,1,2\n", "expected 9 cells, found 8"),
    "too few poses": (_header() + "\n" + "0.1,0.2,0.3,0.4,0.5,0.6,1,2,3\n" * 5, "poses are needed"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_data_files_give_one_line_exit_2_and_no_output(tmp_path, case):
    text, expected = BAD_FILES[case]
    data = tmp_path / "data.csv"
    data.write_text(text)
    code, out, err = run("calibrate", data, "--out", tmp_path / "out")
    assert code == 2
    assert expected in err and "data.csv" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["data.csv"]


def test_missing_file_unknown_frame_and_bad_urdf_are_one_line_errors(tmp_path):
    code, _, err = run("calibrate", tmp_path / "none.csv", "--out", tmp_path / "out")
    assert code == 2 and "none.csv: no such file" in err
    code, _, err = run("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf",
                       "--tool-frame", "gripper", "--out", tmp_path / "out")
    assert code == 2 and "'gripper'" in err and "link6" in err
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    code, _, err = run("calibrate", UR5_DATA / "calib.csv", "--urdf", bad, "--out", tmp_path / "out")
    assert code == 2 and "bad.urdf" in err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_existing_output_directory_is_refused_unless_forced(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    args = ("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf", "--out", out)
    code, _, err = run(*args)
    assert code == 2 and "--force" in err
    assert (out / "keep.txt").read_text() == "mine"
    code, _, err = run(*args, "--force")
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["calibrated.urdf", "nominal.urdf", "poses.csv",
                                                     "report.json"]


def test_parameters_lists_the_identifiable_set_with_the_rules():
    code, out, err = run("parameters", "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["count"] == report["numerical_rank"] == len(report["identifiable_parameters"])
    eliminated = {e["parameter"]: e for e in report["eliminated"]}
    assert "frame6.rot_z" in eliminated and "frame0.trans_z" in eliminated
    assert set(report["identifiable_parameters"]).isdisjoint(eliminated)
    code, out, _ = run("parameters", "--measurement", "pose", "--json")
    assert json.loads(out)["count"] == 30  # 4R + 6 for six revolute joints
