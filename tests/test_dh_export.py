"""The calibrated DH table: it reproduces the calibrated arm exactly, on the TA-40, a UR5 and a Panda."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from identification.dh_export import CONVENTION, dh_tool_positions_mm, export_calibration, export_dh
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.dh import TA40_DH
from ta40_pin.robots import EXAMPLE_ROBOTS, example_robots_dir

from .conftest import pinocchio_tool_positions_mm


def _robot(name: str):
    if name == "ta40":
        return load_robot()
    relative, tool = EXAMPLE_ROBOTS[name]
    return load_robot(example_robots_dir() / relative, tool)


@functools.cache
def _record(name: str) -> CalibrationRecord:
    robot = _robot(name)
    experiment = simulate(ErrorModel(robot), 60, 5, seed=3)
    return CalibrationRecord.from_calibration(robot, calibrate_measurements(robot, experiment.calibration,
                                                                            model="geometric"))


@pytest.fixture(params=["ta40", "ur5", "panda"])
def record(request) -> CalibrationRecord:
    return _record(request.param)


def test_the_table_reproduces_the_calibrated_urdf_to_1e_6_mm(record):
    """(base A_1 ... A_n tool)[:3, 3] equals Pinocchio on calibrated.urdf at random configurations."""
    table = export_calibration(record)
    calibrated = record.calibrated_robot()
    q = ErrorModel(calibrated).random_configurations(200, seed=7)
    gap = np.linalg.norm(dh_tool_positions_mm(table, q) - pinocchio_tool_positions_mm(calibrated, q), axis=1)
    assert gap.max() < 1e-6
    # the errors are really in it: the nominal table misses by about the calibration's correction
    nominal = export_dh(record.nominal_robot(), record.nominal_robot())
    registered = record.registration.transform().apply(dh_tool_positions_mm(nominal, q))
    assert np.linalg.norm(registered - pinocchio_tool_positions_mm(calibrated, q), axis=1).max() > 0.1


def test_the_nominal_ta40_table_is_the_printed_one_with_hayati_on_joints_2_and_3():
    robot = load_robot()
    table = export_dh(robot, robot)
    for row, printed in zip(table.joints, TA40_DH.joints):
        assert row.a_mm == pytest.approx(printed.a_mm, abs=1e-9)
        assert row.d_mm == pytest.approx(printed.d_mm, abs=1e-9)
        assert row.alpha_rad == pytest.approx(printed.alpha_rad, abs=1e-12)
        assert math.remainder(row.theta_offset_rad - printed.theta_offset_rad, 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-12)
    assert [row.hayati for row in table.joints] == [False, True, False, False, False, False]
    np.testing.assert_allclose(table.base_mm, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(table.tool_mm, np.eye(4), atol=1e-9)


def test_a_tilt_between_the_parallel_axes_goes_into_beta_not_a_far_common_normal():
    joint2 = export_calibration(_record("ta40")).joints[1]
    assert joint2.hayati and joint2.d_mm == 0.0
    assert 0 < abs(joint2.beta_rad) < math.radians(1)  # the simulated arm's small tilt
    assert abs(joint2.a_mm - 753.0) < 10


def test_export_dh_writes_the_issue_layout_and_names_bad_input(tmp_path):
    calibration = _record("ta40").write(tmp_path / "cal")
    out = tmp_path / "dh.json"
    proc = subprocess.run([sys.executable, "-m", "identification.cli", "export-dh", str(calibration),
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Hayati beta on joint2" in proc.stdout
    difference = float(proc.stdout.split("calibrated.urdf over 1000 random configurations: ")[1].split()[0])
    assert difference < 1e-6
    table = json.loads(out.read_text())
    assert list(table) == ["convention", "joints", "base", "tool"] and table["convention"] == CONVENTION
    assert list(table["joints"][0]) == ["name", "theta_offset_rad", "d_mm", "a_mm", "alpha_rad", "beta_rad"]
    assert np.shape(table["base"]) == (4, 4) and np.shape(table["tool"]) == (4, 4)

    bad = subprocess.run([sys.executable, "-m", "identification.cli", "export-dh", str(tmp_path / "none"),
                          "--out", str(tmp_path / "x.json")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "none" in bad.stderr and not (tmp_path / "x.json").exists()


def test_calibrate_writes_the_ta40_in_dh_offset_form_beside_the_generic_urdf(tmp_path):
    """ta40_calibrated_dh.urdf: dh_to_urdf(TA40_DH.with_offsets(...), beta as rot_y, base, tool)
    read by Pinocchio gives the calibrated URDF's positions; other arms get no such file."""
    from identification.dh_export import DH_URDF
    from ta40_pin.robot import Robot

    directory = _record("ta40").write(tmp_path / "ta40")
    assert (directory / DH_URDF).exists()
    dh_robot = Robot.from_urdf(directory / DH_URDF, "tool")
    calibrated = CalibrationRecord.read(directory).calibrated_robot()
    q = ErrorModel(calibrated).random_configurations(200, seed=8)
    gap = pinocchio_tool_positions_mm(dh_robot, q) - pinocchio_tool_positions_mm(calibrated, q)
    assert np.linalg.norm(gap, axis=1).max() < 1e-6
    assert "generated by ta40_pin.urdf_gen from the DH table 'ta40'" in (directory / DH_URDF).read_text()
    assert not (_record("ur5").write(tmp_path / "ur5") / DH_URDF).exists()


def test_the_dh_offset_urdf_is_a_value_of_the_record_and_writing_it_parses_no_urdf(tmp_path, monkeypatch):
    """from_calibration computes ta40_calibrated_dh.urdf (the record's ``dh_urdf``); write writes
    that text, parsing nothing, and read gives it back; dh_export imports nothing of record."""
    import ast
    import inspect

    import identification.dh_export as dh_export
    from identification.dh_export import DH_URDF
    from ta40_pin.robot import Robot

    record = _record("ta40")
    assert record.dh_urdf.startswith('<?xml version="1.0"?>') and _record("ur5").dh_urdf == ""

    def no_parse(*args, **kwargs):
        raise AssertionError("write parsed a URDF")

    with monkeypatch.context() as patched:
        patched.setattr(Robot, "from_urdf", classmethod(no_parse))
        directory = record.write(tmp_path / "ta40")
    assert (directory / DH_URDF).read_text() == record.dh_urdf
    assert CalibrationRecord.read(directory).dh_urdf == record.dh_urdf
    imported = [node.module or "" for node in ast.walk(ast.parse(inspect.getsource(dh_export)))
                if isinstance(node, ast.ImportFrom)]
    assert not [name for name in imported if "record" in name], imported
