"""Data that are wrong in a quiet way: other units, another robot, glitches, files that do not
belong together. Each is refused with one line that names the cause and the fix (exit 2), or
handled correctly; none gives a confident wrong answer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.checks import ImplausibleEstimateError
from identification.data import MeasurementSet, read_measurements, write_measurements
from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin import load_ta40

from .conftest import UR5_DATA
from .test_cli import run


@pytest.fixture(scope="module")
def experiment():
    return simulate(ErrorModel(load_ta40()), n_poses=80, n_heldout=100, noise_mm=0.05, seed=8)


def _write(tmp_path, q, p, name="data.csv"):
    path = tmp_path / name
    write_measurements(path, MeasurementSet(np.asarray(q), np.asarray(p)))
    return path


def _refused(tmp_path, *args):
    code, out, err = run(*args)
    assert code == 2, (out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    return err


@pytest.mark.parametrize("unit, per_mm, name", [("in", 25.4, "inches"), ("cm", 10.0, "centimetres"),
                                                ("dm", 100.0, "decimetres"), ("m", 1000.0, "metres")])
def test_positions_in_another_unit_are_refused_with_the_factor_and_the_option(
        tmp_path, experiment, unit, per_mm, name):
    """The error model absorbs a uniform scale: without the check, inches converged to 0.003 mm
    with frame2.trans_x = -723 mm. The similarity registration finds the factor instead."""
    q, p = experiment.calibration.q_rad, experiment.calibration.positions_mm
    data = _write(tmp_path, q, p / per_mm)
    err = _refused(tmp_path, "calibrate", data, "--out", tmp_path / "out")
    assert f"look like {name}" in err and f"--length-unit {unit}" in err and "scaled by" in err
    assert not (tmp_path / "out").exists()
    code, _, err = run("calibrate", data, "--length-unit", unit, "--out", tmp_path / "ok")
    assert code == 0, err
    heldout = _write(tmp_path, experiment.heldout.q_rad, experiment.heldout.positions_mm / per_mm, "held.csv")
    code, out, err = run("validate", tmp_path / "ok" / "calibrated.urdf", heldout, "--length-unit", unit,
                         "--json")
    assert code == 0, err
    assert json.loads(out)["after"]["rms_mm"] < 0.2  # 3.5 x the noise of one coordinate


def test_a_scale_no_unit_explains_is_refused(tmp_path, experiment):
    q, p = experiment.calibration.q_rad, experiment.calibration.positions_mm
    err = _refused(tmp_path, "calibrate", _write(tmp_path, q, p * 1.3), "--out", tmp_path / "out")
    assert "scaled by 1.3" in err or "scaled by 1.29" in err
    assert "no unit this tool reads" in err


def test_a_scale_of_a_few_percent_warns_that_the_fit_absorbs_it(experiment):
    data = MeasurementSet(experiment.calibration.q_rad, experiment.calibration.positions_mm * 1.02, "s.csv")
    calibration = calibrate_measurements(load_ta40(), data, model="geometric")
    assert any("best scaled by 1.0" in w and "absorbs it" in w for w in calibration.warnings)
    plain = calibrate_measurements(load_ta40(), experiment.calibration, model="geometric")
    assert not any("best scaled" in w for w in plain.warnings)


def test_another_robots_data_are_refused_and_name_urdf(tmp_path):
    """The real UR5's rows calibrated as the default TA-40 (a forgotten --urdf)."""
    err = _refused(tmp_path, "calibrate", UR5_DATA / "calib.csv", "--out", tmp_path / "out")
    assert "may belong to another robot" in err and "--urdf" in err


def test_an_estimate_no_real_arm_has_is_refused_unless_forced(experiment):
    """A true wrist tilted by 8 deg (a wrong URDF, not an error): the fit finds it, and says it
    cannot be an error of this arm."""
    em = ErrorModel(load_ta40())
    x = experiment.true_x.copy()
    x[em.names.index("frame3.rot_x")] = np.radians(8.0)
    p = experiment.instrument.apply(em.positions_mm(x, experiment.calibration.q_rad))
    data = MeasurementSet(experiment.calibration.q_rad, p, "tilted.csv")
    with pytest.raises(ImplausibleEstimateError, match=r"^tilted.csv: the fit puts frame3.rot_x at 8 deg, "
                       r"beyond 5 deg.*pass force=True to accept it"):
        calibrate_measurements(em.robot, data, model="geometric")
    forced = calibrate_measurements(em.robot, data, force=True, model="geometric")
    assert forced.result.estimates["frame3.rot_x"][0] == pytest.approx(np.radians(8.0), abs=1e-3)
    assert any("accepted with force=True: frame3.rot_x" in w for w in forced.warnings)


def test_validate_refuses_files_that_do_not_belong_together(tmp_path, experiment):
    """A TA-40 calibration validated on real UR5 rows (it reported 'after RMS 3742 mm')."""
    data = _write(tmp_path, experiment.calibration.q_rad, experiment.calibration.positions_mm)
    assert run("calibrate", data, "--out", tmp_path / "cal")[0] == 0
    err = _refused(tmp_path, "validate", tmp_path / "cal" / "calibrated.urdf", UR5_DATA / "valid.csv")
    assert "another robot" in err or "do not belong together" in err
    # The same arm seen from another instrument set-up: the calibration's frame no longer applies.
    moved = experiment.heldout.positions_mm + np.array([500.0, 0.0, 0.0])
    err = _refused(tmp_path, "validate", tmp_path / "cal" / "calibrated.urdf",
                   _write(tmp_path, experiment.heldout.q_rad, moved, "moved.csv"))
    assert "probably do not belong together" in err


def test_validate_refuses_a_calibrated_urdf_of_another_chain(tmp_path):
    ur5_cal = tmp_path / "ur5"
    code, _, err = run("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf",
                       "--out", ur5_cal)
    assert code == 0, err
    err = _refused(tmp_path, "validate", ur5_cal / "calibrated.urdf", UR5_DATA / "valid.csv",
                   "--urdf", load_robot().source)
    assert "do not belong together" in err and "joint1" in err


@pytest.mark.parametrize("case, expected", [
    ("constant positions", "x, y and z are the same in every row"),
    ("constant joints", "every row has the same joint values"),
    ("glitch row", "data rows 17 are"),
    ("1e308", "beyond any instrument's range"),
])
def test_degenerate_data_name_the_actual_cause_not_units(tmp_path, experiment, case, expected):
    q, p = experiment.calibration.q_rad.copy(), experiment.calibration.positions_mm.copy()
    if case == "constant positions":
        p[:] = p[0]
    elif case == "constant joints":
        q[:] = q[0]
    elif case == "glitch row":
        p[16] = [1e6, 0.0, 0.0]
    else:
        p[:, 0] = 1e308
    err = _refused(tmp_path, "calibrate", _write(tmp_path, q, p), "--out", tmp_path / "out")
    assert expected in err and "unit" not in err.split(expected)[0]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_an_outlier_threshold_that_is_not_a_positive_number_is_refused_as_such(tmp_path, value):
    code, _, err = run("calibrate", UR5_DATA / "calib.csv", "--out", tmp_path / "out",
                       "--outlier-threshold", value)
    assert code == 2 and "--outlier-threshold" in err and "must be a positive number" in err
    assert "poses" not in err


PRISMATIC_ARM = """<?xml version="1.0"?>
<robot name="rpr">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/><origin xyz="0.2 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/><origin xyz="0.25 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l4"/><child link="tool"/>
    <origin xyz="0.05 0.04 0.1"/></joint>
</robot>
"""


def test_degrees_convert_revolute_columns_only_and_prismatic_columns_are_lengths(tmp_path):
    """--angle-unit deg used to scale a prismatic column by pi/180 too."""
    urdf = tmp_path / "rpr.urdf"
    urdf.write_text(PRISMATIC_ARM)
    em = ErrorModel(load_robot(urdf))
    assert em.joint_types == ("revolute", "prismatic", "revolute", "revolute")
    code, _, err = run("simulate", "--urdf", urdf, "--out", tmp_path / "sim", "--poses", "80")
    assert code == 0, err
    written = read_measurements(tmp_path / "sim" / "calibration.csv", 4)  # plain numbers, no types
    assert 0.0 <= written.q_rad[:, 1].min() and written.q_rad[:, 1].max() <= 500.0  # prismatic in mm
    assert written.q_rad[:, 1].max() > 5.0
    text = (tmp_path / "sim" / "calibration.csv").read_text().splitlines()
    rows = [line.split(",") for line in text if line and not line.startswith(("#", "q1"))]
    for row in rows:
        row[0], row[2], row[3] = (repr(float(np.degrees(float(row[i])))) for i in (0, 2, 3))
    (tmp_path / "deg.csv").write_text("q1,q2,q3,q4,x,y,z\n" + "\n".join(",".join(r) for r in rows) + "\n")
    deg = read_measurements(tmp_path / "deg.csv", 4, angle_unit="deg", joint_types=em.joint_types)
    rad = read_measurements(tmp_path / "sim" / "calibration.csv", 4, joint_types=em.joint_types)
    np.testing.assert_allclose(deg.q_rad, rad.q_rad, rtol=1e-12)
    assert rad.q_rad[:, 1].max() <= 0.5  # m, as Pinocchio takes it
    code, _, err = run("calibrate", tmp_path / "deg.csv", "--urdf", urdf, "--angle-unit", "deg",
                       "--out", tmp_path / "cal")
    assert code == 0, err
    code, out, err = run("validate", tmp_path / "cal" / "calibrated.urdf", tmp_path / "sim" / "heldout.csv",
                         "--json")
    assert code == 0, err
    assert json.loads(out)["after"]["rms_mm"] < 0.2


def test_the_ur5s_own_urdf_with_limits_of_two_pi_round_trips(tmp_path):
    """Radians up to 6.29 on joints limited to +-2 pi are radians, not degrees."""
    urdf = UR5_DATA / "robot.urdf"
    code, _, err = run("simulate", "--urdf", urdf, "--out", tmp_path / "sim", "--poses", "80")
    assert code == 0, err
    sim, cal = tmp_path / "sim", tmp_path / "cal"
    code, _, err = run("calibrate", sim / "calibration.csv", "--urdf", urdf, "--out", cal)
    assert code == 0, err
    code, out, err = run("validate", cal / "calibrated.urdf", sim / "heldout.csv", "--json")
    assert code == 0, err
    assert json.loads(out)["after"]["rms_mm"] < 0.2
