"""export-ros: the calibrated description for a driver, and UR's kinematics.yaml.

kinematics.yaml is checked the way ur_description uses it: the test builds the chain its
xacro builds (each joint: <origin xyz="x y z" rpy="roll pitch yaw"/> then a rotation about
its z axis), with its own numpy rotations, and compares the last link's pose with Pinocchio's
forward kinematics of the calibrated URDF, to 1e-9 mm."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest
import yaml

from identification.data import read_measurements
from identification.outputs import OutputExistsError
from identification.record import CalibrationRecord
from identification.ros_export import UR_KEYS, base_rooted_urdf, export_ros
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot

from .conftest import UR5_DATA


@functools.cache
def _ur5_record() -> CalibrationRecord:
    robot = load_robot(UR5_DATA / "robot.urdf")
    data = read_measurements(UR5_DATA / "calib.csv", 6)
    calibration = calibrate_measurements(robot, data, model="geometric")
    return CalibrationRecord.from_calibration(robot, calibration)


def _rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _xacro_chain(kinematics: dict, q: np.ndarray) -> np.ndarray:
    """The 4x4 pose of wrist_3_link in the shoulder joint's parent link, as the xacro builds it."""
    pose = np.eye(4)
    for key, angle in zip(UR_KEYS, q):
        e = kinematics[key]
        origin = np.eye(4)
        origin[:3, :3] = _rotation(2, e["yaw"]) @ _rotation(1, e["pitch"]) @ _rotation(0, e["roll"])
        origin[:3, 3] = [e["x"], e["y"], e["z"]]
        joint = np.eye(4)
        joint[:3, :3] = _rotation(2, angle)
        pose = pose @ origin @ joint
    return pose


def test_ur_kinematics_yaml_rebuilt_as_ur_description_does_is_the_calibrated_urdf_to_1e_9_mm(tmp_path):
    record = _ur5_record()
    directory = record.write(tmp_path / "cal")
    result = export_ros(directory, tmp_path / "pkg")
    kinematics = yaml.safe_load((tmp_path / "pkg" / "config" / "kinematics.yaml").read_text())["kinematics"]
    assert set(kinematics) == {*UR_KEYS, "hash"} and kinematics["hash"].startswith("ta40-calib_")
    model = pin.buildModelFromXML(base_rooted_urdf(record.calibrated_urdf))
    data = model.createData()
    frame = model.getFrameId("link6")
    rng = np.random.default_rng(4)
    for q in rng.uniform(-3.0, 3.0, (20, 6)):
        pin.framesForwardKinematics(model, data, q)
        expected = data.oMf[frame].homogeneous
        built = _xacro_chain(kinematics, q)
        assert np.abs(built[:3, 3] - expected[:3, 3]).max() * 1e3 < 1e-9  # mm
        assert np.abs(built[:3, :3] - expected[:3, :3]).max() < 1e-12
    # the calibration moved the origins: kinematics.yaml is not the nominal arm's
    nominal = pin.buildModelFromXML(record.nominal_urdf)
    nominal_data = nominal.createData()
    pin.framesForwardKinematics(nominal, nominal_data, np.zeros(6))
    assert np.abs(_xacro_chain(kinematics, np.zeros(6))[:3, 3]
                  - nominal_data.oMf[nominal.getFrameId("link6")].translation).max() * 1e3 > 0.1
    assert any("tool" in w for w in result.warnings)
    readme = (tmp_path / "pkg" / "README.md").read_text()
    assert "kinematics_params_file" in readme and "robot_state_publisher" in readme


def test_the_base_rooted_urdf_is_calibrated_urdf_without_the_instrument(tmp_path):
    """Its tool point is calibrated.urdf's mapped back through the instrument registration."""
    record = _ur5_record()
    base = pin.buildModelFromXML(base_rooted_urdf(record.calibrated_urdf))
    full = pin.buildModelFromXML(record.calibrated_urdf)
    q = np.random.default_rng(5).uniform(-3.0, 3.0, 6)
    tool = []
    for model in (base, full):
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        tool.append(data.oMf[model.getFrameId("tool")].translation * 1e3)
    registration = record.registration.transform()
    np.testing.assert_allclose(registration.apply(tool[0][None])[0], tool[1], atol=1e-9)
    assert "instrument" not in base.names and base.names[1] == "shoulder_pan"


def test_a_compliance_calibration_says_what_the_urdf_cannot_hold_and_another_arm_gets_no_ur_yaml(tmp_path):
    from identification.kinematic_errors import ErrorModel

    robot = load_robot()
    experiment = simulate(ErrorModel(robot), 80, 5, noise_mm=0.05, seed=2, deflection_mm=1.5)
    calibration = calibrate_measurements(robot, experiment.calibration, model="compliance")
    directory = CalibrationRecord.from_calibration(robot, calibration).write(tmp_path / "cal")
    result = export_ros(directory, tmp_path / "pkg")
    assert not (tmp_path / "pkg" / "config").exists()
    assert len(result.warnings) == 1 and "cannot go into a URDF" in result.warnings[0]
    readme = (tmp_path / "pkg" / "README.md").read_text()
    assert "mm RMS" in result.warnings[0] and result.warnings[0] in readme
    with pytest.raises(OutputExistsError):
        export_ros(directory, tmp_path / "pkg")
    export_ros(directory, tmp_path / "pkg", force=True)
    with pytest.raises(Exception, match="cal"):
        export_ros(directory, directory / "pkg")  # never inside the calibration it reads
    assert not (directory / "pkg").exists()


def test_export_ros_from_the_command_line_writes_the_folder_and_says_what_it_cannot_hold(tmp_path):
    import subprocess
    import sys

    directory = _ur5_record().write(tmp_path / "cal")
    command = [sys.executable, "-m", "identification.cli", "export-ros", str(directory),
               "--out", str(tmp_path / "pkg")]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "config/kinematics.yaml" in proc.stdout and "warning:" in proc.stderr and "tool" in proc.stderr
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    forced = subprocess.run([*command, "--force"], capture_output=True, text=True, timeout=300)
    assert forced.returncode == 0, forced.stderr
