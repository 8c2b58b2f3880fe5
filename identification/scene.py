"""A calibration seen in 3D: the meshcat scene of a directory written by ``calibrate``.

    with MeshcatServer() as server:
        vis, scene = calibration_visualizer("out", server)     # live, at server.web_url
    write_scene_html("out")                                    # out/scene.html, self-contained

What is drawn, in the instrument's frame (the calibrated URDF's root):

* the calibrated arm (``calibrated.urdf``) at the first measured pose, and the nominal arm
  (``nominal.urdf``) as a translucent ghost, its base placed by the registration of
  ``report.json`` (so the two differ by the identified errors only);
* the measured points, the calibrated model's predictions, and residual vectors from
  each prediction to its measurement, magnified by a round factor (in the legend, in the
  node's name ``residuals_x<scale>`` and returned as ``CalibrationScene.residual_scale``);
* outliers (poses left out of the fit) as larger magenta spheres, their residuals magenta;
* the instrument frame as a triad, a legend, and an animation through the measured poses
  (both arms move, a marker follows the measured point).

The view is turned so that the robot's base is upright and the workspace is at the centre
of meshcat's orbit; the data stay in instrument coordinates under the node ``calibration``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from ta40_pin.errors import CalibrationError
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
    set_background,
    set_camera,
    show_arm,
    show_ghost,
    write_static_html,
)
from ta40_pin.viewer import residual_scale as round_residual_scale

__all__ = [
    "CalibrationFiles",
    "CalibrationScene",
    "SceneHTML",
    "build_scene",
    "calibration_visualizer",
    "read_calibration_dir",
    "write_scene_html",
]

ARM_RGBA = (0.5, 0.52, 0.56, 1.0)
MEASURED_RGB = (0.1, 0.65, 0.2)
PREDICTED_RGB = (1.0, 0.5, 0.0)
RESIDUAL_RGB = (0.85, 0.1, 0.1)
OUTLIER_RGB = (0.85, 0.0, 0.85)
MARKER_RGBA = (0.1, 0.1, 0.1, 0.35)
ROOT = "calibration"
CAMERA_DIRECTION = np.array([1.0, -0.85, 0.55])
CAMERA_FOV_RAD = np.deg2rad(75.0)  # meshcat's default camera


@dataclass(frozen=True, eq=False)
class CalibrationFiles:
    """The contents of a calibration directory, read and checked. Lengths as named."""

    directory: Path
    calibrated: Robot
    """``calibrated.urdf``: rooted at the instrument frame."""
    nominal: Robot
    """``nominal.urdf``: rooted at the robot's base."""
    report: dict
    joint_names: tuple[str, ...]
    q_rad: np.ndarray
    """(N, n) the chain's joints, in ``joint_names`` order."""
    measured_mm: np.ndarray
    calibrated_mm: np.ndarray
    outlier: np.ndarray
    """(N,) bool: left out of the fit."""
    registration: np.ndarray
    """Placement of the robot's base in the instrument frame, 4x4, m."""

    def configurations(self, robot: Robot) -> np.ndarray:
        """``q_rad`` as full configurations of ``robot`` (other joints at neutral), (N, nq)."""
        model = robot.model
        q = np.tile(pin.neutral(model), (len(self.q_rad), 1))
        for col, name in enumerate(self.joint_names):
            if not model.existJointName(name):
                raise CalibrationError(f"{robot.source} has no joint {name!r} (report.json lists it)")
            q[:, model.joints[model.getJointId(name)].idx_q] = self.q_rad[:, col]
        return q


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as err:
        raise CalibrationError(f"{path} not found: give a directory written by `ta40-calib calibrate`") \
            from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CalibrationError(f"{path}: cannot read it ({err})") from err


def _array(report: dict, path: Path, key: str, shape: tuple[int | None, ...], dtype=float) -> np.ndarray:
    try:
        value = np.asarray(report["poses"][key], dtype=dtype)
    except KeyError as err:
        raise CalibrationError(
            f"{path} has no poses.{key} (written by an older ta40-calib?): run calibrate again"
        ) from err
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: poses.{key} is not a numeric array ({err})") from err
    if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
        raise CalibrationError(f"{path}: poses.{key} has shape {value.shape}, expected {shape}")
    if value.dtype == float and not np.isfinite(value).all():
        raise CalibrationError(f"{path}: poses.{key} holds NaN or infinite values")
    return value


def read_calibration_dir(directory: str | Path) -> CalibrationFiles:
    """Read ``calibrated.urdf``, ``nominal.urdf`` and ``report.json`` from ``directory``."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CalibrationError(f"{directory} is not a directory: give one written by `ta40-calib calibrate`")
    report_path = directory / "report.json"
    if not report_path.exists() and (directory / "calibration" / "report.json").exists():
        raise CalibrationError(f"{report_path} not found; {directory / 'calibration'} has one "
                               "(`ta40-calib demo` writes its calibration there)")
    report = _read_json(report_path)
    for name in ("calibrated.urdf", "nominal.urdf"):
        if not (directory / name).is_file():
            raise CalibrationError(f"{directory / name} not found: give a directory written by "
                                   "`ta40-calib calibrate`")
    try:
        tool_frame = report["robot"]["tool_frame"]
        joint_names = tuple(report["robot"]["joints"])
        rotation = np.asarray(report["registration"]["rotation"], dtype=float)
        translation_mm = np.asarray(report["registration"]["translation_mm"], dtype=float)
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{report_path}: no usable robot and registration entries ({err})") from err
    if rotation.shape != (3, 3) or translation_mm.shape != (3,):
        raise CalibrationError(f"{report_path}: the registration must be a 3x3 rotation and 3 mm")
    n = len(joint_names)
    q_rad = _array(report, report_path, "q_rad", (None, n))
    n_poses = len(q_rad)
    measured = _array(report, report_path, "measured_mm", (n_poses, 3))
    predicted = _array(report, report_path, "calibrated_mm", (n_poses, 3))
    outlier = _array(report, report_path, "outlier", (n_poses,), dtype=bool)
    registration = np.eye(4)
    registration[:3, :3], registration[:3, 3] = rotation, translation_mm * 1e-3
    return CalibrationFiles(
        directory=directory,
        calibrated=Robot.from_urdf(directory / "calibrated.urdf", tool_frame),
        nominal=Robot.from_urdf(directory / "nominal.urdf", tool_frame),
        report=report, joint_names=joint_names, q_rad=q_rad, measured_mm=measured,
        calibrated_mm=predicted, outlier=outlier, registration=registration,
    )


@dataclass(frozen=True)
class CalibrationScene:
    """What :func:`build_scene` drew (counts, the residual scale, the meshcat paths)."""

    directory: Path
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
    paths: dict[str, str] = field(default_factory=dict)
    """Role (``calibrated``, ``nominal``, ``measured``, ...) -> meshcat path."""


def _fit_view(files: CalibrationFiles) -> tuple[np.ndarray, np.ndarray, float]:
    """Scene-root placement (instrument -> world), workspace centre and radius in base axes (m).

    World: the base's axes, origin at the centre of the box that holds the base and
    every measured point; the radius is the farthest of them from that centre.
    """
    base_from_instrument = np.linalg.inv(files.registration)
    points = files.measured_mm * 1e-3 @ base_from_instrument[:3, :3].T + base_from_instrument[:3, 3]
    points = np.vstack([points, np.zeros(3)])
    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2
    radius = max(float(np.linalg.norm(points - centre, axis=1).max()), 0.1)
    root = np.eye(4)
    root[:3, 3] = -centre
    return root @ base_from_instrument, centre, radius


def _legend_lines(n: int, k: int, scale: float, rms_mm: float, max_mm: float):
    """The legend of a scene of ``n`` poses, ``k`` of them outliers."""
    lines: list[tuple[str, tuple[float, ...] | None]] = [
        ("calibrated arm (calibrated.urdf)", ARM_RGBA),
        ("nominal arm, same base (ghost)", GHOST_RGBA),
        (f"measured points ({n})", MEASURED_RGB),
        ("calibrated model's predictions", PREDICTED_RGB),
        (f"residuals x{scale:g} (RMS {rms_mm:.3g} mm, max {max_mm:.3g} mm)", RESIDUAL_RGB),
    ]
    if k:
        lines.append((f"outliers, left out ({k})", OUTLIER_RGB))
    lines += [
        ("instrument frame: x, y, z = red, green, blue", None),
        (f"arms at pose 1 of {n}; to step through all: Open Controls > Animations > play", None),
    ]
    return lines


def build_scene(
    vis,
    calibration_dir: str | Path | CalibrationFiles,
    residual_scale: float | None = None,
    animation_poses: int | None = None,
    seconds_per_pose: float = 1.0,
) -> CalibrationScene:
    """Draw the calibration in ``calibration_dir`` into the meshcat visualizer ``vis``.

    ``residual_scale=None`` picks a round factor that draws the longest inlier residual
    at most 8% of the workspace radius. ``animation_poses`` limits the animation to the
    first poses (default: all).
    """
    files = calibration_dir if isinstance(calibration_dir, CalibrationFiles) else \
        read_calibration_dir(calibration_dir)
    n_poses = len(files.q_rad)
    root_placement, centre_m, radius_m = _fit_view(files)
    vis[ROOT].delete()
    vis[ROOT].set_transform(root_placement)
    paths = {role: f"{ROOT}/{role}" for role in
             ("calibrated", "nominal", "measured", "predicted", "outliers", "instrument", "current")}

    q_calibrated = files.configurations(files.calibrated)
    q_nominal = files.configurations(files.nominal)
    calibrated = show_arm(vis, files.calibrated, q_calibrated[0], paths["calibrated"], color_rgba=ARM_RGBA)
    nominal = show_ghost(vis, files.nominal, q_nominal[0], paths["nominal"],
                         placement=files.registration)

    point_m = radius_m / 80
    inlier, outlier = ~files.outlier, files.outlier
    n_measured = draw_points(vis, paths["measured"], files.measured_mm, MEASURED_RGB, point_m)
    n_predicted = draw_points(vis, paths["predicted"], files.calibrated_mm, PREDICTED_RGB, point_m)
    residual_mm = files.measured_mm - files.calibrated_mm
    if residual_scale is None:
        residual_scale = round_residual_scale(residual_mm[inlier] if inlier.any() else residual_mm,
                                              0.08 * radius_m)
    name = f"residuals_x{residual_scale:g}"
    paths["residuals"] = f"{ROOT}/{name}"
    inliers = draw_residuals(vis, paths["residuals"], files.calibrated_mm[inlier],
                             files.measured_mm[inlier], residual_scale, RESIDUAL_RGB)
    n_residuals = inliers.n_segments
    vis[f"{ROOT}/outlier_{name}"].delete()
    if outlier.any():
        paths["outlier_residuals"] = f"{ROOT}/outlier_{name}"
        n_residuals += draw_residuals(vis, paths["outlier_residuals"], files.calibrated_mm[outlier],
                                      files.measured_mm[outlier], residual_scale, OUTLIER_RGB).n_segments
    n_outliers = draw_spheres(vis, paths["outliers"], files.measured_mm[outlier], 2.5 * point_m, OUTLIER_RGB)
    draw_triad(vis, paths["instrument"], np.eye(4), length_m=0.15 * radius_m)

    n_animated = n_poses if animation_poses is None else max(1, min(animation_poses, n_poses))
    vis[paths["current"]].set_object(_marker_sphere(3 * point_m))
    vis[paths["current"]].set_transform(_translation_mm(files.measured_mm[0]))
    animate_poses(vis, [(calibrated, q_calibrated[:n_animated]), (nominal, q_nominal[:n_animated])],
                  {paths["current"]: files.measured_mm[:n_animated]}, seconds_per_pose=seconds_per_pose)

    distance = 1.05 * radius_m / np.tan(CAMERA_FOV_RAD / 2)
    direction = CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION)
    set_background(vis)
    set_camera(vis, distance * direction, grid_height_m=-float(centre_m[2]))  # the grid under the base
    rms = float(np.sqrt(np.mean(np.sum(residual_mm[inlier] ** 2, axis=1)))) if inlier.any() else 0.0
    lines = _legend_lines(n_poses, n_outliers, residual_scale, rms, inliers.longest_mm)
    paths["legend"] = "legend"
    placement, line_height = _legend_placement(direction, distance)
    draw_label(vis, paths["legend"], lines, placement, line_height, anchor="top_left")
    return CalibrationScene(
        directory=files.directory, n_poses=n_poses, n_measured=n_measured, n_predicted=n_predicted,
        n_residuals=n_residuals, n_outliers=n_outliers, residual_scale=float(residual_scale),
        animation_poses=n_animated, arm_drawing=calibrated.drawing, shown_pose=0, paths=paths,
    )


def _marker_sphere(radius_m: float):
    import meshcat.geometry as mg

    return mg.Mesh(mg.Sphere(radius_m), mg.MeshPhongMaterial(
        color=0x1A1A1A, opacity=MARKER_RGBA[3], transparent=True))


def _translation_mm(p_mm) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, 3] = np.asarray(p_mm, dtype=float) * 1e-3
    return matrix


def _legend_placement(direction: np.ndarray, distance_m: float) -> tuple[np.ndarray, float]:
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


def calibration_visualizer(calibration_dir: str | Path | CalibrationFiles, server: MeshcatServer,
                           **options):
    """A new meshcat visualizer on ``server`` showing the calibration: (visualizer, scene).

    ``options`` go to :func:`build_scene`.
    """
    vis = server.visualizer()
    return vis, build_scene(vis, calibration_dir, **options)


@dataclass(frozen=True)
class SceneHTML:
    path: Path
    size_bytes: int
    scene: CalibrationScene


def write_scene_html(
    calibration_dir: str | Path,
    out_path: str | Path | None = None,
    server: MeshcatServer | None = None,
    **options,
) -> SceneHTML:
    """Write the calibration's scene as self-contained HTML (default ``DIR/scene.html``).

    It is meshcat's static export (``Visualizer.static_html()``): open it from disk, no
    server needed. A temporary server on 127.0.0.1 builds it unless ``server`` is given.
    The file is written beside its target and renamed into place.
    """
    out = Path(calibration_dir) / "scene.html" if out_path is None else Path(out_path)
    files = read_calibration_dir(calibration_dir)  # bad input fails before a server starts
    if server is None:
        with MeshcatServer() as own:
            return _write_scene_html(files, out, own, options)
    return _write_scene_html(files, out, server, options)


def _write_scene_html(files: CalibrationFiles, out: Path, server: MeshcatServer, options) -> SceneHTML:
    vis, scene = calibration_visualizer(files, server, **options)
    write_static_html(vis, out)
    return SceneHTML(out, out.stat().st_size, scene)
