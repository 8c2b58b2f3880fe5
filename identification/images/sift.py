"""An image target found by SIFT keypoints and a RANSAC homography (Lowe 2004; Fischler & Bolles 1981).

The reference's SIFT keypoints (computed once per process) are matched to the image's
(nearest neighbour, kept when nearer than :data:`RATIO` of the second: Lowe's ratio test); a
homography reference -> image is fitted by RANSAC (``cv2.USAC_MAGSAC``, :data:`RANSAC_PX`), and
kept when at least :data:`MIN_INLIERS` matches agree with it.

SIFT on a whole 1920 x 1200 px image took ~850 ms, nearly all of it in the keypoints (OpenCV
doubles the image first). So the keypoints are found twice: once on the image shrunk
:data:`COARSE_SCALE` times (a coarse homography, which says where the target is), then at full
resolution only in the window that homography predicts (the reference's outline, widened by
:data:`WINDOW_MARGIN_PX`); only these full-resolution matches are used below. An image where
the coarse pass finds no homography (a target too small to see shrunk) is searched whole, as
before. Measured by ``benchmarks/bench_images.py``.

A lens's distortion bends the plane's image, so one homography is off by px over a target
that fills part of the view. Each grid point is therefore mapped by a local homography: the
least-squares fit to the :data:`LOCAL_MATCHES` inlier matches nearest to it in the
reference (all within :data:`LOCAL_RADIUS_CELLS` grid cells of it; a point with fewer inliers
there, or mapped outside the image, is not seen).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from .detect import Detection
from .targets import ImageTarget

__all__ = ["detect_image_target"]

RATIO = 0.75
RANSAC_PX = 2.0
MIN_INLIERS = 15
LOCAL_MATCHES = 40
LOCAL_RADIUS_CELLS = 1.0
MIN_LOCAL = 12
COARSE_SCALE = 4
WINDOW_MARGIN_PX = 48


@functools.lru_cache(maxsize=4)
def _reference_features(target: ImageTarget) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
    """The reference's keypoints (reference px) and descriptors."""
    import cv2

    sift = cv2.SIFT_create()  # type: ignore[attr-defined]  # in cv2, not in its stubs
    keypoints, descriptors = sift.detectAndCompute(target.image(), None)
    points = np.array([k.pt for k in keypoints], np.float64).reshape(-1, 2)
    return points, np.zeros((0, 128), np.float32) if descriptors is None else descriptors


def _matches(target: ImageTarget, grey: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Matched (reference px, image px) pairs that pass the ratio test."""
    import cv2

    reference, reference_descriptors = _reference_features(target)
    keypoints, descriptors = cv2.SIFT_create().detectAndCompute(grey, None)  # type: ignore[attr-defined]
    if descriptors is None or len(keypoints) < 2 or len(reference) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(reference_descriptors, descriptors, k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
    image = np.array([k.pt for k in keypoints], np.float64)
    return (reference[[m.queryIdx for m in good]].reshape(-1, 2),
            image[[m.trainIdx for m in good]].reshape(-1, 2))


def _window(target: ImageTarget, grey: NDArray[np.uint8]) -> tuple[slice, slice] | None:
    """The rows and columns of ``grey`` where the coarse pass (module docstring) puts the target,
    or None where it finds no homography."""
    import cv2

    small = np.asarray(cv2.resize(grey, None, fx=1 / COARSE_SCALE, fy=1 / COARSE_SCALE,
                                  interpolation=cv2.INTER_AREA), np.uint8)
    reference, seen = _matches(target, small)
    if len(reference) < MIN_INLIERS:
        return None
    seen_px = (seen + 0.5) * COARSE_SCALE - 0.5  # the shrunk image's pixel centres at full resolution
    homography, mask = cv2.findHomography(reference, seen_px, cv2.USAC_MAGSAC, RANSAC_PX * COARSE_SCALE)
    if homography is None or mask.sum() < MIN_INLIERS:
        return None
    height, width = target.image().shape[:2]
    outline = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64).reshape(-1, 1, 2)
    corners = cv2.perspectiveTransform(outline, homography).reshape(-1, 2)
    low = np.clip(np.floor(corners.min(axis=0) - WINDOW_MARGIN_PX), 0, None).astype(int)
    size = [grey.shape[1], grey.shape[0]]
    high = np.minimum(np.ceil(corners.max(axis=0) + WINDOW_MARGIN_PX), size).astype(int)
    if np.any(high - low < 2 * WINDOW_MARGIN_PX):
        return None
    return slice(low[1], high[1]), slice(low[0], high[0])


def _full_resolution_matches(target: ImageTarget,
                             grey: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`_matches` at full resolution in the coarse pass's window (the whole image without one)."""
    window = _window(target, grey)
    if window is None:
        return _matches(target, grey)
    rows, columns = window
    reference, seen = _matches(target, np.ascontiguousarray(grey[rows, columns]))
    return reference, seen + np.array([columns.start, rows.start], np.float64)


def detect_image_target(image: NDArray[np.uint8], target: ImageTarget) -> Detection:
    """The grid points of ``target`` in a grey ``image`` (module docstring); ``features``: the
    RANSAC inliers."""
    import cv2

    grey = image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    size = (grey.shape[1], grey.shape[0])
    reference, seen = _full_resolution_matches(target, grey)
    none = Detection(np.zeros(0, np.intp), np.zeros((0, 2)), 0, 0, size)
    if len(reference) < MIN_INLIERS:
        return none
    homography, mask = cv2.findHomography(reference, seen, cv2.USAC_MAGSAC, RANSAC_PX)
    if homography is None or mask.sum() < MIN_INLIERS:
        return none
    inliers = mask.ravel().astype(bool)
    reference, seen = reference[inliers], seen[inliers]
    grid_px = (target.points_mm()[:, :2] * target.px_per_mm) - 0.5  # reference px
    radius_px = LOCAL_RADIUS_CELLS * target.spacing_mm * target.px_per_mm
    ids, pixels = [], []
    for k, point in enumerate(grid_px):
        distance = np.linalg.norm(reference - point, axis=1)
        near = np.argsort(distance)[:LOCAL_MATCHES]
        near = near[distance[near] <= radius_px]
        if len(near) < MIN_LOCAL:
            continue
        local, _ = cv2.findHomography(reference[near], seen[near], 0)
        if local is None:
            continue
        pixel = cv2.perspectiveTransform(point.reshape(1, 1, 2), local).ravel()
        if 0 <= pixel[0] <= size[0] - 1 and 0 <= pixel[1] <= size[1] - 1:
            ids.append(k)
            pixels.append(pixel)
    return Detection(np.asarray(ids, np.intp), np.asarray(pixels, np.float64).reshape(-1, 2),
                     int(inliers.sum()), 0, size)
