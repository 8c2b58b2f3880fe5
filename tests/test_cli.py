"""The command line, run as a user runs it: exit status, one-line errors, no partial output."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .conftest import PLAIN_FIT_MARGIN, UR5_DATA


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


def test_demo_without_out_leaves_no_directory_behind_and_says_so(tmp_path):
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-m", "identification.cli", "demo", "--poses", "40",
                           "--heldout", "5"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "temporary directory, now removed; pass --out DIR to keep them" in proc.stdout
    assert "wrote" not in proc.stdout  # no file named that does not exist any more
    assert list(tmp_path.iterdir()) == []


def test_calibrate_simulate_and_demo_print_one_json_object_with_json(tmp_path):
    code, out, err = run("simulate", "--out", tmp_path / "sim", "--poses", "40", "--heldout", "5", "--json")
    assert code == 0, err
    sim, sim_dir = json.loads(out), tmp_path / "sim"
    assert sim["files"] == [str(sim_dir / f) for f in ("calibration.csv", "heldout.csv", "truth.json")]
    assert (sim["n_poses"], sim["n_heldout"], sim["seed"]) == (40, 5, 0)
    cal_dir = tmp_path / "cal"
    code, out, err = run("calibrate", sim_dir / "calibration.csv", "--out", cal_dir, "--json")
    assert code == 0, err
    cal = json.loads(out)
    report = json.loads((cal_dir / "report.json").read_text())
    written = ("calibrated.urdf", "nominal.urdf", "report.json", "poses.csv", "model.json",
               "ta40_calibrated_dh.urdf")
    assert cal["files"] == [str(cal_dir / f) for f in written]
    assert (cal["identifiable"], cal["n_parameters"]) == (25, 42)
    for key in ("n_poses", "rms_residual_mm", "sigma_mm", "converged", "outliers", "warnings"):
        assert cal[key] == report[key]
    code, out, err = run("demo", "--poses", "40", "--heldout", "5", "--json")
    assert code == 0, err
    demo = json.loads(out)
    assert demo["out"] is None and demo["calibration"]["files"] == []
    assert demo["validation"]["after"]["rms_mm"] < demo["validation"]["before"]["rms_mm"]
    assert 0 < demo["true_arm_rms_mm"] and 0 < demo["cramer_rao_rms_mm"]  # their agreement: the test below


@pytest.mark.slow
def test_the_demos_error_against_the_true_arm_is_its_cramer_rao_prediction_over_seeds(tmp_path):
    """The README's claim, the demo matches the Cramer-Rao prediction, at its defaults (100
    poses, 100 held out, 0.05 mm) over seeds 0-3. With the estimate off by delta ~ N(0, C),
    C = sigma^2 (J^T J)^-1 at the stated noise, each demo's squared error against the true arm
    (truth.json) summed over the held-out poses is sum_i w_i z_i^2, w the eigenvalues of
    C^1/2 J_v^T J_v C^1/2 (J_v at the held-out poses, from the record written); pooled over
    the four seeds, its ratio to the sum of the w (the demos' N CR^2) lies in the central 99.9%
    band of chi2_nu / nu, nu = (sum w)^2 / sum w^2 (Satterthwaite, about 80): chance rate 0.1%.
    The demo's numbers are recomputed from its files: the true error from the calibrated model
    and truth.json, the prediction from the record's covariance. It is notebook 02's experiment
    (TA-40, the same sizes and noise, a geometric fit; seed 7 there), whose one-seed 99.9% band
    on the RMS ratio is 0.54-1.52 (nu about 22); pooled over four seeds it is 0.76-1.26."""
    from scipy import stats

    from identification.accuracy import record_covariance
    from identification.calibrated_model import CalibratedModel
    from identification.data import read_measurements
    from identification.record import CalibrationRecord

    squared_errors, weights = 0.0, []
    for seed in range(4):
        out = tmp_path / f"demo{seed}"
        code, stdout, err = run("demo", "--out", out, "--seed", seed, "--json")
        assert code == 0, err
        demo = json.loads(stdout)
        record = CalibrationRecord.read(out / "calibration")
        heldout = read_measurements(out / "data" / "heldout.csv", 6)
        truth_mm = np.array(json.loads((out / "data" / "truth.json").read_text())["heldout_true_mm"])
        model = CalibratedModel.from_text(record.model_json, record.nominal_robot())
        predicted_mm = model.positions_mm(heldout.q_rad)
        error_mm2 = float(np.sum((predicted_mm - truth_mm) ** 2))
        assert np.sqrt(error_mm2 / len(truth_mm)) == pytest.approx(demo["true_arm_rms_mm"], rel=1e-6)
        em, covariance, columns, x = record_covariance(record)
        covariance = covariance * (0.05 / record.sigma_mm) ** 2  # at the stated noise, as the demo's CR
        jac = em.jacobian(x, heldout.q_rad, columns=columns).reshape(-1, len(columns))
        root = np.linalg.cholesky(covariance)
        w = np.linalg.eigvalsh(root.T @ jac.T @ jac @ root)
        assert np.sqrt(w.sum() / len(truth_mm)) == pytest.approx(demo["cramer_rao_rms_mm"], rel=1e-6)
        squared_errors += error_mm2
        weights.extend(w)
    w = np.array(weights)
    nu = w.sum() ** 2 / (w**2).sum()
    low, high = stats.chi2.ppf([0.0005, 0.9995], nu) / nu
    ratio = squared_errors / w.sum()
    print(f"demo seeds 0-3: (true error / Cramer-Rao)^2 = {ratio:.3f}, 99.9% band {low:.3f} .. {high:.3f} "
          f"(nu = {nu:.1f})")
    assert low < ratio < high


def test_the_text_output_names_every_file_written(tmp_path):
    assert run("simulate", "--out", tmp_path / "sim", "--poses", "40", "--heldout", "5")[0] == 0
    code, out, err = run("calibrate", tmp_path / "sim" / "calibration.csv", "--out", tmp_path / "cal")
    assert code == 0, err
    cal = tmp_path / "cal"
    assert (f"wrote {cal / 'calibrated.urdf'}, {cal / 'nominal.urdf'}, {cal / 'report.json'}, "
            f"{cal / 'poses.csv'}, {cal / 'model.json'} and {cal / 'ta40_calibrated_dh.urdf'}") in out
    assert sorted(p.name for p in cal.iterdir()) == ["calibrated.urdf", "model.json", "nominal.urdf",
                                                     "poses.csv", "report.json", "ta40_calibrated_dh.urdf"]


def test_version_is_the_one_in_pyproject():
    pyproject = (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    version = re.search(r'^version = "([^"]+)"', pyproject, re.MULTILINE).group(1)
    code, out, _ = run("--version")
    assert code == 0 and out == f"ta40-calib {version}\n"


def test_every_option_of_every_command_has_help():
    import argparse

    from identification.cli import _parser

    parser = _parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    missing = [f"{name} {'/'.join(a.option_strings) or a.dest}" for name, command in commands.items()
               for a in command._actions if not a.help]
    assert missing == []
    assert all(a.help for a in parser._actions)


def _messages(parser, argv, capsys):
    """What ``parser.parse_args(argv)`` prints (stdout, stderr) and its exit status."""
    with pytest.raises(SystemExit) as exited:
        parser.parse_args(argv)
    return (*capsys.readouterr(), exited.value.code)


ONE_COMMAND_ARGV = [[command, *tail] for command in ("calibrate", "export-dh", "report", "detect", "plan")
                    for tail in (["--help"], [], ["--bogus"], ["data.csv", "--out", "o", "--bogus"],
                                 ["data.csv", "--out", "o", "--model", "nope"], ["a", "b", "c", "d"])]


@pytest.mark.parametrize("argv", ONE_COMMAND_ARGV, ids=" ".join)
def test_the_parser_of_one_command_prints_what_the_parser_of_all_prints(argv, capsys):
    """A run builds only its command's subparser (issue 22: the others' modules are not
    imported); its help and every error are byte for byte those of the full parser."""
    from identification.cli import _parser

    one, full = _parser(argv), _parser()
    assert [a.choices for a in one._actions if a.dest == "command"][0].keys() == {argv[0]}
    assert _messages(one, argv, capsys) == _messages(full, argv, capsys)


FULL_PARSER_ARGV = [["--help"], [], ["bogus"], ["export_dh"], ["--bogus", "calibrate"]]


@pytest.mark.parametrize("argv", FULL_PARSER_ARGV, ids=str)
def test_help_no_command_and_an_unknown_command_get_the_full_parser(argv):
    from identification.cli import COMMAND_MODULES, _parser

    commands = [a.choices for a in _parser(argv)._actions if a.dest == "command"][0]
    assert len(commands) == len(COMMAND_MODULES)


def test_validate_help_names_the_nominal_urdf_beside_the_calibration():
    code, out, _ = run("validate", "--help")
    assert code == 0 and "nominal.urdf beside CALIBRATED" in out and "TA-40" not in out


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


def test_calibrate_real_ur5_from_the_command_line(tmp_path, ur5_plain_rms_mm):
    code, out, err = run("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf",
                         "--out", tmp_path / "ur5")
    assert code == 0, err
    code, out, err = run("validate", tmp_path / "ur5" / "calibrated.urdf", UR5_DATA / "valid.csv",
                         "--json")
    assert code == 0, err
    assert json.loads(out)["after"]["rms_mm"] < PLAIN_FIT_MARGIN * ur5_plain_rms_mm  # conftest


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


def test_an_existing_output_is_replaced_only_with_force_and_only_if_the_tool_wrote_it(tmp_path):
    """--force replaced any directory until issue 9; now only a previous output of ours."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    args = ("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf", "--out", out)
    for force in ((), ("--force",)):
        code, _, err = run(*args, *force)
        assert code == 2 and "holds files ta40-calib did not write (keep.txt)" in err, err
        assert (out / "keep.txt").read_text() == "mine"
    (out / "keep.txt").unlink()
    assert run(*args, "--force")[0] == 0  # an empty directory holds nothing to lose
    code, _, err = run(*args)
    assert code == 2 and "pass --force" in err
    code, _, err = run(*args, "--force")
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["calibrated.urdf", "model.json", "nominal.urdf",
                                                     "poses.csv", "report.json"]  # a UR5: no DH-offset URDF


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


def test_each_command_is_a_module_of_the_package_listed_once_and_none_imports_the_package():
    """identification/cli/: a command is a module with register(sub) and run(args) and one line
    in COMMANDS; the modules import cli.args and the library below, never the package itself
    (whose __init__ imports them: that would be a cycle)."""
    import ast

    import identification.cli as cli

    package = Path(cli.__file__).parent
    helpers = {"__init__", "__main__", "args", "summaries"}
    modules = {p.stem for p in package.glob("*.py")} - helpers
    assert sorted(m.__name__.rsplit(".", 1)[1] for m in cli.COMMANDS) == sorted(modules)
    assert all(callable(m.register) and callable(m.run) for m in cli.COMMANDS)
    for source in sorted(package.glob("*.py")):
        if source.stem in ("__init__", "__main__"):
            continue
        for node in ast.walk(ast.parse(source.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                absolute = node.module if node.level == 0 else None
                assert not (node.level == 1 and node.module is None), f"{source.name}: from . import"
                assert not (node.level == 2 and node.module == "cli"), f"{source.name}: from ..cli import"
                assert absolute != "identification.cli", f"{source.name}: from identification.cli import"
            if isinstance(node, ast.Import):
                assert "identification.cli" not in {a.name for a in node.names}, source.name


class _FakeLibc:
    """A C library that records ``mallopt`` calls (glibc's: it has ``gnu_get_libc_version``)."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []
        self.gnu_get_libc_version = lambda: b"2.36"

    def mallopt(self, parameter: int, value: int) -> int:
        self.calls.append((parameter, value))
        return 1


@pytest.mark.parametrize("user_variable, kept", [(None, "both"), ("MALLOC_TRIM_THRESHOLD_", "arenas"),
                                                 ("MALLOC_MMAP_THRESHOLD_", "arenas"),
                                                 ("MALLOC_ARENA_MAX", "thresholds"), ("GLIBC_TUNABLES", "")])
def test_the_command_line_keeps_freed_memory_unless_the_user_tuned_it(monkeypatch, user_variable, kept):
    """glibc keeps freed memory for the next arrays, in one heap (issue 22: the residual GP's page
    faults), set at start as the BLAS variables are: a threshold the user set wins over both
    thresholds, a MALLOC_ARENA_MAX over the heaps only (a container's does not cost the
    thresholds), GLIBC_TUNABLES over all."""
    import ctypes

    import identification.cli as cli

    libc = _FakeLibc()
    monkeypatch.setattr(ctypes, "CDLL", lambda name: libc)
    monkeypatch.setattr(sys, "platform", "linux")
    for name in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_ARENA_MAX", "GLIBC_TUNABLES"):
        monkeypatch.delenv(name, raising=False)
    if user_variable is not None:
        monkeypatch.setenv(user_variable, "131072")
    cli._keep_freed_memory()
    thresholds = [(cli.M_TRIM_THRESHOLD, cli.KEEP_FREED_BYTES), (cli.M_MMAP_THRESHOLD, cli.HEAP_BELOW_BYTES)]
    arenas = [(cli.M_ARENA_MAX, 1)]
    expected = {"both": thresholds + arenas, "arenas": arenas, "thresholds": thresholds, "": []}[kept]
    assert libc.calls == expected
