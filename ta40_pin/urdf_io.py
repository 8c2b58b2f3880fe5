"""URDF text in and out: the one ``<origin>`` writer, and its reader.

Every URDF this project writes puts its placements through :func:`origin_attributes`:
:mod:`ta40_pin.urdf_gen` (the TA-40 from its DH table), :meth:`ta40_pin.robot.Robot.with_tool`
(a tool link) and ``identification.urdf_export`` (the calibrated URDF). Numbers are
Python's shortest round-trip ``repr``, so the same placement always gives the same bytes
and reads back as the same doubles; a value below 1e-15 in magnitude (rounding noise of a
rotation, or -0.0) is written ``0.0``, which moves nothing by more than 1e-15 m or rad.

Roll-pitch-yaw is URDF's convention, fixed axes x, y, z (R = Rz(yaw) Ry(pitch) Rx(roll)),
converted by Pinocchio's ``pin.rpy``; it appears only here, at the file boundary: in
memory a placement is a ``pin.SE3``, in metres.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

__all__ = [
    "format_number",
    "format_vector",
    "origin_attributes",
    "origin_xml",
    "placement_from_origin",
]


def format_number(x: float) -> str:
    """``repr`` of the float (shortest round trip), with |x| < 1e-15 written ``0.0``."""
    x = float(x)
    if abs(x) < 1e-15:
        x = 0.0
    return repr(x)


def format_vector(v) -> str:
    """Numbers separated by spaces, as URDF attributes hold them (``"0.1 0.0 -2.5"``)."""
    return " ".join(format_number(x) for x in v)


def origin_attributes(placement: pin.SE3) -> dict[str, str]:
    """The ``xyz`` (m) and ``rpy`` (rad) attributes of a URDF ``<origin>`` for ``placement``."""
    return {
        "xyz": format_vector(placement.translation),
        "rpy": format_vector(pin.rpy.matrixToRpy(placement.rotation)),
    }


def origin_xml(placement: pin.SE3) -> str:
    """``<origin xyz="..." rpy="..."/>`` for ``placement`` (m)."""
    attributes = origin_attributes(placement)
    return f'<origin xyz="{attributes["xyz"]}" rpy="{attributes["rpy"]}"/>'


def placement_from_origin(origin: Any) -> pin.SE3:
    """The placement an ``<origin>`` element (anything with ``.get``, or None) describes.

    A missing element or attribute is the identity, as URDF says.
    """
    if origin is None:
        return pin.SE3.Identity()
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))
