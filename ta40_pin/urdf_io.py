"""URDF text in and out: the one ``<origin>`` writer (and its reader), mesh file names, and
a URDF text as a ``yourdfpy.URDF``.

Every URDF this project writes puts its placements through :func:`origin_attributes`:
:mod:`ta40_pin.urdf_gen` (the TA-40 from its DH table), :meth:`ta40_pin.robot.Robot.with_tool`
(a tool link) and ``identification.urdf_export`` (the calibrated URDF). Numbers are
Python's shortest round-trip ``repr``, so the same placement always gives the same bytes
and reads back as the same doubles; a value below 1e-15 in magnitude (rounding noise of a
rotation, or -0.0) is written ``0.0``, which moves nothing by more than 1e-15 m or rad.

Roll-pitch-yaw is URDF's convention, fixed axes x, y, z (R = Rz(yaw) Ry(pitch) Rx(roll)),
converted by Pinocchio's ``pin.rpy``; it appears only here, at the file boundary: in
memory a placement is a ``pin.SE3``, in metres.

yourdfpy reads URDF into typed records (links, visuals, joints) and gives an independent
forward kinematics (:func:`load_yourdfpy`); it is imported only when that is called.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from .errors import URDFError

if TYPE_CHECKING:
    import yourdfpy

__all__ = [
    "format_number",
    "format_vector",
    "load_yourdfpy",
    "origin_attributes",
    "origin_xml",
    "placement_from_origin",
    "resolve_mesh_path",
]


def format_number(x: float) -> str:
    """``repr`` of the float (shortest round trip), with |x| < 1e-15 written ``0.0``."""
    x = float(x)
    if abs(x) < 1e-15:
        x = 0.0
    return repr(x)


def format_vector(v: Iterable[float]) -> str:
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


def resolve_mesh_path(filename: str, package_dirs: Iterable[str | Path] = (),
                      urdf_dir: str | Path | None = None) -> Path | None:
    """The file a URDF ``<mesh filename>`` names, or None if it is not found.

    ``package://PKG/rest`` is looked up as ``DIR/PKG/rest`` in each of ``package_dirs``
    (Pinocchio's and ROS's rule); ``file://`` and plain paths are taken as they are, a
    relative one from ``urdf_dir``.
    """
    if filename.startswith("package://"):
        relative = filename[len("package://"):]
        for directory in package_dirs:
            candidate = Path(directory) / relative
            if candidate.is_file():
                return candidate
        return None
    path = Path(filename[len("file://"):] if filename.startswith("file://") else filename)
    if not path.is_absolute() and urdf_dir is not None:
        path = Path(urdf_dir) / path
    return path if path.is_file() else None


_XML_DECLARATION = re.compile(r"^\s*<\?xml[^>]*\?>")


def load_yourdfpy(urdf_text: str, source: str = "<urdf text>", *,
                  package_dirs: Iterable[str | Path] = (), **options: Any) -> yourdfpy.URDF:
    """``urdf_text`` as a ``yourdfpy.URDF``.

    ``options`` go to ``yourdfpy.URDF.load``; by default the scene graph is built (for
    ``get_transform``, forward kinematics) and meshes are not loaded. With
    ``load_meshes=True``, mesh file names are found by :func:`resolve_mesh_path` in
    ``package_dirs``. The text was already decoded, so its XML declaration (which may name
    another encoding) is dropped and the text given to yourdfpy as UTF-8.
    """
    import yourdfpy

    dirs = [str(d) for d in package_dirs]

    def filename_handler(fname: str) -> str:
        found = resolve_mesh_path(fname, dirs)
        return str(found) if found is not None else fname

    options = {"build_scene_graph": True, "load_meshes": False, "filename_handler": filename_handler,
               **options}
    data = io.BytesIO(_XML_DECLARATION.sub("", urdf_text, count=1).encode("utf-8"))
    try:
        return yourdfpy.URDF.load(data, **options)
    except (ValueError, KeyError, AttributeError, SyntaxError) as err:
        raise URDFError(source, f"yourdfpy cannot read it ({err.__class__.__name__}: {err})") from err
