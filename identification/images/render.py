"""Rendered truth: a target (a ChArUco board, or an image target's reference) drawn into an
image through a camera with plumb_bob distortion.

Each image pixel (OpenCV's convention: pixel (u, v) is centred at (u, v)) is sampled
``supersample`` x ``supersample`` times; each sample's ray is undistorted
(``cv2.undistortPointsIter``, computed on a grid every ``MAP_STEP_PX`` px and interpolated
bicubically: the lens is smooth), met with the board's plane (the inverse of the board's
homography [r1 r2 t]) and read from the board's printed image by ``cv2.remap``; the board's
image is first reduced (``INTER_AREA``) to about one of its pixels per sample, so nothing
aliases. The samples are averaged (``INTER_AREA``) into the image's pixels.

Realism, all optional: a Gaussian blur (``blur_px``, its sigma), an uneven light (a linear
gradient and a vignette of relative size ``light``), Gaussian noise (``noise``, grey levels
of 255), and any board pose, such as one partly outside the view. The result is an 8-bit
grey image, the same for the same arguments and ``seed``.

The truth is ``cv2.projectPoints`` of the board's corners at the same pose: the pixels a
perfect detector gives (NaN for a corner outside the image or behind the camera).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..estimation import Registration
from ..instruments.camera import MIN_DEPTH_MM, CameraIntrinsics, in_view, project
from ..simulation import poses_on_arm
from .targets import CircleTarget, ImageTarget, Target

if TYPE_CHECKING:
    from ..kinematic_errors import ErrorModel

__all__ = ["RenderOptions", "Rendered", "poses_from_arm", "poses_on_arm", "render_target", "texture",
           "write_image_set"]

Array = NDArray[np.float64]

MAP_STEP_PX = 16
"""Spacing (px) of the grid on which the rays are undistorted exactly."""

PRINT_PX_PER_MM = 8.0
"""Resolution of the board's printed image before it is reduced to the view."""

MAX_PRINT_PX = 8000
"""The longest side of a board's printed image, px: a board larger than 1 m is printed coarser
than :data:`PRINT_PX_PER_MM` (at 8 px per mm a 35 m board asked OpenCV for 77 GB)."""


@dataclass(frozen=True)
class RenderOptions:
    """How an image is drawn (module docstring). Grey levels of 255."""

    blur_px: float = 0.0
    noise: float = 0.0
    light: float = 0.0
    black: float = 25.0
    white: float = 225.0
    background: float = 90.0
    margin_squares: float = 0.5
    """The board's white border around the chessboard, in squares."""
    supersample: int = 2
    seed: int = 0


@dataclass(frozen=True)
class Rendered:
    image: NDArray[np.uint8]
    corners_px: Array
    """(K, 2) the true pixels of the board's corners in id order, NaN where not in the image."""


def _printed(target: Target, margin_squares: float) -> tuple[NDArray[np.uint8], float, float]:
    """The target's printed image, its border in px and its px per mm: a ChArUco board at
    :data:`PRINT_PX_PER_MM` with a white border of ``margin_squares``; an image target's reference."""
    if isinstance(target, ImageTarget):
        return np.asarray(target.image()), 0.0, target.px_per_mm
    if isinstance(target, CircleTarget):  # a disc 400 px across on a square twice its size
        import cv2

        side, centre = 800, int((800 / 2 - 0.5) * 16)  # the origin at px 399.5 (pixel centres at integers)
        disc = np.full((side, side), 255, np.uint8)
        cv2.circle(disc, (centre, centre), 200 * 16, 0, -1, cv2.LINE_AA, shift=4)
        return disc, side / 2, 400.0 / target.diameter_mm
    width_mm, height_mm = target.size_mm
    side_mm = max(width_mm, height_mm) + 2 * margin_squares * target.square_mm
    px_per_mm = min(PRINT_PX_PER_MM, MAX_PRINT_PX / side_mm)
    margin_px = int(round(margin_squares * target.square_mm * px_per_mm))
    size = (int(round(width_mm * px_per_mm)) + 2 * margin_px,
            int(round(height_mm * px_per_mm)) + 2 * margin_px)
    board = np.asarray(target.board().generateImage(size, marginSize=margin_px), np.uint8)
    return board, float(margin_px), px_per_mm


def _rays(intrinsics: CameraIntrinsics, supersample: int) -> tuple[Array, Array]:
    """The rays of :func:`_grid_rays`, kept for the last two cameras (a set of images shares one)."""
    return _grid_rays(intrinsics.matrix.tobytes(), intrinsics.distortion.tobytes(), intrinsics.width,
                      intrinsics.height, supersample)


@functools.lru_cache(maxsize=2)
def _grid_rays(matrix: bytes, distortion: bytes, width: int, height: int,
               supersample: int) -> tuple[Array, Array]:
    """Undistorted normalised coordinates (x, y) of every sample (H s, W s), float32: exact on a
    grid every :data:`MAP_STEP_PX` px, between by a cubic spline along each axis (a product of
    two weight matrices; ``cv2.remap`` would round the positions to 1/32 of a grid step)."""
    import cv2
    from scipy.interpolate import CubicSpline

    intrinsics = CameraIntrinsics(np.frombuffer(matrix).reshape(3, 3), np.frombuffer(distortion), width,
                                  height)
    step = MAP_STEP_PX
    gu = np.arange(-step, intrinsics.width + 2 * step, step, dtype=np.float64)
    gv = np.arange(-step, intrinsics.height + 2 * step, step, dtype=np.float64)
    grid = np.stack(np.meshgrid(gu, gv), axis=-1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    normal = cv2.undistortPoints(grid, intrinsics.matrix, intrinsics.distortion, None, None,
                                 criteria=criteria).reshape(len(gv), len(gu), 2)
    s = supersample
    u = (np.arange(intrinsics.width * s) + 0.5) / s - 0.5
    v = (np.arange(intrinsics.height * s) + 0.5) / s - 0.5
    across = CubicSpline(gu, np.eye(len(gu)))(u).astype(np.float32)  # (W s, grid columns)
    down = CubicSpline(gv, np.eye(len(gv)))(v).astype(np.float32)  # (H s, grid rows)
    x = down @ normal[..., 0].astype(np.float32) @ across.T
    y = down @ normal[..., 1].astype(np.float32) @ across.T
    x.flags.writeable = y.flags.writeable = False
    return x, y


def _sample(printed: NDArray[np.uint8], margin_px: float, px_per_mm: float, pose: Registration, x: Array,
            y: Array, supersample: int,
            intrinsics: CameraIntrinsics) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """The printed board seen at every sample (grey 0-1) and where the board is."""
    import cv2

    homography = np.column_stack([pose.rotation[:, 0], pose.rotation[:, 1], pose.translation_mm])
    g = np.linalg.inv(homography).astype(np.float32)
    w = g[2, 0] * x + g[2, 1] * y + g[2, 2]  # 1 / depth (mm): > 0 in front of the camera
    with np.errstate(divide="ignore", invalid="ignore"):
        bx = (g[0, 0] * x + g[0, 1] * y + g[0, 2]) / w
        by = (g[1, 0] * x + g[1, 1] * y + g[1, 2]) / w
    focal = float(np.sqrt(intrinsics.matrix[0, 0] * intrinsics.matrix[1, 1]))
    depth_mm = abs(float(pose.translation_mm[2]))
    sample_mm = depth_mm / focal / supersample  # about one sample's size on the board
    scale = min(1.0, 1.0 / (sample_mm * px_per_mm))
    source = printed
    if scale < 1.0:
        size = (max(1, int(round(printed.shape[1] * scale))), max(1, int(round(printed.shape[0] * scale))))
        source = np.asarray(cv2.resize(printed, size, interpolation=cv2.INTER_AREA), np.uint8)
    sx, sy = source.shape[1] / printed.shape[1], source.shape[0] / printed.shape[0]
    map_x = ((bx * px_per_mm + margin_px) * sx - 0.5).astype(np.float32)
    map_y = ((by * px_per_mm + margin_px) * sy - 0.5).astype(np.float32)
    on_board = (w > 0) & (map_x >= -0.5) & (map_x <= source.shape[1] - 0.5) \
        & (map_y >= -0.5) & (map_y <= source.shape[0] - 0.5)
    map_x[~on_board], map_y[~on_board] = -10.0, -10.0
    grey = cv2.remap(source.astype(np.float32) / 255.0, map_x, map_y, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(grey, np.float32), on_board


def _light(width: int, height: int, light: float, rng: np.random.Generator) -> Array:
    """A gain: a linear gradient in a random direction and a vignette, each of relative size ``light``."""
    u, v = np.meshgrid(np.linspace(-1.0, 1.0, width), np.linspace(-1.0, 1.0, height))
    angle = rng.uniform(0.0, 2.0 * np.pi)
    gradient = 0.5 * (np.cos(angle) * u + np.sin(angle) * v)
    vignette = 0.5 * (u ** 2 + v ** 2)
    return np.asarray(1.0 + light * (gradient - vignette), np.float32)


def render_target(target: Target, intrinsics: CameraIntrinsics, pose: Registration,
                  options: RenderOptions = RenderOptions()) -> Rendered:
    """The target at ``pose`` (camera <- target: p_camera = R p_target + t, mm) seen by a camera
    with ``intrinsics`` (module docstring)."""
    import cv2

    s = int(options.supersample)
    x, y = _rays(intrinsics, s)
    printed, margin_px, px_per_mm = _printed(target, options.margin_squares)
    grey, on_board = _sample(printed, margin_px, px_per_mm, pose, x, y, s, intrinsics)
    fine = np.where(on_board, options.black + (options.white - options.black) * grey, options.background)
    image = cv2.resize(fine.astype(np.float32), (intrinsics.width, intrinsics.height),
                       interpolation=cv2.INTER_AREA)
    rng = np.random.default_rng(options.seed)
    if options.light:
        image = image * _light(intrinsics.width, intrinsics.height, options.light, rng)
    if options.blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), options.blur_px)
    if options.noise > 0:
        image = image + np.asarray(rng.normal(0.0, options.noise, image.shape), np.float32)
    return Rendered(np.clip(np.round(image), 0, 255).astype(np.uint8), true_corners(target, intrinsics, pose))


def true_corners(target: Target, intrinsics: CameraIntrinsics, pose: Registration) -> Array:
    """(K, 2) the board's corners projected at ``pose``, NaN where not in the image."""
    points = pose.apply(target.points_mm())
    pixels = project(points, intrinsics)[0]
    pixels[~in_view(points, pixels, intrinsics) | (points[:, 2] < MIN_DEPTH_MM)] = np.nan
    return pixels


def poses_from_arm(em: ErrorModel, x: Array, q_rad: Array, camera_in_tool: Registration,
                   target: Registration) -> list[Registration]:
    """Camera <- target at each configuration of ``q_rad`` (N, n), for a camera on the tool
    (``camera_in_tool``: camera <- tool) of the arm ``em`` with errors ``x``, looking at a target
    fixed in the cell (``target``: target <- base, the eye-in-hand registration)."""
    rotation_bt = target.rotation.T  # base <- target
    translation_bt = -rotation_bt @ target.translation_mm
    out = []
    for tool in em.placements(x, np.atleast_2d(q_rad)):
        rotation_tb = camera_in_tool.rotation @ tool[:3, :3].T  # camera <- base
        out.append(Registration(rotation_tb @ rotation_bt,
                                rotation_tb @ (translation_bt - tool[:3, 3]) + camera_in_tool.translation_mm))
    return out


def texture(width: int = 400, height: int = 300, seed: int = 0) -> NDArray[np.uint8]:
    """A textured grey image to print as an image target: blurred noise (sigma 3 px) under 40
    discs of random grey, places and radii 5-30 px; the same for the same ``seed``."""
    import cv2

    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (height, width)).astype(np.float32), (0, 0), 3)
    image = np.asarray(cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX), np.float32).astype(np.uint8)
    for _ in range(40):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.circle(image, centre, int(rng.integers(5, 30)), int(rng.integers(0, 255)), -1)
    return image


def write_image_set(out_dir: str | Path, target: Target, intrinsics: CameraIntrinsics,
                    rendered: Sequence[Rendered], poses: Sequence[Registration], q: Array,
                    force: bool = False) -> Path:
    """``out_dir`` with ``image_0001.png``, ... and ``images.csv`` (header ``image,q1,...,qn``, one
    row per image, the joints as given): a set ``detect`` reads; and ``render.json``, the truth:
    the target, the camera, each image's board pose (camera <- board) and its true corners.
    Written whole (:func:`identification.outputs.atomic_output_dir`)."""
    import json

    from ..outputs import atomic_output_dir

    with atomic_output_dir(out_dir, force) as tmp:
        truth = write_images(tmp, "images.csv", "image", rendered, poses, q)
        record = {"target": target.spec, "camera": camera_record(intrinsics), "images": truth}
        (tmp / "render.json").write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return Path(out_dir)


def camera_record(intrinsics: CameraIntrinsics) -> dict[str, object]:
    """render.json's camera: K (row by row), D, the image size."""
    return {"K": intrinsics.matrix.ravel().tolist(), "D": intrinsics.distortion.tolist(),
            "width": intrinsics.width, "height": intrinsics.height}


def write_images(directory: Path, csv_name: str, prefix: str, rendered: Sequence[Rendered],
                 poses: Sequence[Registration], q: Array) -> list[dict[str, object]]:
    """``PREFIX_0001.png``, ... and the table ``csv_name`` (header ``image,q1,...,qn``) into
    ``directory``; returns render.json's record of each image (its board pose, true corners)."""
    import cv2

    q = np.asarray(q, float).reshape(len(rendered), -1)
    lines = [",".join(["image"] + [f"q{j + 1}" for j in range(q.shape[1])])]
    truth: list[dict[str, object]] = []
    for i, (image, pose) in enumerate(zip(rendered, poses)):
        name = f"{prefix}_{i + 1:04d}.png"
        if not cv2.imwrite(str(directory / name), image.image):
            raise OSError(f"{directory / name}: the PNG could not be written")
        lines.append(",".join([name] + [repr(float(v)) for v in q[i]]))
        truth.append({"image": name, "rotation": pose.rotation.tolist(),
                      "translation_mm": pose.translation_mm.tolist(),
                      "corners_px": [None if np.isnan(p).any() else p.tolist() for p in image.corners_px]})
    (directory / csv_name).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return truth
