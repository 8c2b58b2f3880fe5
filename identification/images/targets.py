"""Target specs and their geometry: ``charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100``
and ``image:FILE.png,width_mm=W``.

A ChArUco board of ``squares`` = C x R chessboard squares (C across, R down) of ``square_mm``,
with ArUco markers of ``marker_mm`` from OpenCV's predefined dictionary ``DICT_<dictionary>`` in
its white squares (OpenCV's layout: the top-left square is black, marker ids from 0 row by row).

The board's frame is OpenCV's: its origin at the outer top-left corner of the chessboard, x
along the columns, y down the rows, z into the board (x right, y down as the board is seen from
the front), mm. Its (C - 1) x (R - 1) inner corners are the points: corner id
k = r (C - 1) + c at ((c + 1) square_mm, (r + 1) square_mm, 0), ids in that order.

An image target is any textured planar target printed from the reference image FILE (grey,
relative to the current directory), ``width_mm`` wide (its height in proportion). Its frame:
the origin at the reference's outer top-left corner, x right, y down, z into it, mm; reference
pixel (i, j) is centred at ((i + 0.5) s, (j + 0.5) s, 0), s = width_mm / width px. Its points are
a grid of :data:`IMAGE_GRID` = 5 x 4 cell centres, id k = r 5 + c at ((c + 0.5) W / 5,
(r + 0.5) H / 4, 0).

A circle target (``circle:diameter_mm=D``) is one dark disc of diameter D on a light ground;
its one point, id 0, is the disc's centre, the origin of its frame (x right, y down, z into it).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

if TYPE_CHECKING:
    import cv2

__all__ = ["CharucoTarget", "CircleTarget", "ImageTarget", "Target", "TargetFile", "parse_target_spec",
           "read_target_file"]

Array = NDArray[np.float64]

KINDS = ("charuco", "image", "circle")
"""The target kinds read, in the order of the spec's ``KIND:`` prefix."""

CHARUCO_KEYS = ("squares", "square_mm", "marker_mm", "dictionary")

IMAGE_GRID = (5, 4)
"""The image target's points: a grid of this many cell centres across and down the reference."""


@dataclass(frozen=True)
class CharucoTarget:
    """A ChArUco board (module docstring); validated at construction."""

    columns: int
    rows: int
    square_mm: float
    marker_mm: float
    dictionary: str

    def __post_init__(self) -> None:
        if self.columns < 2 or self.rows < 2 or self.columns * self.rows < 5:
            raise ParameterError(f"charuco target: squares={self.columns}x{self.rows} has no inner corner "
                                 "to find: at least 3x2 squares")
        _check_length("charuco", "square_mm", self.square_mm)
        if not (np.isfinite(self.marker_mm) and self.square_mm / 10 <= self.marker_mm < self.square_mm):
            raise ParameterError(f"charuco target: marker_mm={self.marker_mm:g} must be positive and smaller "
                                 f"than square_mm={self.square_mm:g}, and at least a tenth of it")
        import cv2

        name = f"DICT_{self.dictionary}"
        if not hasattr(cv2.aruco, name):
            known = sorted(k[5:] for k in dir(cv2.aruco) if k.startswith("DICT_") and "APRILTAG" not in k)
            raise ParameterError(f"charuco target: dictionary={self.dictionary!r} is not an OpenCV "
                                 f"dictionary; known: {', '.join(known)}")
        size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0]
        if self.n_markers > size:
            raise ParameterError(f"charuco target: squares={self.columns}x{self.rows} needs {self.n_markers} "
                                 f"markers, dictionary={self.dictionary} holds {size}")

    @property
    def spec(self) -> str:
        return (f"charuco:squares={self.columns}x{self.rows},square_mm={self.square_mm:g},"
                f"marker_mm={self.marker_mm:g},dictionary={self.dictionary}")

    kind = "charuco"

    @property
    def spacing_mm(self) -> float:
        """The distance between neighbouring points."""
        return self.square_mm

    @property
    def features(self) -> str:
        """What the detector counts on the way to the points."""
        return f"markers of DICT_{self.dictionary}"

    @property
    def n_markers(self) -> int:
        """Markers on the board: one per white square."""
        return self.columns * self.rows // 2

    @property
    def size_mm(self) -> tuple[float, float]:
        """The chessboard's width and height, mm."""
        return self.columns * self.square_mm, self.rows * self.square_mm

    @property
    def ids(self) -> NDArray[np.intp]:
        return np.arange((self.columns - 1) * (self.rows - 1))

    def points_mm(self) -> Array:
        """(K, 3) the inner corners in the board's frame, in id order (module docstring)."""
        c, r = np.meshgrid(np.arange(1, self.columns), np.arange(1, self.rows))
        return np.column_stack([c.ravel() * self.square_mm, r.ravel() * self.square_mm,
                                np.zeros(c.size)])

    def board(self) -> cv2.aruco.CharucoBoard:
        """OpenCV's board, in mm."""
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, f"DICT_{self.dictionary}"))
        return cv2.aruco.CharucoBoard((self.columns, self.rows), self.square_mm, self.marker_mm, dictionary)


@dataclass(frozen=True)
class ImageTarget:
    """A textured planar target and its reference image (module docstring)."""

    reference: Path
    width_mm: float

    kind = "image"

    def __post_init__(self) -> None:
        _check_length("image", "width_mm", self.width_mm)
        if not self.reference.is_file():
            raise ParameterError(f"image target: reference image {str(self.reference)!r}: no such file")
        self.image()  # read it now: an unreadable reference is named before any work

    def image(self) -> NDArray[np.uint8]:
        """The reference image, grey (read once per process)."""
        return _reference(str(self.reference))

    @property
    def spec(self) -> str:
        return f"image:{self.reference},width_mm={self.width_mm:g}"

    @property
    def px_per_mm(self) -> float:
        return self.image().shape[1] / self.width_mm

    @property
    def size_mm(self) -> tuple[float, float]:
        return self.width_mm, self.image().shape[0] / self.px_per_mm

    @property
    def spacing_mm(self) -> float:
        return min(self.size_mm[0] / IMAGE_GRID[0], self.size_mm[1] / IMAGE_GRID[1])

    @property
    def features(self) -> str:
        return "SIFT matches (RANSAC inliers)"

    @property
    def ids(self) -> NDArray[np.intp]:
        return np.arange(IMAGE_GRID[0] * IMAGE_GRID[1])

    def points_mm(self) -> Array:
        """(K, 3) the grid's cell centres in the target's frame, in id order."""
        width_mm, height_mm = self.size_mm
        c, r = np.meshgrid(np.arange(IMAGE_GRID[0]) + 0.5, np.arange(IMAGE_GRID[1]) + 0.5)
        return np.column_stack([c.ravel() * width_mm / IMAGE_GRID[0], r.ravel() * height_mm / IMAGE_GRID[1],
                                np.zeros(c.size)])


@functools.lru_cache(maxsize=4)
def _reference(path: str) -> NDArray[np.uint8]:
    import cv2

    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ParameterError(f"image target: reference image {path!r} cannot be read as an image")
    image = np.asarray(image, np.uint8)
    image.flags.writeable = False
    return image


@dataclass(frozen=True)
class CircleTarget:
    """One dark disc (module docstring)."""

    diameter_mm: float

    kind = "circle"
    features = "circles (Hough)"

    def __post_init__(self) -> None:
        _check_length("circle", "diameter_mm", self.diameter_mm)

    @property
    def spec(self) -> str:
        return f"circle:diameter_mm={self.diameter_mm:g}"

    @property
    def spacing_mm(self) -> float:
        return self.diameter_mm

    @property
    def ids(self) -> NDArray[np.intp]:
        return np.arange(1)

    def points_mm(self) -> Array:
        return np.zeros((1, 3))


def _circle(body: str) -> CircleTarget:
    options = _options("circle", body, ("diameter_mm",))
    return CircleTarget(_number("circle", "diameter_mm", options["diameter_mm"]))


Target = CharucoTarget | ImageTarget | CircleTarget
"""A target kind the detector finds."""


def _image(body: str) -> ImageTarget:
    file, _, rest = body.partition(",")
    if not file.strip() or "=" in file:
        raise ParameterError("image target: the reference image comes first: image:FILE.png,width_mm=W")
    options = _options("image", rest, ("width_mm",))
    return ImageTarget(Path(file.strip()), _number("image", "width_mm", options["width_mm"]))


def _options(kind: str, body: str, keys: tuple[str, ...]) -> dict[str, str]:
    """``key=value`` pairs of a spec's body; an unknown, repeated or missing key is named."""
    options: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in body.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not value.strip():
            raise ParameterError(f"{kind} target: {item!r} is not key=value (keys: {', '.join(keys)})")
        if key not in keys:
            raise ParameterError(f"{kind} target: unknown key {key!r} (keys: {', '.join(keys)})")
        if key in options:
            raise ParameterError(f"{kind} target: key {key!r} is given twice")
        options[key] = value.strip()
    missing = [key for key in keys if key not in options]
    if missing:
        example = EXAMPLES.get(kind, "")
        raise ParameterError(f"{kind} target: key {missing[0]!r} is missing (e.g. {example})")
    return options


MAX_TARGET_MM = 10_000.0
"""The largest length of a target's spec (a square, an image's width, a circle's diameter): 10 m,
beyond any printed target; 1e308 reached the renderer and the pose solvers as inf."""


def _check_length(kind: str, key: str, value: float) -> None:
    if not (np.isfinite(value) and 0 < value <= MAX_TARGET_MM):
        raise ParameterError(f"{kind} target: {key}={value:g} must be a positive length of at most "
                             f"{MAX_TARGET_MM:,.0f} mm")


def _number(kind: str, key: str, value: str) -> float:
    try:
        out = float(value)
    except ValueError:
        raise ParameterError(f"{kind} target: key {key!r} must be a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ParameterError(f"{kind} target: key {key!r} must be finite, got {value!r}")
    return out


def _charuco(body: str) -> CharucoTarget:
    options = _options("charuco", body, CHARUCO_KEYS)
    columns, sep, rows = options["squares"].lower().partition("x")
    if not (sep and columns.strip().isdigit() and rows.strip().isdigit()):
        raise ParameterError(f"charuco target: key 'squares' must be COLUMNSxROWS such as 7x5, "
                             f"got {options['squares']!r}")
    return CharucoTarget(int(columns), int(rows), _number("charuco", "square_mm", options["square_mm"]),
                         _number("charuco", "marker_mm", options["marker_mm"]), options["dictionary"].upper())


EXAMPLES = {"charuco": "charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100",
            "image": "image:poster.png,width_mm=400", "circle": "circle:diameter_mm=50"}


def parse_target_spec(spec: str) -> Target:
    """The target of ``KIND:key=value,...`` (module docstring); a bad spec is one
    :class:`ParameterError` line naming the key."""
    kind, sep, body = spec.strip().partition(":")
    parsers: dict[str, Any] = {"charuco": _charuco, "image": _image, "circle": _circle}
    if not sep or kind.strip().lower() not in parsers:
        raise ParameterError(f"target spec {spec!r}: must start with one of {', '.join(KINDS)} and a colon "
                             f"(e.g. {' or '.join(EXAMPLES.values())})")
    target: Target = parsers[kind.strip().lower()](body)
    return target


@dataclass(frozen=True)
class TargetFile:
    """target.json as ``detect`` writes it: the points in the order of pixels.csv's u_k, v_k."""

    source: str
    ids: NDArray[np.intp]
    points_mm: Array
    """(K, 3) in the target's frame."""
    width: int
    height: int
    spec: str


def read_target_file(path: str | Path) -> TargetFile:
    """``detect``'s target.json (``points``: ``[{"id", "xyz_mm"}, ...]``, ``image_size``): what
    ``calibrate --target`` reads; a missing or malformed key is one error naming the file."""
    import json

    from ta40_pin.errors import CalibrationError

    from ..data import MAX_POSITION_MM

    path = Path(path)
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise CalibrationError(f"{path}: not a target.json ({err.__class__.__name__})") from None
    try:
        points = content["points"]
        ids = np.array([int(p["id"]) for p in points], np.intp)
        xyz = np.array([[float(v) for v in p["xyz_mm"]] for p in points], np.float64).reshape(len(points), 3)
        size = content["image_size"]
        width, height = int(size["width"]), int(size["height"])
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: not a target.json written by detect (points with id and xyz_mm, "
                               f"image_size with width and height): {err.__class__.__name__} {err}") from None
    if not len(ids) or not np.isfinite(xyz).all() or len(set(ids.tolist())) != len(ids):
        raise CalibrationError(f"{path}: it needs at least one point, with distinct ids and finite xyz_mm")
    beyond = np.flatnonzero(np.abs(xyz).max(axis=1) > MAX_POSITION_MM)
    if len(beyond):
        raise CalibrationError(f"{path}: point {ids[beyond[0]]}'s xyz_mm {xyz[beyond[0]].tolist()} is beyond "
                               f"{MAX_POSITION_MM:g} mm: not a target's geometry")
    return TargetFile(str(path), ids, xyz, width, height, str(content.get("target", "")))
