"""Target specs and their geometry: ``charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100``.

A ChArUco board of ``squares`` = C x R chessboard squares (C across, R down) of ``square_mm``,
with ArUco markers of ``marker_mm`` from OpenCV's predefined dictionary ``DICT_<dictionary>`` in
its white squares (OpenCV's layout: the top-left square is black, marker ids from 0 row by row).

The board's frame is OpenCV's: its origin at the outer top-left corner of the chessboard, x
along the columns, y down the rows, z into the board (x right, y down as the board is seen from
the front), mm. Its (C - 1) x (R - 1) inner corners are the points: corner id
k = r (C - 1) + c at ((c + 1) square_mm, (r + 1) square_mm, 0), ids in that order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

if TYPE_CHECKING:
    import cv2

__all__ = ["CharucoTarget", "parse_target_spec"]

Array = NDArray[np.float64]

KINDS = ("charuco",)
"""The target kinds read, in the order of the spec's ``KIND:`` prefix."""

CHARUCO_KEYS = ("squares", "square_mm", "marker_mm", "dictionary")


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
        if not (np.isfinite(self.square_mm) and self.square_mm > 0):
            raise ParameterError(f"charuco target: square_mm={self.square_mm:g} must be a positive length")
        if not (np.isfinite(self.marker_mm) and 0 < self.marker_mm < self.square_mm):
            raise ParameterError(f"charuco target: marker_mm={self.marker_mm:g} must be positive and smaller "
                                 f"than square_mm={self.square_mm:g}")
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
        raise ParameterError(f"{kind} target: key {missing[0]!r} is missing "
                             f"(e.g. charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100)")
    return options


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


def parse_target_spec(spec: str) -> CharucoTarget:
    """The target of ``KIND:key=value,...`` (module docstring); a bad spec is one
    :class:`ParameterError` line naming the key."""
    kind, sep, body = spec.strip().partition(":")
    parsers: dict[str, Any] = {"charuco": _charuco}
    if not sep or kind.strip().lower() not in parsers:
        raise ParameterError(f"target spec {spec!r}: must start with one of {', '.join(KINDS)} and a colon "
                             "(e.g. charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100)")
    target: CharucoTarget = parsers[kind.strip().lower()](body)
    return target
