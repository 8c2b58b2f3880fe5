"""An image target found by SIFT keypoints and a RANSAC homography (Lowe 2004; Fischler & Bolles 1981).

The reference's SIFT keypoints (computed once per process) are matched to the image's
(nearest neighbour, kept when nearer than :data:`RATIO` of the second: Lowe's ratio test); a
homography reference -> image is fitted by RANSAC (``cv2.USAC_MAGSAC``, :data:`RANSAC_PX`), and
kept when at least :data:`MIN_INLIERS` matches agree with it.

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


def detect_image_target(image: NDArray[np.uint8], target: ImageTarget) -> Detection:
    """The grid points of ``target`` in a grey ``image`` (module docstring); ``features``: the
    RANSAC inliers."""
    import cv2

    grey = image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    size = (grey.shape[1], grey.shape[0])
    reference, seen = _matches(target, grey)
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
