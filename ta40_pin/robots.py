"""Other arms to calibrate: URDFs shipped by the example-robot-data package.

Route chosen: the PyPI package ``example-robot-data`` (6.x) ships only the robot files,
under ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``; its Python loaders
live in another package that pins an older release, so they are not used. The URDFs
reference meshes as ``package://example-robot-data/...``: kinematics never open them.

Tool frames are a choice: ``ur5`` measures ``ee_link`` (the flange, on the wrist_3 axis)
and ``panda`` measures ``panda_hand`` (on the joint 7 axis). Add an offset target with
:meth:`ta40_pin.robot.Robot.with_tool`.
"""

from __future__ import annotations

import sysconfig
from pathlib import Path

from .errors import URDFError
from .robot import Robot, load_ta40

__all__ = ["EXAMPLE_ROBOTS", "example_robots_dir", "load_robot_by_name", "ROBOT_NAMES"]

EXAMPLE_ROBOTS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "ee_link"),
    "panda": ("panda_description/urdf/panda.urdf", "panda_hand"),
}
ROBOT_NAMES = ("ta40", *EXAMPLE_ROBOTS)


def example_robots_dir() -> Path:
    """Where example-robot-data installed its robot files."""
    for key in ("purelib", "platlib"):
        path = Path(sysconfig.get_paths()[key]) / "cmeel.prefix/share/example-robot-data/robots"
        if path.is_dir():
            return path
    raise URDFError("example-robot-data", "the package's robot files are not installed")


def load_robot_by_name(name: str) -> Robot:
    """``ta40`` (bundled) or one of :data:`EXAMPLE_ROBOTS`, with its default tool frame."""
    if name == "ta40":
        return load_ta40()
    if name not in EXAMPLE_ROBOTS:
        raise URDFError(name, f"unknown robot; known: {', '.join(ROBOT_NAMES)}")
    relative, tool = EXAMPLE_ROBOTS[name]
    return Robot.from_urdf(example_robots_dir() / relative, tool)
