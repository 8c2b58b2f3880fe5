"""ROS bags to a measurement CSV (``ta40-calib import-bag``).

A bag recorded on the robot holds the arm's ``sensor_msgs/JointState`` and an instrument's
``geometry_msgs/PointStamped``, ``PoseStamped``, ``TransformStamped`` or ``/tf``
(``tf2_msgs/TFMessage``, one child frame picked). The import keeps the windows where the
arm stands still (every chain joint slower than ``still_rad_s``, its speed taken over
:data:`SPEED_BASELINE_S`, for ``settle_s``), pairs each measurement in a window with the
joint state at its stamp (linear interpolation between the two joint states around it),
and writes one CSV row per window: the mean of its samples, their count and their scatter
(sample standard deviation per coordinate, mm). A stretch of measurements outside every
settled window is one window dropped, with the commonest reason of its measurements: a
tracker that streams through the motion between poses gives one such stretch per motion.

Units: ROS is in metres (REP 103); the CSV is in mm, joint columns in rad (a prismatic
joint's in mm, as :func:`identification.data.format_measurements` writes it). Times are
header stamps; the measurement topic's clock may be offset from the joints' (a tracker's
own computer): the offset is estimated from the median of header stamp minus bag receive
time on each topic, or given. Nothing is dropped silently: every message not used is
counted with its reason (:class:`BagImport`).

Each row's sample count and scatter are written as comment lines (``# window,...``) before
the header, which :func:`identification.data.read_measurements` skips; a point file also
gets each row's standard error, the scatter over the square root of the count, as its
columns ``sigma_x_mm,sigma_y_mm,sigma_z_mm`` (the fit weighs each row by them), when every
row has two samples or more and a scatter above zero. ``rosbags`` (the ``ros`` extra) is
imported only when a bag is read.
"""

from __future__ import annotations

import contextlib
import logging
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, ParameterError

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

__all__ = ["BagError", "BagTopicError", "BagJointError", "BagFrameError", "NoWindowError",
           "BagImport", "Windows", "import_bag", "still_windows",
           "DEFAULT_STILL_RAD_S", "DEFAULT_SETTLE_S", "SPEED_BASELINE_S"]

log = logging.getLogger(__name__)

DEFAULT_STILL_RAD_S = 0.002
"""Joint speed (rad/s; m/s for a prismatic joint) below which the arm stands still."""
DEFAULT_SETTLE_S = 0.5
"""How long the arm must stand still before its measurements are used, s."""
SPEED_BASELINE_S = 0.1
"""Joint speeds are taken over this long (at least one interval between joint states)."""
GAP_PERIODS = 5.0
"""A gap between joint states longer than this many median periods: the arm is not known there."""

JOINT_TYPE = "sensor_msgs/JointState"
MEASUREMENT_TYPES = {
    "geometry_msgs/PointStamped": "point",
    "geometry_msgs/PoseStamped": "pose",
    "geometry_msgs/TransformStamped": "pose",
    "tf2_msgs/TFMessage": "pose",
}
"""Measurement message types and the CSV kind each gives."""

MOVING, NOT_SETTLED, NO_JOINTS = "arm moving", "arm not yet settled", "no joint state at its stamp"


class BagError(CalibrationError):
    """A bag that cannot be imported, named."""

    def __init__(self, bag: str | Path, message: str):
        self.bag = str(bag)
        super().__init__(f"{bag}: {message}")


class BagTopicError(BagError):
    """A topic the bag does not hold, or of the wrong type; lists what the bag holds."""

    def __init__(self, bag: str | Path, topic: str, problem: str, available: dict[str, str]):
        self.topic, self.available = topic, dict(available)
        held = ", ".join(f"{name} ({kind})" for name, kind in sorted(available.items())) or "no topics"
        super().__init__(bag, f"topic {topic} {problem}; the bag holds {held}")


class BagJointError(BagError):
    """Chain joints the joint states never name; lists the names found."""

    def __init__(self, bag: str | Path, topic: str, missing: Sequence[str], found: Iterable[str]):
        self.topic, self.missing, self.found = topic, tuple(missing), tuple(sorted(set(found)))
        what = (f"never names the chain's joint(s) {', '.join(self.missing)}" if self.missing else
                "has no message that names every joint of the chain")
        super().__init__(bag, f"{topic} {what}; it names {', '.join(self.found) or 'no joints'}")


class BagFrameError(BagError):
    """A child frame to pick that the transforms do not hold, or none picked among several."""

    def __init__(self, bag: str | Path, topic: str, frame: str | None, available: Iterable[str]):
        self.topic, self.frame, self.available = topic, frame, tuple(sorted(set(available)))
        what = (f"has no transform to child frame {frame!r}" if frame else
                "holds several child frames: pick one with --child-frame")
        super().__init__(bag, f"{topic} {what}; its child frames are {', '.join(self.available) or 'none'}")


class NoWindowError(BagError):
    """No window where the arm stood still holds a measurement."""


@dataclass(frozen=True)
class _Series:
    """Stamped samples of one topic: times (s, on the topic's clock), values, receive times (s)."""

    t_s: NDArray[np.float64]
    values: NDArray[np.float64]
    received_s: NDArray[np.float64]

    def clock_minus_receive_s(self) -> float:
        return float(np.median(self.t_s - self.received_s)) if len(self.t_s) else 0.0


@dataclass(frozen=True)
class Windows:
    """The still windows of a joint trajectory: settled spans (start, end) in s, and stops too short."""

    spans: tuple[tuple[float, float], ...]
    short_stops: int
    still: NDArray[np.bool_]
    """Per interval between joint states (N - 1): the arm stood still in it."""
    gap: NDArray[np.bool_]
    """Per interval: too long (or no time at all) to know the arm in it."""


@dataclass(frozen=True)
class BagImport:
    """What an import read, kept and left out."""

    out: Path
    kind: str
    """The CSV's measurement kind: ``point`` or ``pose``."""
    rows: int
    samples: tuple[int, ...]
    """Measurements averaged in each row."""
    scatter_mm: NDArray[np.float64]
    """(rows, 3) sample standard deviation per coordinate, mm (NaN for a single sample)."""
    clock_offset_s: float
    """Measurement clock minus joint clock, s: what was subtracted from the measurement stamps."""
    estimated_offset_s: float
    offset_given: bool
    windows_dropped: dict[str, int] = field(default_factory=dict)
    unused: dict[tuple[str, str], int] = field(default_factory=dict)
    """(topic, reason) -> messages (or /tf transforms) not used."""
    topics: dict[str, str] = field(default_factory=dict)
    """Every topic in the bag, with its type."""
    unstamped: dict[str, int] = field(default_factory=dict)
    """Topic -> messages whose header stamp was unset (zero): their receive time stood in."""

    def summary(self) -> list[str]:
        """Lines for a person (the CLI prints them)."""
        lines = [f"wrote {self.out}: {self.rows} {self.kind} rows from {sum(self.samples)} measurements "
                 f"({min(self.samples)} to {max(self.samples)} per window)"]
        how = "given" if self.offset_given else "estimated from header stamps vs receive times"
        lines.append(f"clock offset, measurement minus joints: {self.clock_offset_s:+.6f} s ({how}; "
                     f"estimate {self.estimated_offset_s:+.6f} s)")
        dropped = ", ".join(f"{n} {why}" for why, n in sorted(self.windows_dropped.items()) if n)
        lines.append(f"windows dropped: {dropped or 'none'}")
        for (topic, why), n in sorted(self.unused.items()):
            lines.append(f"not used: {n} on {topic} ({why})")
        for topic, n in sorted(self.unstamped.items()):
            lines.append(f"header stamp unset on {n} messages of {topic}: their receive times used")
        return lines


def _plain_type(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def _stamp_s(header: Any, received_ns: int, topic: str, unstamped: Counter[str]) -> float:
    """A header's stamp in s; the receive time when the stamp was never set (zero), counted."""
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    if not ns:
        unstamped[topic] += 1
    return (ns if ns else received_ns) * 1e-9


def _topic(reader: Any, bag: Path, topic: str, allowed: Iterable[str]) -> tuple[list[Any], str]:
    """The connections of ``topic`` and its type, refused with what the bag holds."""
    available = {name: _plain_type(info.msgtype or "?") for name, info in reader.topics.items()}
    if topic not in available:
        raise BagTopicError(bag, topic, "is not in the bag", available)
    allowed = tuple(allowed)
    if available[topic] not in allowed:
        raise BagTopicError(bag, topic, f"is a {available[topic]}, not a {' or '.join(allowed)}", available)
    return [c for c in reader.connections if c.topic == topic], available[topic]


def _read_joints(reader: Any, bag: Path, topic: str, names: Sequence[str],
                 unused: Counter[tuple[str, str]], unstamped: Counter[str]) -> _Series:
    """The chain's joint positions (rad, or m) in chain order, by name, sorted by stamp."""
    connections, _ = _topic(reader, bag, topic, (JOINT_TYPE,))
    found: set[str] = set()
    rows: list[tuple[float, float, list[float]]] = []
    for connection, received_ns, raw in reader.messages(connections=connections):
        msg = reader.deserialize(raw, connection.msgtype)
        index = {name: i for i, name in enumerate(msg.name)}
        found.update(index)
        if len(msg.position) != len(msg.name):
            unused[topic, "positions do not match the names"] += 1
        elif any(name not in index for name in names):
            unused[topic, "a chain joint is missing"] += 1
        else:
            rows.append((_stamp_s(msg.header, received_ns, topic, unstamped), received_ns * 1e-9,
                         [float(msg.position[index[name]]) for name in names]))
    if not rows:
        raise BagJointError(bag, topic, [n for n in names if n not in found], found)
    rows.sort(key=lambda row: row[0])
    return _Series(np.array([r[0] for r in rows]), np.array([r[2] for r in rows]),
                   np.array([r[1] for r in rows]))


def _transforms(msg: Any, msgtype: str) -> list[tuple[Any, str | None, Any, Any]]:
    """(header, child frame, translation or point, rotation or None) of a measurement message."""
    if msgtype == "geometry_msgs/PointStamped":
        return [(msg.header, None, msg.point, None)]
    if msgtype == "geometry_msgs/PoseStamped":
        return [(msg.header, None, msg.pose.position, msg.pose.orientation)]
    stamped = [msg] if msgtype == "geometry_msgs/TransformStamped" else list(msg.transforms)
    return [(t.header, t.child_frame_id.lstrip("/"), t.transform.translation, t.transform.rotation)
            for t in stamped]


def _read_measurements(reader: Any, bag: Path, topic: str, child_frame: str | None,
                       unused: Counter[tuple[str, str]], unstamped: Counter[str]) -> tuple[_Series, str]:
    """Positions (mm, from ROS's m) and, for a pose, quaternions (x, y, z, w), sorted by stamp."""
    connections, msgtype = _topic(reader, bag, topic, MEASUREMENT_TYPES)
    wanted = None if child_frame is None else child_frame.lstrip("/")
    frames: Counter[str] = Counter()
    rows: list[tuple[float, float, str | None, str, list[float]]] = []
    for connection, received_ns, raw in reader.messages(connections=connections):
        for header, child, p, r in _transforms(reader.deserialize(raw, connection.msgtype), msgtype):
            frames[child or ""] += 1
            values = [1000.0 * p.x, 1000.0 * p.y, 1000.0 * p.z] + ([] if r is None else [r.x, r.y, r.z, r.w])
            stamp_s = _stamp_s(header, received_ns, topic, unstamped)
            rows.append((stamp_s, received_ns * 1e-9, child, header.frame_id, values))
    named = [f for f in frames if f]
    if (wanted is None and len(named) > 1) or (wanted is not None and named and wanted not in named):
        raise BagFrameError(bag, topic, wanted, named)
    kept = [row for row in rows if wanted is None or row[2] in (None, wanted)]
    for frame, n in frames.items():
        if wanted is not None and frame and frame != wanted:
            unused[topic, f"child frame {frame}, not {wanted}"] += n
    parents = sorted({row[3].lstrip("/") for row in kept})
    if len(parents) > 1:
        raise BagError(bag, f"{topic} measures in several frames ({', '.join(parents)}): one instrument "
                       "frame per import (pick a child frame, or split the topic)")
    kept.sort(key=lambda row: row[0])
    width = 3 if MEASUREMENT_TYPES[msgtype] == "point" else 7
    series = _Series(np.array([r[0] for r in kept]), np.array([r[4] for r in kept]).reshape(len(kept), width),
                     np.array([r[1] for r in kept]))
    return series, MEASUREMENT_TYPES[msgtype]


def _still_intervals(t_s: NDArray[np.float64], q: NDArray[np.float64],
                     still_rad_s: float) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per interval between joint states: still (every joint slower than ``still_rad_s`` over the
    :data:`SPEED_BASELINE_S` ending there, so encoder jitter at a high rate is no motion), and a gap
    (longer than :data:`GAP_PERIODS` median periods, or no time at all: the arm is not known there)."""
    dt = np.diff(t_s)
    gap = (dt > GAP_PERIODS * float(np.median(dt))) | (dt <= 0)
    end = np.arange(1, len(t_s))
    begin = np.minimum(np.clip(np.searchsorted(t_s, t_s[1:] - SPEED_BASELINE_S, side="right") - 1, 0, None),
                       end - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.max(np.abs(q[end] - q[begin]), axis=1) / (t_s[end] - t_s[begin])
    return (speed < still_rad_s) & ~gap, gap


def still_windows(t_s: NDArray[np.float64], q: NDArray[np.float64], still_rad_s: float,
                  settle_s: float) -> Windows:
    """The spans where every joint has been slower than ``still_rad_s`` for ``settle_s``.

    A run of still intervals between joint states (:func:`_still_intervals`; a gap ends it)
    that lasts ``settle_s`` gives the span from ``settle_s`` after its start to its end; a
    shorter run is a stop that never settled.
    """
    if len(t_s) < 2:
        return Windows((), 0, np.zeros(0, bool), np.zeros(0, bool))
    still, gap = _still_intervals(t_s, q, still_rad_s)
    spans, short, start = [], 0, None
    for i, is_still in enumerate(np.r_[still, False]):
        if is_still and start is None:
            start = t_s[i]
        elif not is_still and start is not None:
            end = t_s[i]
            if end - start >= settle_s:
                spans.append((float(start + settle_s), float(end)))
            else:
                short += 1
            start = None
    return Windows(tuple(spans), short, still, gap)


def _why_unused(t: float, joints_t_s: NDArray[np.float64], windows: Windows) -> str:
    """Why a measurement at ``t`` (joint clock) lies in no settled span."""
    i = int(np.searchsorted(joints_t_s, t))
    if i == 0 or i == len(joints_t_s) or windows.gap[i - 1]:
        return NO_JOINTS
    return NOT_SETTLED if windows.still[i - 1] else MOVING


def _window_of(t: NDArray[np.float64], spans: Sequence[tuple[float, float]]) -> NDArray[np.intp]:
    """Index of the span holding each time, -1 for none."""
    if not spans:
        return np.full(len(t), -1)
    starts, ends = np.array(spans).T
    k = np.searchsorted(starts, t, side="right") - 1
    inside = (k >= 0) & (t <= ends[np.clip(k, 0, None)])
    return np.where(inside, k, -1)


def _dropped_stretches(t: NDArray[np.float64], reasons: list[str], window: NDArray[np.intp],
                       settle_s: float) -> Counter[str]:
    """Windows dropped for measurements outside every settled span: each stretch of them (no
    settled span between, no gap over ``settle_s``) is one window, named by its commonest reason."""
    dropped: Counter[str] = Counter()
    stretch: list[str] = []
    previous = None
    for ti, why, k in zip(t, reasons, window):
        if k >= 0 or (previous is not None and ti - previous > settle_s):
            if stretch:
                dropped[_WINDOW_REASON[Counter(stretch).most_common(1)[0][0]]] += 1
            stretch, previous = [], None
        if k < 0:
            stretch.append(why)
            previous = ti
    if stretch:
        dropped[_WINDOW_REASON[Counter(stretch).most_common(1)[0][0]]] += 1
    return dropped


_WINDOW_REASON = {MOVING: "never settled", NOT_SETTLED: "never settled", NO_JOINTS: "joints missing",
                  "": "no measurement in it"}
"""Why a window is dropped, by the reason its measurements were left out."""


def _check_quaternions(bag: Path, topic: str, xyzw: NDArray[np.float64]) -> None:
    """Refuse orientations that are not unit quaternions (an unset one is all zeros)."""
    norm = np.linalg.norm(xyzw, axis=1)
    bad = np.flatnonzero(~(np.abs(norm - 1.0) < 1e-3))
    if bad.size:
        raise BagError(bag, f"{bad.size} orientations on {topic} are not unit quaternions (norm "
                       f"{norm[bad[0]]:.3g}: unset?); --position-only imports their positions alone")


def _mean_quaternion(quats: NDArray[np.float64]) -> NDArray[np.float64]:
    """The normalised mean of unit quaternions turned to one hemisphere (close samples)."""
    signs = np.where(quats @ quats[0] < 0, -1.0, 1.0)
    mean = (quats * signs[:, None]).mean(axis=0)
    return mean / np.linalg.norm(mean)


def _average(joints: _Series, measured: _Series, t: NDArray[np.float64], window: NDArray[np.intp],
             kept: Sequence[int]) -> tuple[NDArray[np.float64], NDArray[np.float64], list[int],
                                           NDArray[np.float64]]:
    """Per kept window: mean joints at the measurement stamps, mean measurement, count, scatter (mm)."""
    q_rows, m_rows, counts, scatter = [], [], [], []
    for k in kept:
        members = np.flatnonzero(window == k)
        q = np.stack([np.interp(t[members], joints.t_s, joints.values[:, j])
                      for j in range(joints.values.shape[1])], axis=1)
        values = measured.values[members]
        q_rows.append(q.mean(axis=0))
        mean = values.mean(axis=0)
        if values.shape[1] == 7:
            mean[3:] = _mean_quaternion(values[:, 3:])
        m_rows.append(mean)
        counts.append(len(members))
        scatter.append(values[:, :3].std(axis=0, ddof=1) if len(members) > 1 else np.full(3, np.nan))
    return np.array(q_rows), np.array(m_rows), counts, np.array(scatter)


def _csv_text(bag: Path, joints_topic: str, measurement_topic: str, names: Sequence[str],
              joint_types: Sequence[str], q: NDArray[np.float64], measured: NDArray[np.float64],
              counts: Sequence[int], scatter: NDArray[np.float64]) -> str:
    from .data import format_measurements

    comment = [f"imported from {bag}: joints {joints_topic} ({', '.join(names)}), "
               f"measurements {measurement_topic}; m converted to mm",
               "per data row, in order: the measurements averaged and their sample standard deviation "
               "per coordinate, mm",
               "window,samples,std_x_mm,std_y_mm,std_z_mm"]
    comment += [f"{i + 1},{n},{s[0]:.6g},{s[1]:.6g},{s[2]:.6g}"
                for i, (n, s) in enumerate(zip(counts, scatter))]
    quats = measured[:, 3:] if measured.shape[1] == 7 else None
    sigma = scatter / np.sqrt(np.asarray(counts, float))[:, None]
    stated = quats is None and bool(np.all(np.isfinite(sigma) & (sigma > 0)))
    return format_measurements(q, measured[:, :3], "\n".join(comment), joint_types, quats,
                               sigma_mm=sigma if stated else None)


def import_bag(bag: str | Path, joints_topic: str, measurement_topic: str, robot: Robot, out: str | Path,
               child_frame: str | None = None, still_rad_s: float = DEFAULT_STILL_RAD_S,
               settle_s: float = DEFAULT_SETTLE_S, clock_offset_s: float | None = None,
               position_only: bool = False, force: bool = False) -> BagImport:
    """Read ``bag`` (a ROS 2 bag directory, sqlite3 or mcap, or a ROS 1 ``.bag``) and write
    ``out``, a CSV that :func:`identification.data.read_measurements` reads (module docstring).

    ``clock_offset_s``: the measurement clock minus the joints' clock, s (None: estimated).
    ``position_only``: write points from pose messages (their orientation left out).
    """
    from .kinematic_errors import ErrorModel
    from .outputs import check_output_file, write_output_file

    if not still_rad_s > 0 or not settle_s >= 0:
        raise ParameterError(f"still_rad_s must be > 0 and settle_s >= 0, got {still_rad_s}, {settle_s}")
    bag = Path(bag)
    inputs = (bag, robot.source)
    check_output_file(out, inputs, force)
    em = ErrorModel(robot)
    unused: Counter[tuple[str, str]] = Counter()
    unstamped: Counter[str] = Counter()
    topics, joints, measured, kind = _read_bag(bag, joints_topic, measurement_topic, em.joint_names,
                                               child_frame, unused, unstamped)
    estimated = measured.clock_minus_receive_s() - joints.clock_minus_receive_s()
    offset = estimated if clock_offset_s is None else float(clock_offset_s)
    t = measured.t_s - offset
    windows = still_windows(joints.t_s, joints.values, still_rad_s, settle_s)
    window = _window_of(t, windows.spans)
    reasons = [_why_unused(ti, joints.t_s, windows) if k < 0 else "" for ti, k in zip(t, window)]
    unused.update((measurement_topic, why) for why in reasons if why)
    dropped = dict.fromkeys(_WINDOW_REASON.values(), 0) | _dropped_stretches(t, reasons, window, settle_s)
    kept = sorted(set(window[window >= 0].tolist()))
    dropped["no measurement in it"] = len(windows.spans) - len(kept)
    if not kept:
        why = ", ".join(f"{n} {reason}" for (topic, reason), n in sorted(unused.items())
                        if topic == measurement_topic) or "none"
        raise NoWindowError(bag, f"no window where the arm stood still (below {still_rad_s:g} rad/s for "
                            f"{settle_s:g} s) holds a measurement of {measurement_topic}: "
                            f"{len(windows.spans)} still windows; measurements left out: {why}")
    if measured.values.shape[1] == 7 and not position_only:
        _check_quaternions(bag, measurement_topic, measured.values[window >= 0, 3:])
    q, values, counts, scatter = _average(joints, measured, t, window, kept)
    if position_only:
        values, kind = values[:, :3], "point"
    text = _csv_text(bag, joints_topic, measurement_topic, em.joint_names, em.joint_types, q, values,
                     counts, scatter)
    written = write_output_file(out, text, inputs, force)
    log.info("imported %d windows from %s", len(kept), bag)
    return BagImport(written, kind, len(kept), tuple(counts), scatter, offset, estimated,
                     clock_offset_s is not None, dict(dropped), dict(unused), topics, dict(unstamped))


def _read_bag(bag: Path, joints_topic: str, measurement_topic: str, names: Sequence[str],
              child_frame: str | None, unused: Counter[tuple[str, str]],
              unstamped: Counter[str]) -> tuple[dict[str, str], _Series, _Series, str]:
    """The bag's topics with their types, its joint states and measurements, and the CSV kind;
    messages on the other topics counted in ``unused``, messages without a stamp in ``unstamped``."""
    with _open(bag) as reader:
        topics = {name: _plain_type(info.msgtype or "?") for name, info in reader.topics.items()}
        _topic(reader, bag, joints_topic, (JOINT_TYPE,))  # both refused before any is read
        _topic(reader, bag, measurement_topic, MEASUREMENT_TYPES)
        joints = _read_joints(reader, bag, joints_topic, names, unused, unstamped)
        measured, kind = _read_measurements(reader, bag, measurement_topic, child_frame, unused, unstamped)
        for name, info in reader.topics.items():
            if name not in (joints_topic, measurement_topic) and info.msgcount:
                unused[name, "not asked for"] += info.msgcount
    return topics, joints, measured, kind


@contextlib.contextmanager
def _open(bag: Path) -> Iterator[Any]:
    """An open :class:`rosbags.highlevel.AnyReader` on ``bag`` (its errors as :class:`BagError`)."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise BagError(bag, "reading a bag needs rosbags: pip install 'ta40-calib[ros]'") from err
    if not bag.exists():
        raise BagError(bag, "no such bag (a ROS 2 bag directory or a ROS 1 .bag file)")
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, OSError, ValueError) as err:
        raise BagError(bag, f"cannot be read as a ROS bag: {err}") from err
    try:
        yield reader
    finally:
        reader.close()
