"""Targets found in images: ``IMAGES.csv`` -> ``DIR/pixels.csv`` and ``DIR/target.json``.

``IMAGES.csv`` has the header ``image,q1,...,qn``: an image file, relative to the CSV, and the
joint values at which it was taken (copied as written: their unit is the one ``calibrate``
is told). Each image is read as 8-bit grey (never written) and the target's points are found
by its kind (:mod:`.targets`): a ChArUco board's corners by ``cv2.aruco.CharucoDetector``
(markers refined to sub-pixel, ``CORNER_REFINE_SUBPIX``; the corners interpolated from them,
then ``cv2.cornerSubPix``); an image target's grid by SIFT and RANSAC (:mod:`.sift`); a
circle's centre by Hough and an ellipse fit (:mod:`.circle`). Pixels are OpenCV's: (0, 0) is
the centre of the top-left pixel, u right, v down.

``pixels.csv`` is a camera measurement file (``q1..qn,u1,v1,...,uK,vK``): the K column pairs
are every point of the target in id order, empty where a corner is not seen; one row per
image, in order; a skipped image keeps its row, every pixel cell empty.

``target.json`` holds the board's points in the order of those columns, in the board's frame
(:mod:`.targets`), the image size, and a report per image: the points found and the RMS
reprojection (px) of the target-to-image homography fitted to them (least squares; it
includes the lens's distortion, so it is a check, not the detector's accuracy; none for a
circle, one point, whose ellipse is reported instead), and the rejected images with why.

An image where no point is found, or whose points do not fix a homography (fewer than
:data:`MIN_CORNERS`, or all on one line of the board), is skipped: a warning names the file
(logged; the command line prints it). A missing or unreadable image, or one of another size,
is one :class:`~identification.data.DataFileError` naming the CSV's line. A spec that does not
match the images (no point in any image, or markers whose ids the board does not have) is
refused, with the count of points and features (markers, matches, circles) found.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from ..data import DataFileError
from ..metrics import rms
from .targets import CharucoTarget, CircleTarget, ImageTarget, Target, parse_target_spec

__all__ = ["Detection", "DetectionResult", "ImageReport", "TargetMismatchError", "detect_charuco",
           "detect_images", "detect_target", "parse_target_spec", "read_image_table"]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

MIN_CORNERS = 4
"""A homography needs four corners, not all on one line."""

FRAMES = {"charuco": "the board's: origin at the chessboard's outer top-left corner, x along the columns, "
                     "y down the rows, z into the board; mm",
          "circle": "the disc's: origin at its centre, x right, y down, z into it; mm",
          "image": "the reference image's: origin at its outer top-left corner, x right, y down, z into "
                   "it; mm"}
"""target.json's statement of the target's frame, by kind."""

PARALLEL_FROM = 8
"""Fewer images than this are detected in this process (a pool costs more than it saves)."""


class TargetMismatchError(CalibrationError):
    """The target spec does not match the images: what was found says so."""


@dataclass(frozen=True)
class Detection:
    """One image's points: ``ids`` (m,) and ``corners_px`` (m, 2); the features found on the way
    (ChArUco: markers; an image target: RANSAC inliers) and how many are foreign (markers with
    an id the board does not have); the image's size (width, height) px."""

    ids: NDArray[np.intp]
    corners_px: Array
    features: int
    foreign: int
    size: tuple[int, int]
    ellipse_px: tuple[float, float, float] | None = None
    """A circle target's ellipse: semi-major and semi-minor axes (px), orientation (deg)."""


@dataclass(frozen=True)
class ImageReport:
    image: str
    line: int
    points_found: int
    homography_rms_px: float | None
    rejected: str | None = None
    ellipse_px: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ImageTable:
    """IMAGES.csv: image paths (absolute), their cells as written, joint cells as written, lines."""

    source: Path
    names: list[str]
    paths: list[Path]
    joints: list[list[str]]
    lines: list[int]
    header: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class DetectionResult:
    target: Target
    pixels: Array
    """(N, 2K) u1, v1, ... per image, NaN where not seen."""
    reports: list[ImageReport]
    image_size: tuple[int, int]


@functools.lru_cache(maxsize=4)
def _detector(target: CharucoTarget) -> object:
    import cv2

    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.CharucoDetector(target.board(), cv2.aruco.CharucoParameters(), parameters)


def detect_charuco(image: NDArray[np.uint8], target: CharucoTarget) -> Detection:
    """The corners of ``target`` in a grey (or BGR) ``image`` (module docstring)."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _, marker_ids = _detector(target).detectBoard(grey)  # type: ignore[attr-defined]
    markers = np.zeros(0, int) if marker_ids is None else np.asarray(marker_ids).ravel()
    found = np.zeros(0, np.intp) if ids is None else np.asarray(ids, np.intp).ravel()
    pixels = np.zeros((0, 2)) if ids is None else np.asarray(corners, np.float64).reshape(-1, 2)
    order = np.argsort(found, kind="stable")
    return Detection(found[order], pixels[order], int(markers.size),
                     int((markers >= target.n_markers).sum()), (grey.shape[1], grey.shape[0]))


def detect_target(image: NDArray[np.uint8], target: Target) -> Detection:
    """The points of any target kind in ``image``."""
    if isinstance(target, ImageTarget):
        from .sift import detect_image_target

        return detect_image_target(image, target)
    if isinstance(target, CircleTarget):
        from .circle import detect_circle

        return detect_circle(image, target)
    return detect_charuco(image, target)


def homography_check(target: Target, detection: Detection) -> tuple[float | None, str | None]:
    """(RMS reprojection px of the least-squares homography, None) or (None, why it is degenerate)."""
    import cv2

    n = len(detection.ids)
    if n == 0:
        return None, "no point of the target found"
    if len(target.ids) < MIN_CORNERS:  # a circle: one point, no homography
        return None, None
    if n < MIN_CORNERS:
        return None, f"{n} corner(s) found: a homography needs {MIN_CORNERS}"
    board = target.points_mm()[detection.ids, :2]
    spread = np.linalg.svd(board - board.mean(axis=0), compute_uv=False)
    if spread[1] < 0.5 * target.spacing_mm:
        return None, f"the {n} corners found are on one line of the board: the homography is degenerate"
    homography, _ = cv2.findHomography(board, detection.corners_px, 0)
    if homography is None or not np.isfinite(homography).all() or abs(np.linalg.det(homography)) < 1e-12:
        return None, f"the homography of the {n} corners found is degenerate"
    mapped = cv2.perspectiveTransform(board.reshape(-1, 1, 2), homography).reshape(-1, 2)
    return rms(mapped - detection.corners_px), None


def read_image_table(path: str | Path) -> ImageTable:
    """IMAGES.csv (module docstring): a bad header, cell or missing image is one
    :class:`DataFileError` naming the line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataFileError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise DataFileError(path, f"cannot be read as a CSV table ({err.__class__.__name__})") from None
    rows = [(number, line) for number, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise DataFileError(path, "the file is empty (no header, no images)")
    header = [cell.strip() for cell in rows[0][1].split(",")]
    n = len(header) - 1
    if n < 1 or header != ["image"] + [f"q{j + 1}" for j in range(n)]:
        raise DataFileError(path, f"header must be image,q1,...,qn; got {rows[0][1].strip()!r}",
                            line=rows[0][0])
    if len(rows) == 1:
        raise DataFileError(path, "the file has a header but no images")
    table = ImageTable(path, [], [], [], [], header)
    for number, line in rows[1:]:
        cells = [cell.strip() for cell in line.split(",")]
        if len(cells) != n + 1:
            raise DataFileError(path, f"expected {n + 1} cells, found {len(cells)}", line=number)
        for name, cell in zip(header[1:], cells[1:]):
            try:
                ok = math.isfinite(float(cell))
            except ValueError:
                ok = False
            if not ok:
                raise DataFileError(path, f"{cell!r} is not a finite number", line=number, column=name)
        image = path.parent / cells[0]
        if not cells[0] or not image.is_file():
            raise DataFileError(path, f"image {cells[0]!r}: no such file (relative to the CSV)", line=number,
                                column="image")
        table.names.append(cells[0])
        table.paths.append(image)
        table.joints.append(cells[1:])
        table.lines.append(number)
    return table


def _detect_file(path: str, target: Target) -> Detection | None:
    """One image's detection, or None if it cannot be read as an image."""
    import cv2

    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    return None if image is None else detect_target(np.asarray(image, np.uint8), target)


def _one_thread() -> None:
    """A worker's OpenCV runs one thread: the pool is the parallelism (no oversubscription)."""
    import cv2

    cv2.setNumThreads(1)


def _detect_all(table: ImageTable, target: Target, workers: int) -> list[Detection | None]:
    """Every image's detection, in order, in ``workers`` processes; a line per tenth done."""
    from ..workers import process_pool

    paths = [str(p) for p in table.paths]
    n = len(paths)
    log.info("detecting %s in %d images (%d workers)", target.spec, n, workers)
    if workers <= 1 or n < PARALLEL_FROM:
        out = []
        for i, p in enumerate(paths):
            out.append(_detect_file(p, target))
            log.debug("%d of %d images", i + 1, n)
        return out
    chunk = max(1, min(32, n // (4 * workers)))
    results: list[Detection | None] = []
    import multiprocessing

    # spawned, not forked: a fork of a process whose OpenCV has started its threads deadlocks in the
    # child's first OpenCV call (seen in the test suite, after the camera tests had run OpenCV)
    with process_pool(workers, _one_thread, context=multiprocessing.get_context("spawn")) as pool:
        for i, detection in enumerate(pool.map(_detect_file, paths, [target] * n, chunksize=chunk)):
            results.append(detection)
            if (i + 1) % max(1, n // 10) == 0:
                log.debug("%d of %d images", i + 1, n)
    return results


def _check_detections(table: ImageTable, target: Target,
                      detections: Sequence[Detection | None]) -> tuple[int, int]:
    """The image size; an unreadable image or one of another size is a DataFileError, a spec
    the images do not match a TargetMismatchError (module docstring)."""
    size = None
    for detection, name, line in zip(detections, table.names, table.lines):
        if detection is None:
            raise DataFileError(table.source, f"image {name!r} cannot be read as an image", line=line,
                                column="image")
        if size is not None and detection.size != size:
            width, height = detection.size
            raise DataFileError(table.source, f"image {name!r} is {width} x {height} px, the first image "
                                f"{size[0]} x {size[1]} px: one camera, one size", line=line, column="image")
        size = detection.size
    assert size is not None  # the table has an image
    found = [d for d in detections if d is not None]
    corners, features = sum(len(d.ids) for d in found), sum(d.features for d in found)
    foreign = sum(d.foreign for d in found)
    if corners == 0 or foreign:
        where = next((name for d, name in zip(found, table.names) if d.foreign), None)
        last = target.n_markers - 1 if isinstance(target, CharucoTarget) else 0
        detail = (f"; {foreign} with ids beyond this board's 0-{last} (first in {where}): "
                  "a board of other squares?" if foreign else "")
        raise TargetMismatchError(f"{table.source}: the target {target.spec} does not match the images: "
                                  f"{corners} points and {features} {target.features} "
                                  f"found in {len(found)} images{detail}; check the target spec")
    return size


def detect_images(images_csv: str | Path, spec: str | Target, out_dir: str | Path,
                  workers: int | None = None, force: bool = False) -> DetectionResult:
    """Detect ``spec``'s target in every image of ``images_csv`` and write ``out_dir``'s
    pixels.csv and target.json (module docstring). ``workers``: processes (default every core)."""
    target = parse_target_spec(spec) if isinstance(spec, str) else spec
    table = read_image_table(images_csv)
    from ..outputs import check_output_dir

    inputs = [table.source, *table.paths]
    check_output_dir(out_dir, force, inputs)  # before the work
    detections = _detect_all(table, target, workers or os.cpu_count() or 1)
    size = _check_detections(table, target, detections)
    result = _assemble(table, target, [d for d in detections if d is not None], size)
    write_detection(out_dir, table, result, force, inputs)
    return result


def _assemble(table: ImageTable, target: Target, detections: Sequence[Detection],
              size: tuple[int, int]) -> DetectionResult:
    """The pixel table and the reports; a skipped image warned with its file."""
    pixels = np.full((len(detections), 2 * len(target.ids)), np.nan)
    reports = []
    for i, (detection, name, line) in enumerate(zip(detections, table.names, table.lines)):
        rms, why = homography_check(target, detection)
        if why is not None:
            log.warning("%s (line %d of %s): skipped: %s", name, line, table.source.name, why)
        else:
            rows = pixels[i].reshape(-1, 2)
            rows[detection.ids] = detection.corners_px
        reports.append(ImageReport(name, line, len(detection.ids), rms, why, detection.ellipse_px))
    return DetectionResult(target, pixels, reports, size)


def format_pixels(table: ImageTable, pixels: Array) -> str:
    """pixels.csv's text: the joints as IMAGES.csv has them, then u, v to 1e-4 px, empty where unseen."""
    k = pixels.shape[1] // 2
    lines = [",".join(table.header[1:] + [f"{a}{j + 1}" for j in range(k) for a in "uv"])]
    for joints, row in zip(table.joints, pixels):
        lines.append(",".join(joints + ["" if np.isnan(v) else f"{v:.4f}" for v in row]))
    return "\n".join(lines) + "\n"


def target_record(result: DetectionResult) -> dict[str, object]:
    """target.json's content (module docstring)."""
    target = result.target
    return {
        "target": target.spec,
        "kind": target.kind,
        "frame": FRAMES[target.kind],
        "points": [{"id": int(i), "xyz_mm": [float(v) for v in p]}
                   for i, p in zip(target.ids, target.points_mm())],
        "image_size": {"width": result.image_size[0], "height": result.image_size[1]},
        "images": [_image_record(r) for r in result.reports],
        "rejected": [{"image": r.image, "line": r.line, "reason": r.rejected} for r in result.reports
                     if r.rejected is not None],
    }


def _image_record(report: ImageReport) -> dict[str, object]:
    out: dict[str, object] = {"image": report.image, "line": report.line, "points_found": report.points_found}
    out["homography_rms_px"] = report.homography_rms_px
    if report.ellipse_px is not None:  # a circle: its perspective bias (identification.images.circle)
        major, minor, angle = report.ellipse_px
        out["ellipse_px"] = {"semi_major": major, "semi_minor": minor, "angle_deg": angle,
                             "centre_bias_bound": "semi_major^2 / (2 f), f the focal length in px"}
    return out


def write_detection(out_dir: str | Path, table: ImageTable, result: DetectionResult, force: bool = False,
                    inputs: Sequence[str | Path] = ()) -> Path:
    """``out_dir`` with pixels.csv and target.json, written whole (:func:`atomic_output_dir`)."""
    from ..outputs import atomic_output_dir

    with atomic_output_dir(out_dir, force, inputs) as tmp:
        (tmp / "pixels.csv").write_text(format_pixels(table, result.pixels), encoding="utf-8")
        (tmp / "target.json").write_text(json.dumps(target_record(result), indent=1) + "\n", encoding="utf-8")
    return Path(out_dir)
