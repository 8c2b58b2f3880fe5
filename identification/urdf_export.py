"""Write a calibrated URDF: the identified errors folded into the robot's own URDF.

* A new root link (``instrument`` by default) is the measuring instrument's frame; a
  fixed joint ``instrument_to_<old root>`` carries the registered base transform.
* Joint k+1 of the chain gets ``origin * A E(e_k) A^-1`` (A: the error frame's axis
  alignment, :mod:`identification.kinematic_errors`).
* The fixed joint that carries the tool link gets ``origin * E(e_n)``.

Everything else (joint names and order, limits, other links, visuals, transmissions,
gazebo and unknown elements, comments) is kept, so a controller that loads the nominal
URDF loads this one the same way. Lengths in m.

**Written with xml.etree, not yourdfpy.** The calibrated URDF is the robot's own file with
some ``<origin>`` elements changed, so the file is edited as an XML tree: every element
the file has stays, in its order, whether or not a URDF library models it. yourdfpy
(0.0.60) would lose what a controller or simulator needs: it writes neither
``<transmission>`` nor ``<gazebo>`` (the UR5 of example-robot-data has 6 and 8), nor a
joint's ``<mimic>``, ``<safety_controller>`` or ``<calibration>`` (the Panda's fingers and
limits), nor any tag it does not know (``<ros2_control>``), nor comments, and it writes
every link before every joint. Origins go through the project's one writer
(:mod:`ta40_pin.urdf_io`, shortest round-trip numbers), so the output is
byte-deterministic. yourdfpy serves where it is the better tool: :func:`calibrated_yourdfpy`
gives the calibrated arm as a ``yourdfpy.URDF`` (forward kinematics, a trimesh scene),
and the tests read calibrated URDFs back with it and with Pinocchio.
"""

from __future__ import annotations

import functools
import re
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, Any

import pinocchio as pin

from ta40_pin.errors import URDFError
from ta40_pin.generalized_errors import error_transform
from ta40_pin.urdf_io import load_yourdfpy, origin_attributes, placement_from_origin

from .estimation import CalibrationResult

if TYPE_CHECKING:
    import yourdfpy

    from ta40_pin.robot import Robot

__all__ = ["calibrated_urdf", "calibrated_yourdfpy", "fixed_tool_joint"]


def _read_origin(joint: ET.Element) -> pin.SE3:
    return placement_from_origin(joint.find("origin"))


def _write_origin(joint: ET.Element, placement: pin.SE3) -> None:
    origin = joint.find("origin")
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    origin.attrib.update(origin_attributes(placement))


def _parse(robot: Robot) -> ET.Element:
    if robot.urdf is None:
        raise URDFError(
            robot.source, "the calibrated URDF is written from the robot's URDF, and this robot has none"
        )
    try:  # comments inside <robot> are kept too
        return ET.fromstring(robot.urdf, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    except ET.ParseError as err:
        raise URDFError(robot.source, f"malformed XML: {err}") from err


def _tool_joint(tree: ET.Element, tool_link: str) -> ET.Element | None:
    """The fixed joint whose child is ``tool_link``, if there is one."""
    for joint in tree.findall("joint"):
        child = joint.find("child")
        if child is not None and child.get("link") == tool_link and joint.get("type") == "fixed":
            return joint
    return None


def fixed_tool_joint(robot: Robot) -> str | None:
    """Name of the fixed joint that carries the robot's tool link, or None."""
    joint = _tool_joint(_parse(robot), robot.tool_frame)
    return None if joint is None else joint.get("name")


def calibrated_urdf(result: CalibrationResult, instrument_link: str = "instrument") -> str:
    """URDF text of the calibrated arm, rooted at the instrument frame.

    Args:
        result: The fit whose errors the URDF carries.
        instrument_link: The name of the root link (the instrument frame).

    Returns:
        The URDF text.
    """
    em = result.error_model
    robot = em.robot
    tree = _parse(robot)
    joints = {j.get("name"): j for j in tree.findall("joint")}
    links = [link.get("name") for link in tree.findall("link")]
    if instrument_link in links:
        raise URDFError(robot.source, f"already has a link {instrument_link!r}")
    for k, name in enumerate(em.joint_names):
        joint = joints[name]
        _write_origin(joint, _read_origin(joint) * em.error_in_joint_frame(result.x, k))
    tool_joint = _tool_joint(tree, robot.tool_frame)
    if tool_joint is None:
        raise URDFError(
            robot.source, f"the tool frame {robot.tool_frame!r} must be a link attached by a fixed joint "
            "(add one: Robot.with_tool)"
        )
    e = result.x[6 * em.n_joints: 6 * em.n_frames]  # the tool frame's errors (joint terms follow)
    _write_origin(tool_joint, _read_origin(tool_joint) * error_transform(e))
    children = {child.get("link") for j in joints.values() if (child := j.find("child")) is not None}
    roots = [name for name in links if name is not None and name not in children]
    if len(roots) != 1:
        raise URDFError(robot.source, f"expected one root link, found {roots}")
    registration = result.registration
    tree.insert(0, ET.Element("link", name=instrument_link))
    mount = ET.Element("joint", name=f"{instrument_link}_to_{roots[0]}", type="fixed")
    ET.SubElement(mount, "parent", link=instrument_link)
    ET.SubElement(mount, "child", link=roots[0])
    _write_origin(mount, pin.SE3(registration.rotation, registration.translation_mm * 1e-3))
    tree.insert(1, mount)
    ET.indent(tree)
    body = ET.tostring(tree, encoding="unicode")
    note = _comment_text(f"calibrated by ta40-calib from {robot.source}: root link {instrument_link!r} "
                         "is the measuring instrument's frame; lengths in m, angles in rad")
    return '<?xml version="1.0"?>\n' + f"<!-- {note} -->\n" + body + "\n"


def calibrated_yourdfpy(result: CalibrationResult, instrument_link: str = "instrument",
                        **options: Any) -> yourdfpy.URDF:  # yourdfpy.URDF.load's options
    """The calibrated arm (:func:`calibrated_urdf`) as a ``yourdfpy.URDF``, rooted at the
    instrument frame: ``get_transform(tool, instrument_link)`` after ``update_cfg`` is the
    calibrated model's prediction, in m.

    ``options`` go to :func:`ta40_pin.urdf_io.load_yourdfpy` (``load_meshes=True`` with
    ``package_dirs`` for a scene with the robot's meshes).

    Args:
        result: The fit whose errors the URDF carries.
        instrument_link: The name of the root link (the instrument frame).
        **options: Options of :func:`ta40_pin.urdf_io.load_yourdfpy`.

    Returns:
        The calibrated arm as a ``yourdfpy.URDF``.
    """
    text = calibrated_urdf(result, instrument_link)
    return load_yourdfpy(text, f"calibrated {result.error_model.robot.source}", **options)


_XML_ASCII = frozenset("\t\n\r" + "".join(map(chr, range(0x20, 0x80))))
"""The ASCII characters XML 1.0 allows: text of these alone needs no :func:`_not_xml`."""


@functools.cache
def _not_xml() -> re.Pattern[str]:
    """Characters XML 1.0 does not allow anywhere (control characters, lone surrogates);
    compiled when first needed (15 ms, issue 22: a path is mostly ASCII)."""
    return re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _comment_text(text: str) -> str:
    """``text`` made fit for an XML comment, which must not hold ``--`` (a path may):
    every ``--`` becomes ``- -``, and characters XML does not allow become ``?``."""
    if not _XML_ASCII.issuperset(text):
        text = _not_xml().sub("?", text)
    while "--" in text:
        text = text.replace("--", "- -")
    return text
