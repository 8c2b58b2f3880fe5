"""A circle target: one dark disc, found by a Hough circle and refined by an ellipse fit.

``cv2.HoughCircles`` (``HOUGH_GRADIENT``: it finds the ellipses of tilted discs, where
``HOUGH_GRADIENT_ALT`` finds none beyond about 30 degrees) on the image, smoothed, gives the
strongest circle, a rough centre (it may lock on the card's edge). In a window of
:data:`WINDOW_RADII` Hough radii about it, the dark regions (below the grey level halfway
between the window's 2nd and 98th percentiles) that the window holds whole are traced, and
``cv2.fitEllipse`` on the largest one's outer boundary gives the ellipse, whose centre is the
point.

**Perspective bias.** A circle's image is an ellipse whose centre is not the image of the
circle's centre. For a circle of radius r whose centre is at depth Z on the optical axis,
tilted by theta, the ellipse's centre is off the centre's image by

    delta = f r^2 sin(theta) cos(theta) / (Z^2 - r^2 sin^2(theta))   (px; f the focal length, px)

along the ellipse's minor axis, away from the nearer side. tests/test_images.py: the detected
centre of a 50 mm disc at 0.5 m, f = 1000 px, tilted 0-60 degrees, is off the true centre's
image by this delta to within 0.1 px (measured 0.05 px); delta is 0.80 px at 20 degrees, 1.25 px
at 45. It is at most about f r^2 / (2 Z^2) = a^2 / (2 f), a ~ f r / Z the ellipse's semi-major
axis in px (theta = 45 degrees): 1.25 px here, 0.08 px at 2 m. It is not corrected here (the
detector knows neither f nor the disc's pose); target.json reports each ellipse's semi-axes (px)
and the bound a^2 / (2 f), for the f of a camera_info, so a calibration can bound or model it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .detect import Detection
from .targets import CircleTarget

__all__ = ["detect_circle"]

WINDOW_RADII = 2.5
"""The window about the Hough circle in which the disc is cut out, in Hough radii."""

MIN_RADIUS_PX = 4

HOUGH_VOTES = 20
"""The Hough accumulator's threshold (votes)."""


def detect_circle(image: NDArray[np.uint8], target: CircleTarget) -> Detection:
    """The centre of ``target``'s disc in a grey ``image`` (module docstring); ``ellipse_px``:
    its semi-axes (major, minor) and orientation (deg)."""
    import cv2

    grey = image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    size = (grey.shape[1], grey.shape[0])
    none = Detection(np.zeros(0, np.intp), np.zeros((0, 2)), 0, 0, size)
    smooth = cv2.GaussianBlur(grey, (0, 0), 1.5)
    circles = cv2.HoughCircles(smooth, cv2.HOUGH_GRADIENT, dp=1, minDist=max(size), param1=100,
                               param2=HOUGH_VOTES, minRadius=MIN_RADIUS_PX, maxRadius=0)
    if circles is None or len(circles[0]) == 0:
        return none
    u, v, radius = (float(c) for c in circles[0][0])
    half = int(np.ceil(WINDOW_RADII * radius))
    left, top = max(0, int(u) - half), max(0, int(v) - half)
    window = grey[top: int(v) + half + 1, left: int(u) + half + 1]
    dark_level, light_level = np.percentile(window, [2.0, 98.0])
    dark = np.asarray(window < (dark_level + light_level) / 2, np.uint8)
    contours, hierarchy = cv2.findContours(dark, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    far = np.array(window.shape[::-1]) - 1
    whole = [c for c, h in zip(contours, hierarchy[0] if hierarchy is not None else [])
             if h[3] < 0  # an outer boundary, not a hole's
             and len(c) >= 5 and (c[:, 0] > 0).all() and (c[:, 0] < far).all()]
    if not whole:  # the disc runs out of the window or the image: its ellipse is cut
        return none
    boundary = max(whole, key=cv2.contourArea)
    (cu, cv), axes, angle = cv2.fitEllipse(boundary.astype(np.float32))
    centre = np.array([[cu + left, cv + top]])
    return Detection(np.zeros(1, np.intp), centre, 1, 0, size,
                     (max(axes) / 2, min(axes) / 2, float(angle)))
