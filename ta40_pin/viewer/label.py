"""A flat legend: lines of text with colour swatches, drawn by Pillow into a texture."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ._common import Color, as_homogeneous, translation_matrix

if TYPE_CHECKING:
    from meshcat import Visualizer
    from meshcat.geometry import Geometry

__all__ = ["draw_label"]

def _plane_geometry(width_m: float, height_m: float, offset_m: tuple[float, float] = (0.0, 0.0)) -> Geometry:
    import meshcat.geometry as mg

    class Plane(mg.Geometry):
        """three.js PlaneGeometry: in the xy plane, facing +z, its centre at ``offset_m``."""

        # meshcat flattens it row by row, three.js reads columns
        def intrinsic_transform(self) -> NDArray[np.float64]:
            return translation_matrix([offset_m[0], offset_m[1], 0.0]).T

        def lower(self, object_data: object) -> dict[str, object]:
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


def draw_label(vis: Visualizer, path: str, lines: Sequence[tuple[str, Color | None]],
               placement: pin.SE3 | ArrayLike | None = None,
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
    vis[path].set_transform(np.eye(4) if placement is None else as_homogeneous(placement))
    return width_m, height_m
