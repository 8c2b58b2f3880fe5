"""An arm in a meshcat scene: its visual geometry, a translucent ghost, point sets, residual
vectors, a triad, a legend and an animation through poses.

    with MeshcatServer() as server:                     # 127.0.0.1 only; stopped on exit
        vis = server.visualizer()
        arm = show_arm(vis, robot, q_rad, "arm")        # the URDF's visuals, or a stick figure
        draw_points(vis, "measured", measured_mm, (0.1, 0.65, 0.2))
        scale = draw_residuals(vis, "residuals", predicted_mm, measured_mm).scale
        write_static_html(vis, "scene.html")            # self-contained, opens from file://

Units: the scene is in metres, like Pinocchio and URDF. Points come in mm (``*_mm``
arguments) and are converted here, once; sizes are ``*_m``; placements are 4x4 homogeneous
matrices (or ``pin.SE3``) in m; joint values ``q_rad``.

An arm is drawn as a tree of scene nodes, one per joint, nested as the kinematic tree
(``arm/joint1/joint2/...``); each node carries the joint's placement in its parent joint
(Pinocchio's ``liMi``) and its link's geometry. Moving the arm sets one transform per joint,
and an animation interpolates joint by joint, so the arm never comes apart between poses.

meshcat, pinocchio.visualize and Pillow are imported inside the functions that use them:
the rest of :mod:`ta40_pin` works without them.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import select
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from .errors import CalibrationError, InputShapeError, NonFiniteError, ParameterError
from .kinematics import check_configurations
from .robot import Robot
from .urdf_gen import write_text_atomic

__all__ = [
    "GHOST_RGBA",
    "PRIMITIVE_RGBA",
    "ArmView",
    "MeshcatServer",
    "ResidualVectors",
    "ViewerError",
    "animate_poses",
    "draw_label",
    "draw_points",
    "draw_residuals",
    "draw_spheres",
    "draw_triad",
    "residual_scale",
    "set_background",
    "set_camera",
    "show_arm",
    "show_ghost",
    "write_static_html",
]

log = logging.getLogger(__name__)

GHOST_RGBA = (0.55, 0.75, 1.0, 0.3)
"""Translucent light blue: a second arm seen through."""
PRIMITIVE_RGBA = (0.8, 0.8, 0.82, 1.0)
"""Stick figure of an arm whose URDF has no visual geometry."""

Color = Sequence[float]
"""RGB or RGBA, each in 0..1."""


class ViewerError(CalibrationError):
    """The viewer cannot run: meshcat missing, or its server did not start or answer."""


def _meshcat():
    """meshcat, imported without the DeprecationWarning its server module raises (pyzmq 17+)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"meshcat(\.|$)")
        warnings.filterwarnings("ignore", message=r"zmq\.eventloop\.ioloop is deprecated")
        try:
            import meshcat
            import meshcat.animation
            import meshcat.geometry  # noqa: F401
        except ImportError as err:
            raise ViewerError(f"the viewer needs meshcat ({err}): pip install meshcat") from err
    return meshcat


# --------------------------------------------------------------------------- server


_SERVER_CODE = r"""
import os, sys, threading, time
from meshcat.servers import zmqserver

class LocalBridge(zmqserver.ZMQWebSocketBridge):
    # meshcat binds ZMQ to 127.0.0.1 but its web server to every interface: not here.
    def make_app(self):
        app = super().make_app()
        listen = app.listen
        app.listen = lambda port, **kw: listen(port, address="127.0.0.1", **kw)
        return app

def stop_with_parent(parent):
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(0)

threading.Thread(target=stop_with_parent, args=(int(sys.argv[1]),), daemon=True).start()
bridge = LocalBridge(host="127.0.0.1")
print("zmq_url=" + bridge.zmq_url, flush=True)
print("web_url=" + bridge.web_url, flush=True)
os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
bridge.run()
"""


class MeshcatServer:
    """A meshcat server in a child process, on 127.0.0.1 only (web page and ZMQ).

    A context manager: the server stops when the block ends (and, should this process
    die, on its own within a second). ``web_url`` is the page to open in a browser.
    """

    def __init__(self, timeout_s: float = 30.0):
        _meshcat()
        self._visualizers: list[Any] = []
        self.process = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_CODE, str(os.getpid())],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C goes to this process alone, which then stops the server
        )
        try:
            urls = self._read_urls(timeout_s)
        except BaseException:
            self.close()
            raise
        self.zmq_url, self.web_url = urls["zmq_url"], urls["web_url"]

    def _read_urls(self, timeout_s: float) -> dict[str, str]:
        """The ``zmq_url=`` and ``web_url=`` lines the server prints when it is up."""
        assert self.process.stdout is not None  # noqa: S101 (a pipe, set above)
        fd, text, deadline = self.process.stdout.fileno(), b"", time.monotonic() + timeout_s
        while True:
            urls = dict(line.split("=", 1) for line in text.decode("utf-8", "replace").splitlines()
                        if "=" in line)
            if "zmq_url" in urls and "web_url" in urls:
                return urls
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise ViewerError(f"the meshcat server did not start within {timeout_s:g} s")
            chunk = os.read(fd, 4096)
            if not chunk:
                self.process.wait()
                raise ViewerError(
                    f"the meshcat server exited with status {self.process.returncode} "
                    f"(run `{sys.executable} -m meshcat.servers.zmqserver` to see why)"
                )
            text += chunk

    def visualizer(self, timeout_s: float = 120.0):
        """A new ``meshcat.Visualizer`` connected to this server.

        A request that gets no answer within ``timeout_s`` raises ``zmq.Again``
        instead of blocking for ever.
        """
        import zmq

        meshcat = _meshcat()
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL: we don't
            vis = meshcat.Visualizer(zmq_url=self.zmq_url)
        socket = vis.window.zmq_socket
        socket.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
        socket.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
        socket.setsockopt(zmq.LINGER, 0)
        self._visualizers.append(vis)
        return vis

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def close(self) -> None:
        """Disconnect the visualizers and stop the server."""
        for vis in self._visualizers:
            vis.window.zmq_socket.close(linger=0)
        self._visualizers.clear()
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_static_html(vis, path: str | Path) -> Path:
    """Write meshcat's static export of the scene (``vis.static_html()``) to ``path``.

    The file is self-contained (viewer code and scene inline) and opens from ``file://``.
    Written to a temporary file beside ``path`` and renamed into place.
    """
    return write_text_atomic(path, vis.static_html())


def inline_html(html: str, height_px: int = 480):
    """A static scene (``vis.static_html()`` or a ``scene.html``'s text) shown inline in a
    notebook: an iframe whose ``srcdoc`` is the page, so nothing is served or fetched."""
    import html as html_lib

    from IPython.display import HTML

    return HTML(
        f'<iframe srcdoc="{html_lib.escape(html, quote=True)}" width="100%" '
        f'height="{int(height_px)}" style="border: 1px solid #ccc"></iframe>'
    )


# --------------------------------------------------------------------------- helpers


def _homogeneous(placement) -> np.ndarray:
    """4x4 float matrix from a pin.SE3 or a 4x4 array (m)."""
    if isinstance(placement, pin.SE3):
        return np.array(placement.homogeneous)
    matrix = np.asarray(placement, dtype=float)
    if matrix.shape != (4, 4):
        raise InputShapeError("placement", "(4, 4)", matrix.shape)
    return matrix


def _points_m(points_mm, name: str) -> np.ndarray:
    """(N, 3) mm -> (N, 3) m, checked."""
    points = np.asarray(points_mm, dtype=float)
    if points.ndim == 1 and points.shape == (3,):
        points = points[None, :]
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputShapeError(name, "(N, 3)", points.shape)
    bad = np.argwhere(~np.isfinite(points))
    if bad.size:
        raise NonFiniteError(name, tuple(bad[0]))
    return points * 1e-3


def _hex(color: Color) -> int:
    r, g, b = (int(round(255 * float(c))) for c in color[:3])
    return (r << 16) + (g << 8) + b


def _material(color: Color, kind: str = "phong"):
    import meshcat.geometry as mg

    opacity = float(color[3]) if len(color) > 3 else 1.0
    cls = {"phong": mg.MeshPhongMaterial, "basic": mg.MeshBasicMaterial,
           "line": mg.LineBasicMaterial}[kind]
    return cls(color=_hex(color), opacity=opacity, transparent=opacity < 1.0)


def _translation(p_m) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, 3] = p_m
    return matrix


def _cylinder_between(a_m, b_m) -> np.ndarray:
    """Placement of meshcat's cylinder (axis y, centred) so that it joins a and b."""
    a_m, b_m = np.asarray(a_m, float), np.asarray(b_m, float)
    axis = b_m - a_m
    matrix = _translation((a_m + b_m) / 2)
    matrix[:3, :3] = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), axis).matrix()
    return matrix


def _node_name(name: str) -> str:
    return name.replace("/", "_") or "_"


# --------------------------------------------------------------------------- arms


@dataclass(frozen=True, eq=False)
class ArmView:
    """An arm drawn under ``path``: one scene node per joint, nested as the kinematic tree.

    ``joint_paths[j]`` is the node of Pinocchio joint ``j`` (``joint_paths[0]`` is the
    arm's root, at ``placement`` in the parent node).
    """

    robot: Robot
    path: str
    joint_paths: tuple[str, ...]
    placement: np.ndarray
    """The root's placement in the parent node, 4x4, m."""
    drawing: str
    """``"visuals"`` (the URDF's visual geometry) or ``"primitives"`` (a stick figure)."""
    n_shapes: int

    def joint_transforms(self, q_rad) -> list[tuple[str, np.ndarray]]:
        """(node path, placement of the joint in its parent joint, 4x4 m) for every joint."""
        q = check_configurations(q_rad, self.robot.nq)[0][0]
        model = self.robot.model
        data = model.createData()
        pin.forwardKinematics(model, data, q)
        return [(self.joint_paths[j], np.array(data.liMi[j].homogeneous)) for j in range(1, model.njoints)]

    def display(self, vis, q_rad) -> None:
        """Put the arm at configuration ``q_rad`` (shape (nq,))."""
        for path, matrix in self.joint_transforms(q_rad):
            vis[path].set_transform(matrix)


def _joint_paths(model: pin.Model, root: str) -> tuple[str, ...]:
    paths = [root]
    for j in range(1, model.njoints):
        paths.append(f"{paths[model.parents[j]]}/{_node_name(model.names[j])}")
    return tuple(paths)


def _package_dirs(extra: Iterable[str | Path]) -> list[str]:
    """Where ``package://`` URIs are looked up: ``extra``, then example-robot-data's share dir."""
    from .robots import example_robots_dir

    dirs = [str(Path(d)) for d in extra]
    with contextlib.suppress(CalibrationError):
        dirs.append(str(example_robots_dir().parent.parent))  # .../share/example-robot-data/robots
    return dirs


def _visual_model(robot: Robot, package_dirs: list[str]):
    """The URDF's visual GeometryModel, or None if it has none or its meshes are missing."""
    if robot.urdf is None:
        return None
    try:
        geometry = pin.buildGeomFromUrdfString(
            robot.model, robot.urdf, pin.GeometryType.VISUAL, package_dirs=package_dirs
        )
    except (RuntimeError, ValueError) as err:
        log.warning("%s: visual geometry not loaded (%s); drawing a stick figure", robot.source, err)
        return None
    return geometry if geometry.ngeoms else None


def _load_visuals(vis, robot: Robot, geometry, paths: tuple[str, ...], color_rgba) -> int:
    """Each visual under its joint's node, with Pinocchio's meshcat loader."""
    from pinocchio.visualize import MeshcatVisualizer

    taken = {p.rsplit("/", 1)[-1] for p in paths}
    names: dict[str, str] = {}
    for obj in geometry.geometryObjects:
        leaf = _node_name(obj.name)
        names[obj.name] = f"{paths[obj.parentJoint]}/{leaf}_visual" if leaf in taken else \
            f"{paths[obj.parentJoint]}/{leaf}"

    class NestedMeshcatVisualizer(MeshcatVisualizer):
        """Pinocchio's loader, each geometry placed under its joint's node."""

        def getViewerNodeName(self, geometry_object, geometry_type):  # noqa: N802 (Pinocchio's name)
            return names[geometry_object.name]

    loader = NestedMeshcatVisualizer(robot.model, None, geometry)
    loader.viewer = vis
    color = None if color_rgba is None else [float(c) for c in color_rgba] + [1.0] * (4 - len(color_rgba))
    for obj in geometry.geometryObjects:
        placement = np.array(obj.placement.homogeneous)
        collada = Path(obj.meshPath).suffix.lower() == ".dae"
        if color is not None and collada and hasattr(obj.geometry, "num_tris"):
            # Pinocchio sends a Collada file without the material it is given, and the
            # viewer cannot recolour its several materials: send the triangles Pinocchio
            # loaded (already scaled) in our colour instead.
            from pinocchio.visualize.meshcat_visualizer import loadMesh

            vis[names[obj.name]].set_object(loadMesh(obj.geometry), _material(color))
        else:
            loader.loadViewerGeometryObject(obj, pin.GeometryType.VISUAL, color)
            placement[:3, :3] = placement[:3, :3] @ np.diag(obj.meshScale)
        vis[names[obj.name]].set_transform(placement)
    return geometry.ngeoms


def _stick_figure(vis, robot: Robot, paths: tuple[str, ...], color_rgba, radius_m, inflate) -> int:
    """Cylinders from each joint to its children and link frames, a drum along each joint
    axis, a plinth under the base link (the link the first joint hangs from)."""
    import meshcat.geometry as mg

    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, pin.neutral(model))
    starts = {j: np.zeros(3) for j in range(1, model.njoints)}
    ends: dict[int, list[tuple[str, np.ndarray]]] = {j: [] for j in range(model.njoints)}
    for j in range(1, model.njoints):
        ends[model.parents[j]].append((model.names[j], model.jointPlacements[j].translation))
    for frame in model.frames:
        if frame.type == pin.FrameType.BODY and frame.parentJoint > 0:
            ends[frame.parentJoint].append((frame.name, frame.placement.translation))
    base = pin.SE3.Identity()
    first = [j for j in range(1, model.njoints) if model.parents[j] == 0]
    if first:  # the base link, not the root: a calibrated URDF's root is the instrument
        joint_frame = model.getFrameId(model.names[first[0]], pin.FrameType.JOINT)
        base = model.frames[model.frames[joint_frame].parentFrame].placement
    starts[0] = base.translation
    lengths = [np.linalg.norm(t - starts[j]) for j, items in ends.items() for _, t in items]
    if radius_m is None:
        radius_m = float(np.clip(0.02 * sum(lengths), 0.005, 0.06))
    radius_m *= inflate
    material = _material(color_rgba)

    def rod(node: str, a, b, radius: float) -> None:
        vis[node].set_object(mg.Cylinder(float(np.linalg.norm(np.subtract(b, a))), radius), material)
        vis[node].set_transform(_cylinder_between(a, b))

    n = 0
    for j, items in ends.items():
        seen: list[np.ndarray] = []
        for name, t in items:
            if np.linalg.norm(t - starts[j]) < 1e-6 or any(np.allclose(t, s, atol=1e-6) for s in seen):
                continue
            seen.append(t)
            rod(f"{paths[j]}/link_to_{_node_name(name)}", starts[j], t, radius_m)
            n += 1
        if j == 0:
            down = base.rotation[:, 2] * 1.5 * radius_m
            rod(f"{paths[0]}/plinth", base.translation - down, base.translation, 2.2 * radius_m)
        else:
            motion = pin.getJointJacobian(model, data, j, pin.LOCAL)[:, model.joints[j].idx_v]
            axis = motion[3:] if np.linalg.norm(motion[3:]) > 1e-9 else motion[:3]
            half = 1.4 * radius_m * axis / np.linalg.norm(axis)
            rod(f"{paths[j]}/axis", -half, half, 1.35 * radius_m)
        n += 1
    return n


def show_arm(
    vis,
    robot: Robot,
    q_rad=None,
    path: str = "arm",
    *,
    placement=None,
    color_rgba: Color | None = None,
    package_dirs: Iterable[str | Path] = (),
    primitives: bool | None = None,
    radius_m: float | None = None,
    inflate: float = 1.0,
) -> ArmView:
    """Draw ``robot`` under ``path`` at ``q_rad`` (default: neutral), its root at ``placement``.

    The URDF's visual geometry is loaded through Pinocchio's geometry model and
    ``pinocchio.visualize.MeshcatVisualizer``; ``package://`` meshes are looked up in
    ``package_dirs`` and in example-robot-data. A URDF without visuals, or whose meshes
    cannot be found, is drawn as a stick figure (``primitives=True`` forces it):
    cylinders of ``radius_m`` (default: 2% of the summed link lengths) from each joint to
    the next, a drum along each joint axis, all ``inflate`` times thicker. ``color_rgba``
    overrides every colour; an alpha below 1 makes the arm translucent.
    """
    model = robot.model
    paths = _joint_paths(model, path)
    geometry = None if primitives else _visual_model(robot, _package_dirs(package_dirs))
    vis[path].delete()
    if geometry is not None:
        n = _load_visuals(vis, robot, geometry, paths, color_rgba)
        drawing = "visuals"
    else:
        n = _stick_figure(vis, robot, paths, color_rgba or PRIMITIVE_RGBA, radius_m, inflate)
        drawing = "primitives"
    matrix = np.eye(4) if placement is None else _homogeneous(placement)
    vis[path].set_transform(matrix)
    arm = ArmView(robot, path, paths, matrix, drawing, n)
    arm.display(vis, pin.neutral(model) if q_rad is None else q_rad)
    return arm


def show_ghost(vis, robot: Robot, q_rad=None, path: str = "ghost", *, placement=None,
               color_rgba: Color = GHOST_RGBA, inflate: float = 1.3, **kwargs) -> ArmView:
    """:func:`show_arm` in one translucent colour: a second arm (say, the nominal) seen through.

    A stick figure is drawn ``inflate`` times thicker, so that it shows as a shell round an
    arm it coincides with.
    """
    return show_arm(vis, robot, q_rad, path, placement=placement, color_rgba=color_rgba,
                    inflate=inflate, **kwargs)


# --------------------------------------------------------------------------- points, vectors


def draw_points(vis, path: str, points_mm, color: Color, size_m: float = 0.01) -> int:
    """A point cloud at ``points_mm`` (N, 3), each point ``size_m`` across; returns N."""
    import meshcat.geometry as mg

    points = _points_m(points_mm, "points_mm")
    colors = np.tile(np.asarray(color[:3], dtype=np.float32), (len(points), 1))
    vis[path].set_object(mg.PointCloud(points.T.astype(np.float32), colors.T, size=size_m))
    return len(points)


def draw_spheres(vis, path: str, points_mm, radius_m: float, color: Color) -> int:
    """A sphere of ``radius_m`` at each point (N, 3) mm, nodes ``path/0``..; returns N."""
    import meshcat.geometry as mg

    points = _points_m(points_mm, "points_mm") if len(points_mm) else np.zeros((0, 3))
    vis[path].delete()
    material = _material(color)
    for i, p in enumerate(points):
        vis[f"{path}/{i}"].set_object(mg.Sphere(radius_m), material)
        vis[f"{path}/{i}"].set_transform(_translation(p))
    return len(points)


def residual_scale(residuals_mm, length_m: float) -> float:
    """A round factor (1, 2 or 5 times a power of ten) that draws the longest residual at
    most ``length_m`` long (1 for zero residuals)."""
    norms_m = np.linalg.norm(np.atleast_2d(np.asarray(residuals_mm, dtype=float)), axis=1) * 1e-3
    longest = float(norms_m.max()) if norms_m.size else 0.0
    if not np.isfinite(longest) or longest <= 0 or length_m <= 0:
        return 1.0
    raw = length_m / longest
    power = 10.0 ** np.floor(np.log10(raw))
    return float(max(m * power for m in (1, 2, 5) if m * power <= raw * (1 + 1e-12)))


@dataclass(frozen=True)
class ResidualVectors:
    """What :func:`draw_residuals` drew."""

    path: str
    n_segments: int
    scale: float
    """Drawn length / true length."""
    longest_mm: float
    """The longest residual, true length."""


def draw_residuals(vis, path: str, start_mm, end_mm, scale: float | None = None,
                   color: Color = (0.85, 0.1, 0.1), length_m: float = 0.05) -> ResidualVectors:
    """Line segments from each start point along ``end - start``, magnified ``scale`` times.

    ``scale=None`` picks :func:`residual_scale` so that the longest is at most ``length_m``.
    The scale is returned, and set as the property ``residual_scale`` of the node.
    """
    import meshcat.geometry as mg

    start, end = _points_m(start_mm, "start_mm"), _points_m(end_mm, "end_mm")
    if start.shape != end.shape:
        raise InputShapeError("end_mm", str(start.shape), end.shape)
    residual_mm = (end - start) * 1e3
    if scale is None:
        scale = residual_scale(residual_mm, length_m)
    if not scale > 0:
        raise ParameterError(f"the residual scale must be positive, got {scale}")
    tips = start + scale * (end - start)
    vertices = np.empty((2 * len(start), 3), dtype=np.float32)
    vertices[0::2], vertices[1::2] = start, tips
    vis[path].set_object(mg.LineSegments(mg.PointsGeometry(vertices.T), _material(color, "line")))
    vis[path].set_property("residual_scale", float(scale))
    longest = float(np.linalg.norm(residual_mm, axis=1).max()) if len(start) else 0.0
    return ResidualVectors(path, len(start), float(scale), longest)


def draw_triad(vis, path: str, placement=None, length_m: float = 0.2,
               radius_m: float | None = None) -> None:
    """Axes x, y, z of a frame as red, green and blue rods ``length_m`` long."""
    import meshcat.geometry as mg

    radius_m = length_m / 30 if radius_m is None else radius_m
    vis[path].delete()
    for k, (name, color) in enumerate((("x", (0.9, 0.1, 0.1)), ("y", (0.1, 0.75, 0.1)),
                                       ("z", (0.1, 0.25, 0.95)))):
        tip = np.zeros(3)
        tip[k] = length_m
        vis[f"{path}/{name}"].set_object(mg.Cylinder(length_m, radius_m), _material(color))
        vis[f"{path}/{name}"].set_transform(_cylinder_between(np.zeros(3), tip))
    vis[f"{path}/origin"].set_object(mg.Sphere(1.8 * radius_m), _material((0.95, 0.95, 0.95)))
    vis[path].set_transform(np.eye(4) if placement is None else _homogeneous(placement))


# --------------------------------------------------------------------------- legend, view


def _plane_geometry(width_m: float, height_m: float, offset_m=(0.0, 0.0)):
    import meshcat.geometry as mg

    class Plane(mg.Geometry):
        """three.js PlaneGeometry: in the xy plane, facing +z, its centre at ``offset_m``."""

        def intrinsic_transform(self):  # meshcat flattens it row by row, three.js reads columns
            return _translation([offset_m[0], offset_m[1], 0.0]).T

        def lower(self, object_data):
            return {"uuid": self.uuid, "type": "PlaneGeometry", "width": width_m,
                    "height": height_m, "widthSegments": 1, "heightSegments": 1}

    return Plane()


def _label_png(lines: Sequence[tuple[str, Color | None]], font_px: int) -> tuple[bytes, int, int]:
    from PIL import Image, ImageDraw, ImageFont

    try:
        font = ImageFont.load_default(size=font_px)
    except TypeError:  # Pillow < 10.1: one small bitmap font
        font = ImageFont.load_default()
    pad, swatch, gap = font_px // 2, font_px, font_px // 3
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    widths = [measure.textbbox((0, 0), text, font=font)[2] for text, _ in lines]
    line_h = int(font_px * 1.35)
    width = int(2 * pad + swatch + 2 * gap + max(widths, default=0))
    height = 2 * pad + line_h * len(lines)
    image = Image.new("RGBA", (width, height), (255, 255, 255, 220))
    draw = ImageDraw.Draw(image)
    for i, (text, color) in enumerate(lines):
        y = pad + i * line_h
        if color is not None:
            rgb = tuple(int(round(255 * c)) for c in color[:3])
            draw.rectangle([pad, y + line_h // 6, pad + swatch, y + line_h // 6 + swatch], fill=rgb)
        draw.text((pad + swatch + 2 * gap, y), text, fill=(20, 20, 20), font=font)
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return buffer.getvalue(), width, height


def draw_label(vis, path: str, lines: Sequence[tuple[str, Color | None]], placement=None,
               line_height_m: float = 0.04, anchor: str = "centre", font_px: int = 28) -> tuple[float, float]:
    """A flat legend: one line per ``(text, swatch colour or None)``, each ``line_height_m`` tall.

    The text is drawn with Pillow into a texture on a plane in the node's xy plane, read
    from +z with y up (turn it with ``placement``); the node's origin is the label's
    ``anchor``: ``"centre"`` or ``"top_left"``. Returns (width, height) in m.
    """
    import meshcat.geometry as mg

    if anchor not in ("centre", "top_left"):
        raise ParameterError(f"anchor must be 'centre' or 'top_left', got {anchor!r}")
    png, width_px, height_px = _label_png(lines, font_px)
    height_m = line_height_m * max(len(lines), 1) * height_px / (height_px - font_px)
    width_m = height_m * width_px / height_px
    offset = (width_m / 2, -height_m / 2) if anchor == "top_left" else (0.0, 0.0)
    texture = mg.ImageTexture(image=mg.PngImage(png))
    material = mg.MeshBasicMaterial(map=texture, transparent=True, side=2)
    vis[path].set_object(mg.Mesh(_plane_geometry(width_m, height_m, offset), material))
    vis[path].set_transform(np.eye(4) if placement is None else _homogeneous(placement))
    return width_m, height_m


def set_camera(vis, position_m, grid_height_m: float | None = None, show_axes: bool = False) -> None:
    """Put meshcat's camera at ``position_m`` (world, z up), looking at the world origin.

    meshcat's orbit controls always turn about the origin, so place the scene (its root
    node) with the point of interest there. ``grid_height_m`` moves the floor grid;
    ``show_axes`` keeps meshcat's own axes at the origin.
    """
    x, y, z = (float(v) for v in position_m)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])  # y-up camera frame
    if grid_height_m is not None:
        vis["/Grid"].set_transform(_translation([0.0, 0.0, grid_height_m]))
    vis["/Axes"].set_property("visible", bool(show_axes))


def set_background(vis, top: Color = (1.0, 1.0, 1.0), bottom: Color = (0.78, 0.8, 0.84)) -> None:
    """meshcat's background gradient, top and bottom colours."""
    vis["/Background"].set_property("top_color", [float(c) for c in top[:3]])
    vis["/Background"].set_property("bottom_color", [float(c) for c in bottom[:3]])


# --------------------------------------------------------------------------- animation


def animate_poses(
    vis,
    arms: Sequence[tuple[ArmView, Any]],
    markers_mm: Mapping[str, Any] | None = None,
    seconds_per_pose: float = 1.0,
    hold_fraction: float = 0.5,
    fps: int = 30,
    play: bool = False,
):
    """A meshcat animation through poses: arm ``k`` of ``arms`` at the rows of its (N, nq) q_rad.

    Each pose is held for ``hold_fraction`` of ``seconds_per_pose``, then every joint
    turns to the next pose. ``markers_mm`` moves nodes (path -> (N, 3) points, mm) along.
    Returns the ``meshcat.animation.Animation``, already sent (``play=False``: press
    *play* in the viewer's Animations panel).
    """
    from meshcat.animation import Animation

    if not 0 <= hold_fraction < 1:
        raise ParameterError(f"hold_fraction must be in [0, 1), got {hold_fraction}")
    if seconds_per_pose <= 0 or fps <= 0:
        raise ParameterError("seconds_per_pose and fps must be positive")
    sequences = [(arm, check_configurations(q, arm.robot.nq)[0]) for arm, q in arms]
    markers = {path: _points_m(p, f"markers_mm[{path!r}]") for path, p in (markers_mm or {}).items()}
    counts = {len(q) for _, q in sequences} | {len(p) for p in markers.values()}
    if len(counts) != 1:
        raise ParameterError(f"every sequence must have the same number of poses, got {sorted(counts)}")
    n_poses = counts.pop()
    animation = Animation(default_framerate=fps)
    per_pose = seconds_per_pose * fps
    for k in range(n_poses):
        frames = [k * per_pose] + ([k * per_pose + hold_fraction * per_pose] if hold_fraction else [])
        transforms = [t for arm, q in sequences for t in arm.joint_transforms(q[k])]
        transforms += [(path, _translation(p[k])) for path, p in markers.items()]
        for frame in frames:
            with animation.at_frame(vis, frame) as frame_vis:
                for path, matrix in transforms:
                    frame_vis[path].set_transform(matrix)
    vis.set_animation(animation, play=play, repetitions=1)
    return animation
