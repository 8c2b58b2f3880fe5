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

One concept per module: ``server`` (the meshcat server process, static HTML), ``arm``
(arms and ghosts), ``shapes`` (points, residuals, triads), ``label`` (the legend),
``camera`` (view and background), ``animation``, ``recorder`` (a scene kept in this process,
for a static page without a server); ``snapshot_png`` a still picture of a
static page, by headless Chromium. meshcat and Pillow are imported inside
the functions that use them: importing this package costs neither.
"""

from __future__ import annotations

from ._common import ViewerError
from .animation import animate_poses
from .arm import GHOST_RGBA, PRIMITIVE_RGBA, ArmView, show_arm, show_ghost
from .camera import set_background, set_camera
from .label import draw_label
from .recorder import SceneRecorder, recording_visualizer
from .server import MeshcatServer, chromium, inline_html, show_scene_file, snapshot_png, write_static_html
from .shapes import ResidualVectors, draw_points, draw_residuals, draw_spheres, draw_triad, residual_scale

__all__ = [
    "GHOST_RGBA",
    "PRIMITIVE_RGBA",
    "ArmView",
    "MeshcatServer",
    "ResidualVectors",
    "SceneRecorder",
    "ViewerError",
    "animate_poses",
    "chromium",
    "draw_label",
    "draw_points",
    "draw_residuals",
    "draw_spheres",
    "draw_triad",
    "inline_html",
    "recording_visualizer",
    "residual_scale",
    "set_background",
    "set_camera",
    "show_arm",
    "show_ghost",
    "show_scene_file",
    "snapshot_png",
    "write_static_html",
]
