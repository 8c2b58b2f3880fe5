"""meshcat's camera, floor grid, axes and background."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ._common import Color, translation_matrix

if TYPE_CHECKING:
    from meshcat import Visualizer

__all__ = ["set_background", "set_camera"]

def set_camera(vis: Visualizer, position_m: Sequence[float] | NDArray[np.float64],
               grid_height_m: float | None = None,
               show_axes: bool = False) -> None:
    """Put meshcat's camera at ``position_m`` (world, z up), looking at the world origin.

    meshcat's orbit controls always turn about the origin, so place the scene (its root
    node) with the point of interest there. ``grid_height_m`` moves the floor grid;
    ``show_axes`` keeps meshcat's own axes at the origin.
    """
    x, y, z = (float(v) for v in position_m)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])  # y-up camera frame
    if grid_height_m is not None:
        vis["/Grid"].set_transform(translation_matrix([0.0, 0.0, grid_height_m]))
    vis["/Axes"].set_property("visible", bool(show_axes))


def set_background(vis: Visualizer, top: Color = (1.0, 1.0, 1.0), bottom: Color = (0.78, 0.8, 0.84)) -> None:
    """meshcat's background gradient, top and bottom colours."""
    vis["/Background"].set_property("top_color", [float(c) for c in top[:3]])
    vis["/Background"].set_property("bottom_color", [float(c) for c in bottom[:3]])
