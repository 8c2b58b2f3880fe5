"""Bad and degenerate data through the command line: exit 2, one line, nothing written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from identification.data import MeasurementSet, write_measurements
from identification.error_model import ErrorModel
from identification.simulation import simulate
from ta40_pin import load_ta40

from .test_cli import run


@pytest.fixture(scope="module")
def experiment():
    return simulate(ErrorModel(load_ta40()), n_poses=80, n_heldout=1, noise_mm=0.05, seed=8)


def _write(tmp_path, q, p, name="data.csv"):
    path = tmp_path / name
    write_measurements(path, MeasurementSet(np.asarray(q), np.asarray(p)))
    return path


def _refused(tmp_path, data, *flags):
    code, out, err = run("calibrate", data, "--out", tmp_path / "out", *flags)
    assert code == 2, (out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    return err


def test_angles_in_degrees_are_refused_with_the_flag_that_fixes_them(tmp_path, experiment):
    q, p = experiment.calibration.q_rad, experiment.calibration.positions_mm
    err = _refused(tmp_path, _write(tmp_path, np.degrees(q), p))
    assert "data.csv" in err and "read as degrees" in err and "--angle-unit deg" in err
    code, _, err = run("calibrate", tmp_path / "data.csv", "--angle-unit", "deg", "--out", tmp_path / "ok")
    assert code == 0, err


def test_positions_in_metres_are_refused_with_the_flag_that_fixes_them(tmp_path, experiment):
    q, p = experiment.calibration.q_rad, experiment.calibration.positions_mm
    err = _refused(tmp_path, _write(tmp_path, q, p / 1000.0))
    assert "look like metres" in err and "--length-unit m" in err
    code, _, err = run("calibrate", tmp_path / "data.csv", "--length-unit", "m", "--out", tmp_path / "ok")
    assert code == 0, err


def test_joint_values_beyond_the_limits_warn_or_are_refused_with_strict(tmp_path, experiment):
    q = experiment.calibration.q_rad.copy()
    q[4, 1] = 2.5  # joint 2 limit is +-120 deg = 2.09 rad
    data = _write(tmp_path, q, experiment.calibration.positions_mm)
    code, out, err = run("calibrate", data, "--out", tmp_path / "ok")
    assert code == 0, err
    assert "warning:" in err and "outside the robot's limits" in err and "data row 5" in err
    report = json.loads((tmp_path / "ok" / "report.json").read_text())
    assert any("limits" in w for w in report["warnings"])
    code, _, err = run("calibrate", data, "--strict", "--out", tmp_path / "strict")
    assert code == 2 and "data row 5, column q2" in err and not (tmp_path / "strict").exists()


def test_duplicated_rows_warn(tmp_path, experiment):
    q = np.vstack([experiment.calibration.q_rad, experiment.calibration.q_rad[:3]])
    p = np.vstack([experiment.calibration.positions_mm, experiment.calibration.positions_mm[:3]])
    code, _, err = run("calibrate", _write(tmp_path, q, p), "--out", tmp_path / "ok")
    assert code == 0 and "3 duplicated rows" in err


def test_a_joint_that_never_moved_keeps_its_parameters_at_nominal_and_says_which_joint(tmp_path, experiment):
    q = experiment.calibration.q_rad.copy()
    q[:, 5] = 0.3
    data = _write(tmp_path, q, experiment.calibration.positions_mm)
    code, out, err = run("calibrate", data, "--out", tmp_path / "fixed")
    assert code == 0, err
    assert "frame6.trans_x, frame6.trans_y" in err and "joint 'joint6' (q6) moves by only 0 rad" in err
    report = json.loads((tmp_path / "fixed" / "report.json").read_text())
    assert report["fixed_parameters"] == ["frame6.trans_x", "frame6.trans_y"]
    assert [u["cause"] for u in report["undetermined"]] == ["joint", "joint"]
    assert "frame6.trans_x" not in report["identifiable_parameters"]
    err = _refused(tmp_path, data, "--strict")
    assert "cannot determine frame6.trans_x, frame6.trans_y" in err and "drop --strict" in err


def test_same_inputs_give_byte_identical_outputs(tmp_path):
    for name in ("a", "b"):
        assert run("simulate", "--out", tmp_path / f"sim_{name}", "--seed", "5", "--poses", "50")[0] == 0
    for f in ("calibration.csv", "heldout.csv", "truth.json"):
        assert (tmp_path / "sim_a" / f).read_bytes() == (tmp_path / "sim_b" / f).read_bytes()
    data = tmp_path / "sim_a" / "calibration.csv"
    for name in ("a", "b"):
        assert run("calibrate", data, "--out", tmp_path / f"cal_{name}")[0] == 0
    for f in ("calibrated.urdf", "report.json", "poses.csv", "nominal.urdf"):
        assert (tmp_path / "cal_a" / f).read_bytes() == (tmp_path / "cal_b" / f).read_bytes()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_calibration_leaves_no_directory(tmp_path, sig):
    ex = simulate(ErrorModel(load_ta40()), n_poses=50000, n_heldout=1, noise_mm=0.05, seed=1)
    data = tmp_path / "big.csv"
    write_measurements(data, ex.calibration)
    proc = subprocess.Popen(
        [sys.executable, "-m", "identification.cli", "calibrate", str(data), "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    time.sleep(2.0)  # start-up and reading done; solving
    assert proc.poll() is None, "finished before the signal: make the data set bigger"
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "Traceback" not in err and "interrupted" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv"]


def test_a_solver_that_does_not_converge_names_the_file_and_the_likely_cause(tmp_path, experiment):
    from identification.estimation import calibrate
    from identification.workflow import Calibration, write_calibration
    from ta40_pin import CalibrationError

    em = ErrorModel(load_ta40())
    data = experiment.calibration
    stopped = calibrate(em, data.q_rad, data.positions_mm, max_evaluations=2)
    assert not stopped.converged
    with pytest.raises(CalibrationError, match=r"^<simulated calibration>: the solver did not converge "
                       r".*last RMS residual .* mm; .*Nothing was written"):
        write_calibration(tmp_path / "out", em.robot, Calibration(stopped, data))
    assert list(tmp_path.iterdir()) == []


def test_a_joint_with_too_small_a_range_warns_and_names_the_weak_parameters(tmp_path, experiment):
    """Joint 6 moving by +-3 mrad: identifiable in exact arithmetic, poorly in practice."""
    em = ErrorModel(load_ta40())
    q = experiment.calibration.q_rad.copy()
    q[:, 5] = 0.3 + np.random.default_rng(0).uniform(-0.003, 0.003, len(q))
    p = experiment.instrument.apply(em.positions_mm(experiment.true_x, q))
    p += np.random.default_rng(1).normal(0, 0.05, p.shape)
    code, _, err = run("calibrate", _write(tmp_path, q, p), "--out", tmp_path / "ok")
    assert code == 0, err
    assert "determine some parameters poorly" in err and "frame6.trans_" in err


def test_non_convergence_on_another_robots_data_points_to_the_urdf(tmp_path, experiment):
    """TA-40 rows fitted as a UR5 for two evaluations: residuals far beyond any arm error."""
    from identification.estimation import calibrate
    from identification.workflow import Calibration, write_calibration
    from ta40_pin import CalibrationError
    from ta40_pin.robots import load_robot_by_name

    ur5 = ErrorModel(load_robot_by_name("ur5"))
    data = experiment.calibration
    stopped = calibrate(ur5, data.q_rad, data.positions_mm, max_evaluations=2)
    with pytest.raises(CalibrationError, match=r"another robot \(pass its URDF with --urdf\)"):
        write_calibration(tmp_path / "out", ur5.robot, Calibration(stopped, data))
