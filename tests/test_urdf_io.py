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


# --------------------------------------------------------------------------- the calibrated URDF


def _calibrated(name: str, n_poses: int = 60):
    from identification.estimation import calibrate
    from identification.kinematic_errors import ErrorModel
    from identification.simulation import simulate
    from identification.workflow import load_robot
    from ta40_pin.robots import load_robot_by_name

    named = load_robot_by_name(name)
    em = ErrorModel(load_robot(named.source, named.tool_frame))
    experiment = simulate(em, n_poses=n_poses, n_heldout=30, noise_mm=0.05, seed=4)
    return calibrate(em, experiment.calibration.q_rad, experiment.calibration.positions_mm), experiment


def _shape(element: ET.Element, skip_origin_of: set[str]) -> tuple:
    """An element as nested tuples (tag, attributes, text, children), whitespace ignored;
    the ``<origin>`` of the joints named in ``skip_origin_of`` left out."""
    skip = element.tag == "joint" and element.get("name") in skip_origin_of
    children = [c for c in element if not (skip and c.tag == "origin")]
    return (element.tag if isinstance(element.tag, str) else "comment", dict(element.attrib),
            (element.text or "").strip(), tuple(_shape(c, skip_origin_of) for c in children))


def _with_comments(text: str) -> ET.Element:
    return ET.fromstring(text, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_the_calibrated_urdf_keeps_every_element_of_the_robots_own_in_order(name):
    """example-robot-data's UR5 has <transmission> and <gazebo> elements, its Panda <mimic>
    and <safety_controller>, both comments: all a controller or simulator may need."""
    from identification.urdf_export import calibrated_urdf, fixed_tool_joint

    result, _ = _calibrated(name)
    robot = result.error_model.robot
    changed = {*result.error_model.joint_names, fixed_tool_joint(robot)}  # the origins it rewrites
    source, written = _with_comments(robot.urdf), _with_comments(calibrated_urdf(result))
    assert [e.tag for e in written[:2]] == ["link", "joint"] and written[0].get("name") == "instrument"
    assert written[1].get("name").startswith("instrument_to_")
    expected = _shape(source, changed)
    got = _shape(written, changed)
    assert got[:3] == expected[:3] and got[3][2:] == expected[3]  # all but the two new elements
    for tag in ("transmission", "gazebo", "mimic", "safety_controller"):
        assert len(written.findall(f".//{tag}")) == len(source.findall(f".//{tag}"))


@pytest.mark.parametrize("name", ["ta40", "panda"])
def test_the_calibrated_yourdfpy_urdf_predicts_what_the_calibrated_model_does(name):
    """yourdfpy's own forward kinematics (its URDF parser, rpy and scene graph) on the
    calibrated arm, at held-out poses, against the in-memory calibrated model: 1e-9 mm."""
    from identification import calibrated_yourdfpy

    result, experiment = _calibrated(name)
    em = result.error_model
    urdf = calibrated_yourdfpy(result)
    assert urdf.base_link == "instrument"
    q_rad = experiment.heldout.q_rad
    predicted_mm = result.predict_mm(q_rad)
    for q, expected_mm in zip(q_rad, predicted_mm):
        urdf.update_cfg(dict(zip(em.joint_names, q)))
        position_mm = urdf.get_transform(em.robot.tool_frame, "instrument")[:3, 3] * 1e3
        assert np.abs(position_mm - expected_mm).max() < 1e-9
    assert urdf.actuated_joint_names[:len(em.joint_names)] == em.joint_names


@pytest.mark.parametrize("text", ["/data/arm--v2/ta40.urdf", "tab\tand\nnewline", "bell\x07 del\x7f",
                                  "caf\u00e9 \u20ac", "lone \ud800 surrogate", "\ufffe\uffff",
                                  "\U0001f916 arm"])
def test_the_urdf_comment_filter_replaces_what_xml_forbids_ascii_or_not(text):
    """calibrated.urdf's comment: ASCII text skips the regex of every allowed code point
    (compiled only when needed, issue 22) with the result the regex gives."""
    import re

    from identification.urdf_export import _comment_text

    forbidden = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
    expected = forbidden.sub("?", text)
    while "--" in expected:
        expected = expected.replace("--", "- -")
    assert _comment_text(text) == expected
