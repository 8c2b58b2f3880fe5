"""Points, spheres, residual vectors (magnified by a round factor) and a frame's triad."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..errors import InputShapeError, ParameterError
from ._common import Color, as_homogeneous, cylinder_between, make_material, points_m, translation_matrix

if TYPE_CHECKING:
    from meshcat import Visualizer

__all__ = ["ResidualVectors", "draw_points", "draw_residuals", "draw_spheres", "draw_triad", "residual_scale"]

def draw_points(vis: Visualizer, path: str, points_mm: ArrayLike, color: Color, size_m: float = 0.01) -> int:
    """A point cloud at ``points_mm`` (N, 3), each point ``size_m`` across; returns N."""
    import meshcat.geometry as mg

    points = points_m(points_mm, "points_mm")
    colors = np.tile(np.asarray(color[:3], dtype=np.float32), (len(points), 1))
    vis[path].set_object(mg.PointCloud(points.T.astype(np.float32), colors.T, size=size_m))
    return len(points)


def draw_spheres(vis: Visualizer, path: str, points_mm: Sequence[Sequence[float]] | NDArray[np.float64],
                 radius_m: float, color: Color) -> int:
    """A sphere of ``radius_m`` at each point (N, 3) mm, nodes ``path/0``..; returns N."""
    import meshcat.geometry as mg

    points = points_m(points_mm, "points_mm") if len(points_mm) else np.zeros((0, 3))
    vis[path].delete()
    material = make_material(color)
    for i, p in enumerate(points):
        vis[f"{path}/{i}"].set_object(mg.Sphere(radius_m), material)
        vis[f"{path}/{i}"].set_transform(translation_matrix(p))
    return len(points)


def residual_scale(residuals_mm: ArrayLike, length_m: float) -> float:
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


def draw_residuals(vis: Visualizer, path: str, start_mm: ArrayLike, end_mm: ArrayLike,
                   scale: float | None = None,
                   color: Color = (0.85, 0.1, 0.1), length_m: float = 0.05) -> ResidualVectors:
    """Line segments from each start point along ``end - start``, magnified ``scale`` times.

    ``scale=None`` picks :func:`residual_scale` so that the longest is at most ``length_m``.
    The scale is returned, and set as the property ``residual_scale`` of the node.
    """
    import meshcat.geometry as mg

    start, end = points_m(start_mm, "start_mm"), points_m(end_mm, "end_mm")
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
    vis[path].set_object(mg.LineSegments(mg.PointsGeometry(vertices.T), make_material(color, "line")))
    vis[path].set_property("residual_scale", float(scale))
    longest = float(np.linalg.norm(residual_mm, axis=1).max()) if len(start) else 0.0
    return ResidualVectors(path, len(start), float(scale), longest)


def draw_triad(vis: Visualizer, path: str, placement: pin.SE3 | ArrayLike | None = None,
               length_m: float = 0.2,
               radius_m: float | None = None) -> None:
    """Axes x, y, z of a frame as red, green and blue rods ``length_m`` long."""
    import meshcat.geometry as mg

    radius_m = length_m / 30 if radius_m is None else radius_m
    vis[path].delete()
    for k, (name, color) in enumerate((("x", (0.9, 0.1, 0.1)), ("y", (0.1, 0.75, 0.1)),
                                       ("z", (0.1, 0.25, 0.95)))):
        tip = np.zeros(3)
        tip[k] = length_m
        vis[f"{path}/{name}"].set_object(mg.Cylinder(length_m, radius_m), make_material(color))
        vis[f"{path}/{name}"].set_transform(cylinder_between(np.zeros(3), tip))
    vis[f"{path}/origin"].set_object(mg.Sphere(1.8 * radius_m), make_material((0.95, 0.95, 0.95)))
    vis[path].set_transform(np.eye(4) if placement is None else as_homogeneous(placement))
