"""A calibration seen in 3D: the meshcat scene of a calibration, in memory or in a directory
written by ``calibrate``.

    with MeshcatServer() as server:
        vis, scene = calibration_visualizer("out", server)     # live, at server.web_url
    write_scene_html("out")                                    # out/scene.html, self-contained, no server
    write_scene_html(record, "scene.html")                     # a CalibrationRecord, no directory

What is drawn, in the instrument's frame (the calibrated URDF's root):

* the calibrated arm (the record's calibrated URDF) at the first measured pose, and the
  nominal arm as a translucent ghost, its base placed by the record's registration (so the
  two differ by the identified errors only);
* the measured points, the calibrated model's predictions, and residual vectors from
  each prediction to its measurement, magnified by a round factor (in the legend, in the
  node's name ``residuals_x<scale>`` and returned as ``CalibrationScene.residual_scale``);
* outliers (poses left out of the fit) as larger magenta spheres, their residuals magenta;
* the instrument frame as a triad, a legend, and an animation through the measured poses
  (both arms move, a marker follows the measured point).

Everything comes from the :class:`~identification.record.CalibrationRecord` (its per-pose
table is ``poses.csv`` on disk). Past 2,000 poses
(``MAX_SCENE_POSES``) the scene draws 2,000: every outlier and inliers evenly spaced over
the rows (:func:`scene_poses`); the residual scale and the legend's RMS use every pose.

The view is turned so that the robot's base is upright and the workspace is at the centre
of meshcat's orbit; the data stay in instrument coordinates under the node ``calibration``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import ParameterError, URDFError
from ta40_pin.robot import Robot
from ta40_pin.viewer import (
    GHOST_RGBA,
    MeshcatServer,
    animate_poses,
    draw_label,
    draw_points,
    draw_residuals,
    draw_spheres,
    draw_triad,
    recording_visualizer,
    set_background,
    set_camera,
    show_arm,
    show_ghost,
    write_static_html,
)
from ta40_pin.viewer import residual_scale as round_residual_scale

from .metrics import rms
from .record import CalibrationRecord, as_record
from .workflow import Calibration

if TYPE_CHECKING:
    import meshcat.geometry as mg
    from meshcat import Visualizer
    from typing_extensions import Unpack  # typing.Unpack from Python 3.11

__all__ = [
    "CalibrationScene",
    "SceneHTML",
    "build_scene",
    "calibration_visualizer",
    "scene_poses",
    "write_scene_html",
]

log = logging.getLogger(__name__)

ARM_RGBA = (0.5, 0.52, 0.56, 1.0)
MEASURED_RGB = (0.1, 0.65, 0.2)
PREDICTED_RGB = (1.0, 0.5, 0.0)
RESIDUAL_RGB = (0.85, 0.1, 0.1)
OUTLIER_RGB = (0.85, 0.0, 0.85)
MARKER_RGBA = (0.1, 0.1, 0.1, 0.35)
ROOT = "calibration"
CAMERA_DIRECTION = np.array([1.0, -0.85, 0.55])
CAMERA_FOV_RAD = np.deg2rad(75.0)  # meshcat's default camera
MAX_SCENE_POSES = 2000
"""A scene draws at most this many poses (every outlier among them)."""


def configurations(robot: Robot, joint_names: tuple[str, ...],
                   q_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows of the chain's joints ``q_rad`` (``joint_names`` order) as full configurations of
    ``robot``, other joints at neutral, (N, nq)."""
    model = robot.model
    q = np.tile(pin.neutral(model), (len(q_rad), 1))
    for col, name in enumerate(joint_names):
        if not model.existJointName(name):
            raise URDFError(robot.source, f"has no joint {name!r} (report.json lists it)")
        q[:, model.joints[model.getJointId(name)].idx_q] = q_rad[:, col]
    return q


@dataclass(frozen=True)
class CalibrationScene:
    """What :func:`build_scene` drew (counts, the residual scale, the meshcat paths)."""

    source: str
    """The calibration drawn: its report.json, or ``<calibration in memory>``."""
    n_poses: int
    n_measured: int
    """Points drawn for the measurements."""
    n_predicted: int
    """Points drawn for the calibrated model's predictions."""
    n_residuals: int
    """Residual segments, inliers and outliers."""
    n_outliers: int
    residual_scale: float
    """Drawn residual length / true length."""
    animation_poses: int
    arm_drawing: str
    """``visuals`` (the URDF's geometry) or ``primitives`` (a stick figure)."""
    shown_pose: int
    """0-based pose at which the arms are drawn (the animation's first frame)."""
    drawn_poses: tuple[int, ...] = ()
    """0-based poses drawn (all of them up to ``max_poses``, see :func:`scene_poses`)."""
    paths: dict[str, str] = field(default_factory=dict)
    """Role (``calibrated``, ``nominal``, ``measured``, ...) -> meshcat path."""


def _fit_view(registration: NDArray[np.float64], measured_mm: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
    """Scene-root placement (instrument -> world), workspace centre and radius in base axes (m),
    and the floor: the world height of the lowest of them.

    World: the base's axes, origin at the centre of the box that holds the base and
    every measured point; the radius is the farthest of them from that centre.
    """
    base_from_instrument = np.linalg.inv(registration)
    points = measured_mm * 1e-3 @ base_from_instrument[:3, :3].T + base_from_instrument[:3, 3]
    points = np.vstack([points, np.zeros(3)])
    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2
    radius = max(float(np.linalg.norm(points - centre, axis=1).max()), 0.1)
    root = np.eye(4)
    root[:3, 3] = -centre
    return root @ base_from_instrument, centre, radius, float(low[2] - centre[2])


def _legend_lines(n: int, drawn: int, k: int, scale: float, rms_mm: float,
                  max_mm: float) -> list[tuple[str, tuple[float, ...] | None]]:
    """The legend of a scene of ``n`` poses, ``drawn`` of them drawn, ``k`` outliers."""
    points = f"measured points ({n})" if drawn == n else \
        f"measured points ({drawn} of {n} drawn, every outlier among them)"
    lines: list[tuple[str, tuple[float, ...] | None]] = [
        ("calibrated arm (calibrated.urdf)", ARM_RGBA),
        ("nominal arm, same base (ghost)", GHOST_RGBA),
        (points, MEASURED_RGB),
        ("calibrated model's predictions", PREDICTED_RGB),
        (f"residuals x{scale:g} (RMS {rms_mm:.3g} mm, max {max_mm:.3g} mm)", RESIDUAL_RGB),
    ]
    if k:
        lines.append((f"outliers, left out ({k})", OUTLIER_RGB))
    through = "all" if drawn == n else f"the {drawn} drawn"
    lines += [
        ("instrument frame: x, y, z = red, green, blue", None),
        (f"arms at pose 1 of {n}; to step through {through}: Open Controls > Animations > play", None),
    ]
    return lines


def scene_poses(outlier: NDArray[np.bool_], max_poses: int = MAX_SCENE_POSES) -> NDArray[np.intp]:
    """The poses a scene draws (0-based, sorted): all of them if at most ``max_poses``, else
    every outlier and inliers evenly spaced over the rows, ``max_poses`` in all (every
    outlier even if they alone are more). The same choice every time."""
    outlier = np.asarray(outlier, bool)
    n = len(outlier)
    if n <= max_poses:
        return np.arange(n)
    outliers, inliers = np.flatnonzero(outlier), np.flatnonzero(~outlier)
    k = min(max(max_poses - len(outliers), 0), len(inliers))
    chosen = inliers[np.round(np.linspace(0, len(inliers) - 1, k)).astype(int)] if k else inliers[:0]
    return np.union1d(outliers, chosen)


class SceneOptions(TypedDict, total=False):
    """The options of :func:`build_scene` that the functions drawing through it pass on."""

    residual_scale: float | None
    animation_poses: int | None
    seconds_per_pose: float
    max_poses: int


def _residual_summary(residual_mm: NDArray[np.float64]) -> tuple[float, float]:
    """(RMS, longest) of the inlier residuals, mm; 0 without any."""
    distances = np.linalg.norm(residual_mm, axis=1)
    return (rms(distances), float(distances.max())) if distances.size else (0.0, 0.0)


def _camera_and_legend(vis: Visualizer, radius_m: float, floor_m: float,
                       lines: list[tuple[str, tuple[float, ...] | None]]) -> None:
    """The background, the camera framing the workspace, and the legend in its top left corner."""
    distance = 1.05 * radius_m / np.tan(CAMERA_FOV_RAD / 2)
    direction = CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION)
    set_background(vis)
    # the grid under the base and every point (an arm that reaches below its base), the camera above
    set_camera(vis, distance * direction, grid_height_m=floor_m)
    placement, line_height = _legend_placement(direction, distance)
    draw_label(vis, "legend", lines, placement, line_height, anchor="top_left")


def build_scene(
    vis: Visualizer,
    calibration: CalibrationRecord | Calibration | str | Path,
    residual_scale: float | None = None,
    animation_poses: int | None = None,
    seconds_per_pose: float = 1.0,
    max_poses: int = MAX_SCENE_POSES,
) -> CalibrationScene:
    """Draw ``calibration`` (a record, a :class:`Calibration` or a calibration directory)
    into the meshcat visualizer ``vis``.

    At most ``max_poses`` poses are drawn, every outlier among them (:func:`scene_poses`):
    200,000 points are no more readable than 2,000, and they would make a scene.html of
    hundreds of MB. ``residual_scale=None`` picks a round factor that draws the longest
    inlier residual (of every pose) at most 8% of the workspace radius. The animation
    steps through the drawn poses; ``animation_poses`` limits it to the first of them
    (default: all drawn).
    """
    record = as_record(calibration)
    poses, joints = record.poses, record.robot.joints
    registration = record.registration.homogeneous_m()
    n_poses = len(poses)
    drawn = scene_poses(poses.outlier, max_poses)
    log.info("scene: drawing %d of %d poses", len(drawn), n_poses)
    root_placement, centre_m, radius_m, floor_m = _fit_view(registration, poses.measured_mm)
    vis[ROOT].delete()
    vis[ROOT].set_transform(root_placement)
    paths = {role: f"{ROOT}/{role}" for role in
             ("calibrated", "nominal", "measured", "predicted", "outliers", "instrument", "current")}

    n_animated = len(drawn) if animation_poses is None else max(1, min(animation_poses, len(drawn)))
    animated = drawn[:n_animated]
    calibrated_robot, nominal_robot = record.calibrated_robot(), record.nominal_robot()
    q_calibrated = configurations(calibrated_robot, joints, poses.q_rad[animated])
    q_nominal = configurations(nominal_robot, joints, poses.q_rad[animated])
    calibrated = show_arm(vis, calibrated_robot, q_calibrated[0], paths["calibrated"], color_rgba=ARM_RGBA)
    nominal = show_ghost(vis, nominal_robot, q_nominal[0], paths["nominal"], placement=registration)

    point_m = radius_m / 80
    measured_mm, calibrated_mm = poses.measured_mm[drawn], poses.calibrated_mm[drawn]
    inlier, outlier = ~poses.outlier[drawn], poses.outlier[drawn]
    n_measured = draw_points(vis, paths["measured"], measured_mm, MEASURED_RGB, point_m)
    n_predicted = draw_points(vis, paths["predicted"], calibrated_mm, PREDICTED_RGB, point_m)
    residual_all_mm = poses.measured_mm - poses.calibrated_mm  # scale and legend: every pose
    inliers_all = ~poses.outlier
    if residual_scale is None:
        residual_scale = round_residual_scale(
            residual_all_mm[inliers_all] if inliers_all.any() else residual_all_mm, 0.08 * radius_m)
    name = f"residuals_x{residual_scale:g}"
    paths["residuals"] = f"{ROOT}/{name}"
    inliers = draw_residuals(vis, paths["residuals"], calibrated_mm[inlier],
                             measured_mm[inlier], residual_scale, RESIDUAL_RGB)
    n_residuals = inliers.n_segments
    vis[f"{ROOT}/outlier_{name}"].delete()
    if outlier.any():
        paths["outlier_residuals"] = f"{ROOT}/outlier_{name}"
        n_residuals += draw_residuals(vis, paths["outlier_residuals"], calibrated_mm[outlier],
                                      measured_mm[outlier], residual_scale, OUTLIER_RGB).n_segments
    n_outliers = draw_spheres(vis, paths["outliers"], measured_mm[outlier], 2.5 * point_m, OUTLIER_RGB)
    draw_triad(vis, paths["instrument"], np.eye(4), length_m=0.15 * radius_m)

    vis[paths["current"]].set_object(_marker_sphere(3 * point_m))
    vis[paths["current"]].set_transform(_translation_mm(poses.measured_mm[animated[0]]))
    animate_poses(vis, [(calibrated, q_calibrated), (nominal, q_nominal)],
                  {paths["current"]: poses.measured_mm[animated]}, seconds_per_pose=seconds_per_pose)

    paths["legend"] = "legend"
    _camera_and_legend(vis, radius_m, floor_m, _legend_lines(n_poses, len(drawn), n_outliers, residual_scale,
                                                             *_residual_summary(residual_all_mm[inliers_all])))
    return CalibrationScene(
        source=record.source, n_poses=n_poses, n_measured=n_measured, n_predicted=n_predicted,
        n_residuals=n_residuals, n_outliers=n_outliers, residual_scale=float(residual_scale),
        animation_poses=n_animated, arm_drawing=calibrated.drawing, shown_pose=int(animated[0]),
        drawn_poses=tuple(int(i) for i in drawn), paths=paths,
    )


def _marker_sphere(radius_m: float) -> mg.Mesh:
    import meshcat.geometry as mg

    return mg.Mesh(mg.Sphere(radius_m), mg.MeshPhongMaterial(
        color=0x1A1A1A, opacity=MARKER_RGBA[3], transparent=True))


def _translation_mm(p_mm: ArrayLike) -> NDArray[np.float64]:
    matrix = np.eye(4)
    matrix[:3, 3] = np.asarray(p_mm, dtype=float) * 1e-3
    return matrix


def _legend_placement(direction: NDArray[np.float64], distance_m: float) -> tuple[NDArray[np.float64], float]:
    """Placement (world, m) of the legend's top left corner and its line height: facing
    the camera, in the top left corner of a 4:3 view, a little in front of the orbit centre."""
    forward = -direction / np.linalg.norm(direction)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    depth = 0.8 * distance_m  # from the camera
    half_height = depth * np.tan(CAMERA_FOV_RAD / 2)
    matrix = np.eye(4)
    matrix[:3, :3] = np.column_stack([right, up, -forward])
    matrix[:3, 3] = ((distance_m - depth) * -forward - 0.97 * half_height * (4 / 3) * right
                     + 0.95 * half_height * up)
    return matrix, 0.055 * half_height


def calibration_visualizer(calibration: CalibrationRecord | Calibration | str | Path, server: MeshcatServer,
                           **options: Unpack[SceneOptions]) -> tuple[Visualizer, CalibrationScene]:
    """A new meshcat visualizer on ``server`` showing the calibration: (visualizer, scene).

    ``options`` go to :func:`build_scene`.
    """
    vis = server.visualizer()
    return vis, build_scene(vis, calibration, **options)


@dataclass(frozen=True)
class SceneHTML:
    path: Path
    size_bytes: int
    scene: CalibrationScene


def write_scene_html(
    calibration: CalibrationRecord | Calibration | str | Path,
    out_path: str | Path | None = None,
    server: MeshcatServer | None = None,
    **options: Unpack[SceneOptions],
) -> SceneHTML:
    """Write the calibration's scene as self-contained HTML: ``out_path``, by default
    ``DIR/scene.html`` for a calibration directory (a calibration in memory needs ``out_path``).

    It is meshcat's static export (``Visualizer.static_html()``): open it from disk, no
    server needed. The scene is built in this process
    (:class:`ta40_pin.viewer.SceneRecorder`: the server's own scene tree and page) unless a
    ``server`` is given, which then holds the live scene too.
    The file is written beside its target and renamed into place.
    """
    if out_path is None:
        if not isinstance(calibration, (str, Path)):
            raise ParameterError("a calibration in memory has no directory: give out_path, the scene's file")
        out_path = Path(calibration) / "scene.html"
    record = as_record(calibration)  # bad input fails before any drawing
    vis = recording_visualizer() if server is None else server.visualizer()
    scene = build_scene(vis, record, **options)
    out = Path(out_path)
    log.info("scene: writing %s", out)
    write_static_html(vis, out)
    return SceneHTML(out, out.stat().st_size, scene)
