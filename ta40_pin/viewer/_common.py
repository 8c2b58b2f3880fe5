"""What every drawing module of the viewer shares: meshcat's import, the error type,
colours and materials, placements (4x4, m) and points (mm -> m, converted here, once)."""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..errors import CalibrationError, InputShapeError, NonFiniteError

if TYPE_CHECKING:
    from meshcat.geometry import Material

__all__ = [
    "Color",
    "ViewerError",
    "as_homogeneous",
    "cylinder_between",
    "hex_color",
    "import_meshcat",
    "make_material",
    "node_name",
    "points_m",
    "translation_matrix",
]

Color = Sequence[float]
"""RGB or RGBA, each in 0..1."""


class ViewerError(CalibrationError):
    """The viewer cannot run: meshcat missing, or its server did not start or answer."""


def import_meshcat() -> ModuleType:
    """meshcat, imported on first use (the rest of ta40_pin works without it), without the
    DeprecationWarning its server module raises (pyzmq 17+)."""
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



def as_homogeneous(placement: pin.SE3 | ArrayLike) -> NDArray[np.float64]:
    """4x4 float matrix from a pin.SE3 or a 4x4 array (m)."""
    if isinstance(placement, pin.SE3):
        return np.array(placement.homogeneous)
    matrix = np.asarray(placement, dtype=float)
    if matrix.shape != (4, 4):
        raise InputShapeError("placement", "(4, 4)", matrix.shape)
    return matrix


def points_m(points_mm: ArrayLike, name: str) -> NDArray[np.float64]:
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


def hex_color(color: Color) -> int:
    r, g, b = (int(round(255 * float(c))) for c in color[:3])
    return (r << 16) + (g << 8) + b


def make_material(color: Color, kind: str = "phong") -> Material:
    import meshcat.geometry as mg

    opacity = float(color[3]) if len(color) > 3 else 1.0
    cls = {"phong": mg.MeshPhongMaterial, "basic": mg.MeshBasicMaterial,
           "line": mg.LineBasicMaterial}[kind]
    return cls(color=hex_color(color), opacity=opacity, transparent=opacity < 1.0)


def translation_matrix(p_m: ArrayLike) -> NDArray[np.float64]:
    matrix = np.eye(4)
    matrix[:3, 3] = p_m
    return matrix


def cylinder_between(a_m: ArrayLike, b_m: ArrayLike) -> NDArray[np.float64]:
    """Placement of meshcat's cylinder (axis y, centred) so that it joins a and b."""
    a_m, b_m = np.asarray(a_m, float), np.asarray(b_m, float)
    axis = b_m - a_m
    matrix = translation_matrix((a_m + b_m) / 2)
    matrix[:3, :3] = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), axis).matrix()
    return matrix


def node_name(name: str) -> str:
    return name.replace("/", "_") or "_"
