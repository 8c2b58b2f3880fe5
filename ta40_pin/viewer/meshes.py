"""The URDF's visual geometry in the scene: read by yourdfpy, each visual placed in its
joint's frame, meshes found through their ``package://`` URIs.

A visual's placement in its joint is the placement of its link in that joint (Pinocchio's
BODY frame of the link, ``model.frames``) times the visual's ``<origin>``: the placements
Pinocchio's own geometry model gives, without building one. Boxes, cylinders and spheres
become meshcat's primitives. A Collada file drawn in its own colours is sent to the
browser as it is (three.js loads it with its materials and textures); every other mesh,
and a Collada file drawn in one colour (a ghost: the viewer cannot recolour a Collada
file's several materials), is loaded by trimesh and sent as triangles in one material.

yourdfpy, trimesh and meshcat are imported inside the functions that use them.
"""

from __future__ import annotations

import base64
import functools
import logging
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ..errors import URDFError
from ..robot import Robot
from ..urdf_io import load_yourdfpy, resolve_mesh_path
from ._common import Color, make_material

if TYPE_CHECKING:
    import meshcat.geometry as mg
    import yourdfpy
    from meshcat import Visualizer

__all__ = ["DEFAULT_RGBA", "VisualShape", "draw_visual", "visual_shapes"]

log = logging.getLogger(__name__)

DEFAULT_RGBA = (0.9, 0.9, 0.9, 1.0)
"""A visual without a ``<material>`` colour (Pinocchio's default too)."""

_Y_TO_Z = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
"""Rx(90 deg): meshcat's cylinder lies along y, URDF's along z."""


@dataclass(frozen=True)
class VisualShape:
    """One ``<visual>`` of a URDF, ready to draw. Lengths in m."""

    name: str
    """``{link}_{i}``: the link's i-th visual (Pinocchio's geometry names)."""
    parent_joint: int
    """The Pinocchio joint that carries it."""
    placement: NDArray[np.float64]
    """In the joint's frame, 4x4, m (a cylinder's axis is z, as in URDF)."""
    kind: str
    """``"box"``, ``"cylinder"``, ``"sphere"`` or ``"mesh"``."""
    size: tuple[float, ...]
    """Box: x, y, z; cylinder: radius, length; sphere: radius; mesh: its scale x, y, z."""
    rgba: tuple[float, float, float, float]
    """The URDF material's colour, or :data:`DEFAULT_RGBA`."""
    mesh_path: Path | None = None


def visual_shapes(robot: Robot, package_dirs: Iterable[str | Path] = ()) -> list[VisualShape] | None:
    """The visuals of ``robot``'s URDF, or None if it has none or a mesh file is missing
    (logged: the caller then draws a stick figure).

    ``package://`` and relative mesh names are found by
    :func:`ta40_pin.urdf_io.resolve_mesh_path` in ``package_dirs`` and beside the URDF file.
    """
    if robot.urdf is None or "<visual" not in robot.urdf:  # none: no need to import yourdfpy (1 s)
        return None
    if "<mesh" not in robot.urdf:  # boxes, cylinders and spheres: Pinocchio reads them, in 10 ms
        shapes = _primitive_shapes(robot, robot.urdf)
        if shapes is not None:
            return shapes
    try:
        urdf = load_yourdfpy(robot.urdf, robot.source, build_scene_graph=False)
    except URDFError as err:
        log.warning("%s; drawing a stick figure", err)
        return None
    dirs = [str(d) for d in package_dirs]
    source = Path(robot.source)
    urdf_dir = source.parent if source.is_file() else None
    colours = {m.name: m.color.rgba for m in urdf.robot.materials if m.name and m.color is not None}
    model = robot.model
    shapes = []
    for link in urdf.robot.links:
        if not link.visuals:
            continue
        if not model.existFrame(link.name, pin.FrameType.BODY):
            log.warning("%s: link %r is not in the model; drawing a stick figure", robot.source, link.name)
            return None
        frame = model.frames[model.getFrameId(link.name, pin.FrameType.BODY)]
        link_in_joint = np.array(frame.placement.homogeneous)
        for i, visual in enumerate(link.visuals):
            origin = np.eye(4) if visual.origin is None else np.asarray(visual.origin, dtype=float)
            shape = _shape(visual.geometry, dirs, urdf_dir)
            if shape is None:
                log.warning("%s: the visual %d of link %r has no geometry or its mesh file is not found "
                            "(package dirs: %s); drawing a stick figure", robot.source, i, link.name,
                            ", ".join(dirs) or "none")
                return None
            kind, size, mesh_path = shape
            shapes.append(VisualShape(f"{link.name}_{i}", int(frame.parentJoint), link_in_joint @ origin,
                                      kind, size, _rgba(visual.material, colours), mesh_path))
    return shapes or None


_PRIMITIVES = {"Box": "box", "Cylinder": "cylinder", "Sphere": "sphere"}
"""Pinocchio's (coal's) geometry types of URDF's primitives, by class name."""


def _primitive_shapes(robot: Robot, urdf: str) -> list[VisualShape] | None:
    """The visuals of a URDF without meshes from Pinocchio's own visual geometry model (the
    same names, joints, placements to 1e-16 and colours as through yourdfpy); None where it
    cannot build one or finds another kind of geometry (yourdfpy then reads ``urdf``, the text)."""
    try:
        geometry = pin.buildGeomFromUrdfString(robot.model, urdf, pin.GeometryType.VISUAL)
    except (RuntimeError, ValueError) as err:
        log.debug("%s: Pinocchio builds no visual geometry (%s); reading it with yourdfpy", robot.source, err)
        return None
    shapes = []
    for item in geometry.geometryObjects:
        shape, kind = item.geometry, _PRIMITIVES.get(type(item.geometry).__name__)
        if kind is None:
            return None
        size = (tuple(float(s) for s in 2 * shape.halfSide) if kind == "box"
                else (float(shape.radius), float(2 * shape.halfLength)) if kind == "cylinder"
                else (float(shape.radius),))
        red, green, blue, alpha = (float(c) for c in item.meshColor)
        shapes.append(VisualShape(item.name, int(item.parentJoint), np.array(item.placement.homogeneous),
                                  kind, size, (red, green, blue, alpha)))
    return shapes or None


def _shape(geometry: yourdfpy.Geometry | None, package_dirs: list[str],
           urdf_dir: Path | None) -> tuple[str, tuple[float, ...], Path | None] | None:
    """(kind, size, mesh path) of a yourdfpy Geometry, or None if unusable."""
    if geometry is None:
        return None
    if geometry.box is not None:
        return "box", tuple(float(s) for s in geometry.box.size), None
    if geometry.cylinder is not None:
        return "cylinder", (float(geometry.cylinder.radius), float(geometry.cylinder.length)), None
    if geometry.sphere is not None:
        return "sphere", (float(geometry.sphere.radius),), None
    if geometry.mesh is not None:
        path = resolve_mesh_path(geometry.mesh.filename, package_dirs, urdf_dir)
        if path is None:
            return None
        scale = geometry.mesh.scale
        size = (1.0, 1.0, 1.0) if scale is None else tuple(float(s) for s in np.broadcast_to(scale, 3))
        return "mesh", size, path
    return None


def _rgba(material: yourdfpy.Material | None,
          colours: dict[str, NDArray[np.float64]]) -> tuple[float, float, float, float]:
    rgba = None
    if material is not None:
        if material.color is not None:
            rgba = material.color.rgba
        elif material.name in colours:
            rgba = colours[material.name]
    if rgba is None:
        return DEFAULT_RGBA
    red, green, blue, alpha = (float(c) for c in rgba)
    return red, green, blue, alpha


def draw_visual(vis: Visualizer, node: str, shape: VisualShape, color_rgba: Color | None = None) -> None:
    """Draw ``shape`` at node ``node`` (placed in its joint's node); ``color_rgba`` replaces
    its own colour."""
    import meshcat.geometry as mg

    material = make_material(shape.rgba if color_rgba is None else color_rgba)
    placement = shape.placement
    if shape.kind == "box":
        vis[node].set_object(mg.Box(list(shape.size)), material)
    elif shape.kind == "sphere":
        vis[node].set_object(mg.Sphere(shape.size[0]), material)
    elif shape.kind == "cylinder":
        vis[node].set_object(mg.Cylinder(shape.size[1], shape.size[0]), material)
        placement = placement @ _Y_TO_Z
    elif color_rgba is None and shape.mesh_path is not None and shape.mesh_path.suffix.lower() == ".dae":
        vis[node].set_object(_collada_object(shape.mesh_path))
        placement = placement @ np.diag([*shape.size, 1.0])
    else:
        vertices, faces = _triangles(shape.mesh_path, shape.size)
        vis[node].set_object(mg.TriangularMeshGeometry(vertices, faces), material)
    vis[node].set_transform(placement)


@functools.lru_cache(maxsize=64)
def _triangles(path: Path | None, scale: tuple[float, ...]) -> tuple[NDArray[np.float64], NDArray[np.uint32]]:
    """The mesh file's triangles (scaled, m) as trimesh loads them, every part in one mesh."""
    import trimesh

    mesh = trimesh.load(str(path), force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):  # a file without triangles
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint32)
    vertices = np.array(mesh.vertices, dtype=np.float64) * np.asarray(scale, dtype=np.float64)
    faces = np.array(mesh.faces, dtype=np.uint32)
    vertices.flags.writeable = faces.flags.writeable = False  # shared by every call (cached)
    return vertices, faces


def _collada_object(path: Path) -> mg.Object:
    """A meshcat object that makes three.js load the Collada file itself (with its
    materials; images it names are sent inline as data URIs)."""
    import meshcat.geometry as mg

    class ColladaFile(mg.Object):
        def __init__(self, text: str, resources: dict[str, str]):
            mg.SceneElement.__init__(self)
            self.text, self.resources = text, resources

        def lower(self) -> dict[str, object]:
            return {
                "metadata": {"version": 4.5, "type": "Object"}, "geometries": [], "materials": [],
                "object": {"uuid": self.uuid, "type": "_meshfile_object", "format": "dae",
                           "data": self.text, "resources": self.resources,
                           "matrix": list(np.eye(4).flatten())},
            }

    return ColladaFile(path.read_text(encoding="utf-8", errors="replace"), _collada_images(path))


def _collada_images(path: Path) -> dict[str, str]:
    """The image files a Collada file names (``library_images``), as data URIs."""
    namespace = "{http://www.collada.org/2005/11/COLLADASchema}"
    try:
        library = ET.parse(path).getroot().find(f"{namespace}library_images")
    except ET.ParseError:
        return {}
    resources = {}
    for element in [] if library is None else library.iter(f"{namespace}init_from"):
        name = (element.text or "").strip()
        image = path.parent / name
        if name and image.is_file():
            kind = "jpeg" if image.suffix.lower() in (".jpg", ".jpeg") else image.suffix.lower().lstrip(".")
            resources[name] = f"data:image/{kind};base64,{base64.b64encode(image.read_bytes()).decode()}"
    return resources
