"""The calibrated arm out to the ROS drivers: a description folder, and UR's kinematics.yaml.

``export_ros(directory, out)`` writes, from a calibration directory (``calibrate``'s):

* ``urdf/calibrated.urdf``: calibrated.urdf rooted at the robot's own base again (the
  ``instrument`` root link and its joint removed: a driver's robot_state_publisher starts at
  the base). Every other element is the robot's own file, meshes referenced as the input
  referenced them (``package://`` or paths: not copied, not rewritten).
* ``config/kinematics.yaml`` for a UR arm (the six joints of ``ur_description``, with or
  without the ``_joint`` suffix): each joint's calibrated origin as ``x, y, z`` (m) and
  ``roll, pitch, yaw`` (rad), the form ``ur_description``'s xacro reads (``<origin
  xyz="${shoulder_x} ..." rpy="${shoulder_roll} ..."/>``, each joint's origin relative to its
  parent link), and a ``hash`` naming this calibration (not the controller's factory hash:
  the driver's hash check will say it differs).
* ``README.md``: what is there, the launch snippet, and what the URDF cannot hold;
* ``export.json``: the calibration it came from, the files and the warnings (it also marks the
  folder as this command's output, which ``--force`` may replace).

What a URDF cannot hold is said, with its size: joint terms or a residual GP (model.json),
measured by :func:`identification.urdf_gap.urdf_gap` on the calibration's poses; for a UR arm,
kinematics.yaml has no entry for the tool: the tool frame's calibrated errors (the fixed joint
carrying the tool) stay in the URDF only.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ta40_pin.errors import CalibrationError

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["UR_JOINTS", "RosExport", "base_rooted_urdf", "ur_kinematics", "ur_kinematics_yaml", "export_ros"]

UR_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
"""ur_description's joints (``<name>_joint`` there), root first."""
UR_KEYS = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")
"""Their entries in kinematics.yaml."""


@dataclass(frozen=True)
class RosExport:
    """What :func:`export_ros` wrote and what it could not carry."""

    files: tuple[Path, ...]
    warnings: tuple[str, ...]


def base_rooted_urdf(calibrated_urdf: str, instrument_link: str = "instrument") -> str:
    """calibrated.urdf without its instrument root (the link and the fixed joint from it)."""
    root = ET.fromstring(calibrated_urdf)
    joints = [j for j in root.findall("joint") if _parent_link(j) == instrument_link]
    links = [link for link in root.findall("link") if link.get("name") == instrument_link]
    if len(joints) != 1 or len(links) != 1:
        raise CalibrationError(f"calibrated.urdf has no single {instrument_link!r} root link and joint "
                               "to remove")
    for element in (*joints, *links):
        root.remove(element)
    return ET.tostring(root, encoding="unicode") + "\n"


def _parent_link(joint: ET.Element) -> str | None:
    parent = joint.find("parent")
    return None if parent is None else parent.get("link")


def _ur_joint_names(joints: tuple[str, ...]) -> tuple[str, ...] | None:
    """The chain's joint names when they are ur_description's six (with or without ``_joint``)."""
    stripped = tuple(name.removesuffix("_joint") for name in joints)
    return joints if stripped == UR_JOINTS else None


def _rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    import pinocchio as pin

    roll, pitch, yaw = pin.rpy.matrixToRpy(rotation)
    return float(roll), float(pitch), float(yaw)


def ur_kinematics(urdf_text: str, joints: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Each UR joint's origin in ``urdf_text`` as kinematics.yaml holds it: {key: {x, y, z, roll,
    pitch, yaw}} in m and rad, from the joint's ``<origin>`` (relative to its parent link)."""
    from ta40_pin.urdf_io import placement_from_origin

    root = ET.fromstring(urdf_text)
    by_name = {j.get("name"): j for j in root.findall("joint")}
    out = {}
    for key, name in zip(UR_KEYS, joints):
        placement = placement_from_origin(by_name[name].find("origin"))
        roll, pitch, yaw = _rpy(placement.rotation)
        x, y, z = (float(v) for v in placement.translation)
        out[key] = {"x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw}
    return out


def ur_kinematics_yaml(kinematics: dict[str, dict[str, float]], calibration_hash: str) -> str:
    """kinematics.yaml text: ``kinematics:`` with each joint's six numbers (full precision) and
    ``hash``."""
    lines = ["# calibrated by ta40-calib: each joint's origin relative to its parent link, m and rad",
             "kinematics:"]
    for key in UR_KEYS:
        lines.append(f"  {key}:")
        lines += [f"    {name}: {value!r}" for name, value in kinematics[key].items()]
    lines.append(f'  hash: "{calibration_hash}"')
    return "\n".join(lines) + "\n"


def _readme(name: str, ur: bool, warnings: tuple[str, ...]) -> str:
    text = [f"# {name}: calibrated description (ta40-calib export-ros)", "",
            "* `urdf/calibrated.urdf`: the calibrated arm, rooted at its base; meshes are referenced",
            "  as the robot's own URDF referenced them.", ""]
    if ur:
        text += ["* `config/kinematics.yaml`: the calibrated joint origins for `ur_description`. Launch the",
                 "  driver with it:", "", "```bash",
                 "ros2 launch ur_robot_driver ur_control.launch.py ur_type:=ur5 robot_ip:=ROBOT_IP \\",
                 "    kinematics_params_file:=$(pwd)/config/kinematics.yaml", "```", "",
                 "  Its `hash` names this calibration, not the controller's factory calibration: the driver",
                 "  reports that the hashes differ.", ""]
    text += ["Any other arm: publish the URDF with robot_state_publisher:", "", "```bash",
             "ros2 run robot_state_publisher robot_state_publisher --ros-args -p robot_description:=\"$(cat "
             "urdf/calibrated.urdf)\"", "```", ""]
    if warnings:
        text += ["## What this description does not hold", ""] + [f"* {w}" for w in warnings] + [""]
    return "\n".join(text)


def _gap_warning(record: CalibrationRecord) -> str | None:
    from .urdf_gap import urdf_gap

    gap = urdf_gap(record)
    if gap is None:
        return None
    return (f"the {record.model.name} model's joint terms (model.json) cannot go into a URDF: on the "
            f"calibration's {gap.n_poses} poses the URDF alone is {gap.rms_mm:.3g} mm RMS "
            f"({gap.max_mm:.3g} mm max) from the complete model (which ta40-calib compensate uses)")


def export_ros(directory: str | Path, out: str | Path, force: bool = False,
               accept_modified: bool = False) -> RosExport:
    """Write the description folder ``out`` from the calibration in ``directory`` (module
    docstring). The folder is written whole or not at all (a temporary, then a rename).

    Args:
        directory: a calibration directory written by ``calibrate``.
        out: the folder to write; an existing one only with ``force``.
        force: replace an existing ``out``.
        accept_modified: use a directory whose files differ from report.json's hashes, with a
            warning (:mod:`identification.integrity`).

    Returns:
        The files written and the warnings (what the URDF or kinematics.yaml cannot hold).
    """
    from .integrity import file_hash
    from .outputs import atomic_output_dir
    from .record import read_calibration

    record = read_calibration(directory, accept_modified)
    base_urdf = base_rooted_urdf(record.calibrated_urdf)
    ur_joints = _ur_joint_names(record.robot.joints)
    warnings = [w for w in [_gap_warning(record)] if w]
    files = {Path("urdf") / "calibrated.urdf": base_urdf}
    if ur_joints is not None:
        warnings.append("kinematics.yaml has no entry for the tool: the tool frame's calibrated errors "
                        "are in the URDF's fixed tool joint only")
        digest = file_hash(record.calibrated_urdf).removeprefix("sha256:")[:16]
        files[Path("config") / "kinematics.yaml"] = ur_kinematics_yaml(ur_kinematics(base_urdf, ur_joints),
                                                                       f"ta40-calib_{digest}")
    name = Path(record.robot.urdf).stem if record.robot.urdf.endswith(".urdf") else "robot"
    files[Path("README.md")] = _readme(name, ur_joints is not None, tuple(warnings))
    marker = {"schema": "ta40-calib/export-ros", "version": 1, "calibration": str(Path(directory).resolve()),
              "files": [str(r) for r in files], "warnings": warnings}
    files[Path("export.json")] = json.dumps(marker, indent=1) + "\n"
    with atomic_output_dir(out, force, inputs=(directory,)) as staging:
        for relative, text in files.items():
            (staging / relative).parent.mkdir(exist_ok=True)
            (staging / relative).write_text(text, encoding="utf-8")
    return RosExport(tuple(Path(out) / r for r in files), tuple(warnings))
