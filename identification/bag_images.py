"""Camera images out of a ROS bag: ``import-bag BAG --joints TOPIC --images TOPIC --out DIR``.

For the images-to-arm chain (:mod:`identification.images`, ``ta40-calib detect``): each window
where the arm stood still (:func:`identification.bags.still_windows`, the same rule as for an
instrument's points) gives one image, the one nearest the window's middle, written as
``DIR/image_NNNN.png``, and one row of ``DIR/images.csv`` (header ``image,q1,...,qn``, the
image relative to the CSV, the window's joints). ``--camera-info TOPIC``
(``sensor_msgs/CameraInfo``) also writes ``DIR/camera_info.yaml``, the ROS camera_info YAML
that ``--camera`` reads (the first message; a later one that differs is refused: the
camera's intrinsics do not change in a run). ``DIR/import.json`` says what was kept and left
out, and marks the folder as this command's output.

Encodings: ``mono8``, ``mono16``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` (written as 8- or
16-bit PNG, colour in OpenCV's BGR order); another is refused naming it. The images are
written as the bag holds them (no rectification, no scaling).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .bags import (
    DEFAULT_SETTLE_S,
    DEFAULT_STILL_RAD_S,
    BagError,
    _open,
    _read_joints,
    _stamp_s,
    _topic,
    still_windows,
)

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

__all__ = ["ImageImport", "import_bag_images", "ENCODINGS"]

IMAGE_TYPE = "sensor_msgs/Image"
INFO_TYPE = "sensor_msgs/CameraInfo"
ENCODINGS = {"mono8": (np.uint8, 1), "mono16": (np.uint16, 1), "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3),
             "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4)}
"""ROS image encodings read: numpy type and channels."""


@dataclass(frozen=True)
class ImageImport:
    """What an image import wrote and left out."""

    out: Path
    images: int
    windows: int
    """Still windows in the joint states."""
    unused: dict[str, int]
    """Images not written, by reason."""
    camera_info: bool

    def summary(self) -> list[str]:
        left = ", ".join(f"{n} {why}" for why, n in sorted(self.unused.items())) or "none"
        return [f"wrote {self.out}: {self.images} images (one per still window of {self.windows}), images.csv"
                + (", camera_info.yaml" if self.camera_info else ""), f"images left out: {left}"]


def _pixels(msg: Any, bag: Path, topic: str) -> NDArray[Any]:
    """The image of a ``sensor_msgs/Image`` as an OpenCV array (BGR for colour)."""
    import cv2

    if msg.encoding not in ENCODINGS:
        raise BagError(bag, f"{topic}: image encoding {msg.encoding!r} is not read (one of "
                            f"{', '.join(ENCODINGS)})")
    dtype, channels = ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if msg.step < msg.width * channels * itemsize or len(data) < msg.step * msg.height:
        raise BagError(bag, f"{topic}: an image's data ({len(data)} bytes) is shorter than its "
                            f"{msg.height} rows of {msg.step} bytes")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, : msg.width * channels * itemsize]
    image = rows.copy().view(dtype).reshape(msg.height, msg.width, channels)
    if itemsize > 1 and bool(msg.is_bigendian) != (np.little_endian is False):
        image = image.byteswap()
    conversions = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR}
    if msg.encoding in conversions:
        return np.asarray(cv2.cvtColor(image, conversions[msg.encoding]))
    return image[:, :, 0] if channels == 1 else image


def camera_info_yaml(msg: Any) -> str:
    """The ROS camera_info YAML of a ``sensor_msgs/CameraInfo`` (as camera_calibration writes it)."""
    def matrix(rows: int, cols: int, values: Any) -> dict[str, Any]:
        return {"rows": rows, "cols": cols, "data": [float(v) for v in values]}

    content = {"image_width": int(msg.width), "image_height": int(msg.height),
               "camera_name": str(msg.header.frame_id or "camera"),
               "camera_matrix": matrix(3, 3, msg.k), "distortion_model": str(msg.distortion_model),
               "distortion_coefficients": matrix(1, len(msg.d), msg.d),
               "rectification_matrix": matrix(3, 3, msg.r), "projection_matrix": matrix(3, 4, msg.p)}
    import yaml

    return yaml.safe_dump(content, sort_keys=False)


def _read_info(reader: Any, bag: Path, topic: str) -> str:
    """camera_info.yaml of the topic's first message; a later one that differs is refused."""
    connections, _ = _topic(reader, bag, topic, (INFO_TYPE,))
    texts = {camera_info_yaml(reader.deserialize(raw, c.msgtype))
             for c, _, raw in reader.messages(connections=connections)}
    if not texts:
        raise BagError(bag, f"{topic}: no camera_info message")
    if len(texts) > 1:
        raise BagError(bag, f"{topic}: the camera's intrinsics change during the bag ({len(texts)} different "
                            "camera_info messages): import one run of one camera at a time")
    return texts.pop()


def import_bag_images(bag: str | Path, joints_topic: str, image_topic: str, robot: Robot, out: str | Path,
                      camera_info_topic: str | None = None, still_rad_s: float = DEFAULT_STILL_RAD_S,
                      settle_s: float = DEFAULT_SETTLE_S, force: bool = False) -> ImageImport:
    """Write ``out`` (images, images.csv, camera_info.yaml) from ``bag`` (module docstring).

    Args:
        bag: a ROS 2 bag directory (sqlite3 or mcap) or a ROS 1 ``.bag``.
        joints_topic: the ``sensor_msgs/JointState`` topic, matched by name to ``robot``'s chain.
        image_topic: the ``sensor_msgs/Image`` topic.
        robot: the arm, whose chain's joints the CSV holds.
        out: the folder to write (whole or not at all).
        camera_info_topic: a ``sensor_msgs/CameraInfo`` topic, or None.
        still_rad_s, settle_s: the still-window rule of :func:`identification.bags.still_windows`.
        force: replace a previous output of this command.

    Returns:
        What was written and left out.
    """
    from .kinematic_errors import ErrorModel
    from .outputs import atomic_output_dir

    bag = Path(bag)
    em = ErrorModel(robot)
    unused: Counter[tuple[str, str]] = Counter()
    unstamped: Counter[str] = Counter()
    with _open(bag) as reader:
        _topic(reader, bag, joints_topic, ("sensor_msgs/JointState",))
        connections, _ = _topic(reader, bag, image_topic, (IMAGE_TYPE,))
        joints = _read_joints(reader, bag, joints_topic, em.joint_names, unused, unstamped)
        windows = still_windows(joints.t_s, joints.values, still_rad_s, settle_s)
        messages = ((reader.deserialize(raw, c.msgtype), ns)
                    for c, ns, raw in reader.messages(connections=connections))
        nearest, count = _one_per_window(((msg, _stamp_s(msg.header, ns, image_topic, unstamped))
                                          for msg, ns in messages), windows.spans)
        images = {k: _pixels(msg, bag, image_topic) for k, msg in nearest.items()}
        info = _read_info(reader, bag, camera_info_topic) if camera_info_topic else None
    if not images:
        raise BagError(bag, f"{image_topic}: no image in any of the {len(windows.spans)} windows where "
                            f"the arm stood still (below {still_rad_s:g} rad/s for {settle_s:g} s)")
    left = {"outside the still windows or not the nearest the middle": count - len(images)}
    _write(Path(out), bag, robot, images, joints, windows.spans, info, left, force, atomic_output_dir)
    return ImageImport(Path(out), len(images), len(windows.spans), left, info is not None)


def _one_per_window(stamped: Iterable[tuple[Any, float]],
                    spans: tuple[tuple[float, float], ...]) -> tuple[dict[int, Any], int]:
    """Window index -> the message nearest its middle (the first of equals), for the windows
    holding one, in one pass over ``(message, t_s)``; and the number of messages.

    ``spans`` are sorted and disjoint (:func:`identification.bags.still_windows`): a
    message lies in at most one."""
    starts = np.array([start for start, _ in spans], float)
    best: dict[int, tuple[float, Any]] = {}
    count = 0
    for msg, t in stamped:
        count += 1
        k = int(np.searchsorted(starts, t, side="right")) - 1
        if k < 0 or t > spans[k][1]:
            continue
        distance = abs(t - 0.5 * (spans[k][0] + spans[k][1]))
        if k not in best or distance < best[k][0]:
            best[k] = (distance, msg)
    return {k: msg for k, (_, msg) in sorted(best.items())}, count


def _write(out: Path, bag: Path, robot: Robot, images: dict[int, NDArray[Any]], joints: Any,
           spans: tuple[tuple[float, float], ...], info: str | None, left: dict[str, int], force: bool,
           atomic_output_dir: Any) -> None:
    import cv2

    rows = ["image," + ",".join(f"q{j + 1}" for j in range(joints.values.shape[1]))]
    with atomic_output_dir(out, force, inputs=(bag, robot.source)) as staging:
        for n, k in enumerate(sorted(images)):
            name = f"image_{n + 1:04d}.png"
            if not cv2.imwrite(str(staging / name), images[k]):
                raise BagError(bag, f"image {n + 1} could not be written as PNG")
            start, end = spans[k]
            inside = (joints.t_s >= start) & (joints.t_s <= end)
            q = joints.values[inside].mean(axis=0)
            rows.append(name + "," + ",".join(repr(float(v)) for v in q))
        (staging / "images.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
        if info is not None:
            (staging / "camera_info.yaml").write_text(info, encoding="utf-8")
        marker = {"schema": "ta40-calib/import-bag-images", "bag": str(bag), "images": len(images),
                  "left_out": left}
        (staging / "import.json").write_text(json.dumps(marker, indent=1) + "\n", encoding="utf-8")
