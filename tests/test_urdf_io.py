"""URDF in and out: the one ``<origin>`` writer, the calibrated URDF keeping everything of
the robot's own, and the calibrated arm as a ``yourdfpy.URDF``."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from ta40_pin import load_ta40
from ta40_pin.urdf_io import origin_attributes, origin_xml, placement_from_origin


def _random_placements(n: int, seed: int) -> list[pin.SE3]:
    rng = np.random.default_rng(seed)
    placements = [pin.SE3(pin.exp3(rng.normal(size=3) * 2.0), rng.uniform(-2.0, 2.0, 3)) for _ in range(n)]
    for pitch in (np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-9):  # where roll and yaw share an axis
        placements.append(pin.SE3(pin.rpy.rpyToMatrix(0.3, pitch, -1.2), np.array([0.1, 0.0, -0.2])))
    placements += [pin.SE3.Identity(), pin.SE3(pin.rpy.rpyToMatrix(np.pi, 0.0, 0.0), np.zeros(3))]
    return placements


def test_an_origin_written_and_read_back_is_the_same_placement():
    for placement in _random_placements(500, seed=7):
        back = placement_from_origin(origin_attributes(placement))
        assert np.abs(back.translation - placement.translation).max() < 1e-15
        assert np.abs(back.rotation - placement.rotation).max() < 1e-14


def test_an_origin_is_written_the_same_way_every_time_and_tiny_values_as_zero():
    placement = pin.SE3(pin.rpy.rpyToMatrix(1e-17, -0.0, 0.5), np.array([3e-16, -0.0, 0.25]))
    assert origin_xml(placement) == '<origin xyz="0.0 0.0 0.25" rpy="0.0 0.0 0.5"/>'
    assert placement_from_origin(None) == pin.SE3.Identity()
    assert placement_from_origin({"xyz": "1 2 3"}) == pin.SE3(np.eye(3), np.array([1.0, 2.0, 3.0]))


def test_a_tool_link_is_written_by_the_origin_writer():
    offset = pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.01, 0.0, 0.1]))
    robot = load_ta40().with_tool("frame6", offset, "reflector")
    joint = ET.fromstring(robot.urdf).find("joint[@name='reflector_joint']")
    assert joint is not None and joint.find("origin").attrib == origin_attributes(offset)
    fid = robot.frame_id("reflector")
    assert robot.model.frames[fid].placement.isApprox(
        robot.model.frames[robot.frame_id("frame6")].placement * offset, 1e-14)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_pinocchio_reads_a_written_origin_at_gimbal_lock_as_the_placement(pitch):
    placement = pin.SE3(pin.rpy.rpyToMatrix(0.4, pitch, 1.1), np.array([0.2, -0.1, 0.3]))
    text = (f'<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="fixed">'
            f'<parent link="a"/><child link="b"/>{origin_xml(placement)}</joint></robot>')
    model = pin.buildModelFromXML(text)
    assert model.frames[model.getFrameId("b")].placement.isApprox(placement, 1e-14)
