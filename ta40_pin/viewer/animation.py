"""An animation through poses: arms and markers moved joint by joint."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import chain
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ..kinematics import check_configurations
from ._common import points_m
from .arm import ArmView
from .recorder import send_packed

if TYPE_CHECKING:
    from meshcat import Visualizer
    from meshcat.animation import Animation

__all__ = ["animate_poses", "js_quaternions", "packed_set_animation"]


def animate_poses(
    vis: Visualizer,
    arms: Sequence[tuple[ArmView, ArrayLike]],
    markers_mm: Mapping[str, ArrayLike] | None = None,
    seconds_per_pose: float = 1.0,
    hold_fraction: float = 0.5,
    fps: int = 30,
    play: bool = False,
) -> Animation:
    """A meshcat animation through poses: arm ``k`` of ``arms`` at the rows of its (N, nq) q_rad.

    Each pose is held for ``hold_fraction`` of ``seconds_per_pose``, then every joint
    turns to the next pose. ``markers_mm`` moves nodes (path -> (N, 3) points, mm) along.
    Returns the ``meshcat.animation.Animation``, already sent (``play=False``: press
    *play* in the viewer's Animations panel).
    """
    from meshcat.animation import Animation, AnimationClip, AnimationTrack

    if not 0 <= hold_fraction < 1:
        raise ParameterError(f"hold_fraction must be in [0, 1), got {hold_fraction}")
    if seconds_per_pose <= 0 or fps <= 0:
        raise ParameterError("seconds_per_pose and fps must be positive")
    sequences = [(arm, check_configurations(q, arm.robot.nq)[0]) for arm, q in arms]
    markers = {path: points_m(p, f"markers_mm[{path!r}]") for path, p in (markers_mm or {}).items()}
    counts = {len(q) for _, q in sequences} | {len(p) for p in markers.values()}
    if len(counts) != 1:
        raise ParameterError(f"every sequence must have the same number of poses, got {sorted(counts)}")
    n_poses = counts.pop()
    per_pose = seconds_per_pose * fps
    paths = [path for arm, _ in sequences for path in arm.joint_paths[1:]] + list(markers)
    matrices = np.concatenate([arm.joint_placements(q) for arm, q in sequences]
                              + [_translations(p)[:, None] for p in markers.values()], axis=1)
    frames = [[k * per_pose] + ([k * per_pose + hold_fraction * per_pose] if hold_fraction else [])
              for k in range(n_poses)]
    quaternions = js_quaternions(matrices.reshape(-1, 4, 4))
    width = matrices.shape[1]
    animation = Animation(default_framerate=fps)
    for node, path in enumerate(paths):  # each pose's values set at each of its frames
        clip = animation.clips.setdefault(vis[path].path, AnimationClip(fps=fps))
        times = [t for pose_frames in frames for t in pose_frames]
        positions = [p for k, p in enumerate(matrices[:, node, :3, 3].tolist()) for _ in frames[k]]
        rotations = [quaternions[k * width + node] for k in range(n_poses) for _ in frames[k]]
        for name, kind, values in (("position", "vector3", positions),
                                   ("quaternion", "quaternion", rotations)):
            track = clip.tracks.setdefault(name, AnimationTrack(name, kind))
            track.frames, track.values = _merged(track.frames, track.values, times, values)
    send_packed(vis, "set_animation", "", packed_set_animation(animation, play=play, repetitions=1))
    return animation


def _translations(points_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4, 4) translations to the (N, 3) points (m)."""
    matrices = np.tile(np.eye(4), (len(points_m), 1, 1))
    matrices[:, :3, 3] = points_m
    return matrices


def _merged(frames: list, values: list, new_frames: list, new_values: list) -> tuple[list, list]:
    """A track's keys and new ones, in time order (a node set twice: at a time, the earlier first)."""
    if not frames:
        return list(new_frames), list(new_values)
    order = sorted(range(len(frames) + len(new_frames)), key=(frames + new_frames).__getitem__)
    merged_values = values + new_values
    return [(frames + new_frames)[i] for i in order], [merged_values[i] for i in order]


def packed_set_animation(animation: Animation, play: bool = True, repetitions: int = 1) -> bytes:
    """``vis.set_animation(animation, play, repetitions)``'s message, the same bytes as
    ``umsgpack.packb(SetAnimation(...).lower())``, 20 times faster: each track's keys
    (``{time, value}`` per frame, floats) are packed by numpy in one go, the rest by umsgpack.
    (umsgpack, in pure Python, took 2 s for the 500 poses of two arms: 28,000 keys.)"""
    import umsgpack
    from meshcat.commands import SetAnimation

    command = SetAnimation(animation, play=play, repetitions=repetitions).lower()
    packed_keys: dict[bytes, bytes] = {}  # a placeholder's bytes -> the keys' bytes
    for entry in command["animations"]:
        for track in entry["clip"]["tracks"]:
            keys = _packed_keys(track["keys"])
            if keys is not None:  # else (an int time, say) umsgpack packs them as before
                placeholder = f"\0ta40-keys-{len(packed_keys)}\0"
                packed_keys[umsgpack.packb(placeholder)] = keys
                track["keys"] = placeholder
    data = umsgpack.packb(command)
    pieces, start = [], 0
    for placeholder_bytes, keys in packed_keys.items():  # in the order packed: one pass
        at = data.index(placeholder_bytes, start)
        pieces += [data[start:at], keys]
        start = at + len(placeholder_bytes)
    return b"".join([*pieces, data[start:]])


_FLOATS = {float, np.float64}
"""What umsgpack packs as a float 64 (a subclass of float: np.float64) that the fast path takes."""


def _packed_keys(keys: list[dict]) -> bytes | None:
    """msgpack of a track's keys (``[{"time": t, "value": [v, ...]}, ...]``) when every
    time and value is a float and every value has the same length (< 16); else None."""
    if not keys or len({len(key["value"]) for key in keys}) != 1 or len(keys[0]["value"]) >= 16:
        return None
    times, rows = [key["time"] for key in keys], [key["value"] for key in keys]
    if not {*map(type, times), *map(type, chain.from_iterable(rows))} <= _FLOATS:
        return None
    width = len(keys[0]["value"])
    fields = [("map", "u1"), ("time_name", "S5"), ("time_type", "u1"), ("time", ">f8"),
              ("value_name", "S6"), ("array", "u1")]
    fields += [field for i in range(width) for field in ((f"type{i}", "u1"), (f"value{i}", ">f8"))]
    out = np.zeros(len(keys), np.dtype(fields))
    out["map"] = 0x82  # a map of 2
    out["time_name"], out["value_name"] = b"\xa4time", b"\xa5value"  # fixstr "time", "value"
    out["time_type"], out["array"] = 0xCB, 0x90 + width  # float 64; an array of width
    out["time"] = times
    values = np.array(rows, dtype=float)
    for i in range(width):
        out[f"type{i}"], out[f"value{i}"] = 0xCB, values[:, i]
    n = len(keys)
    header = bytes([0x90 + n]) if n < 16 else b"\xdc" + n.to_bytes(2, "big") if n < 1 << 16 else \
        b"\xdd" + n.to_bytes(4, "big")
    return header + out.tobytes()


def js_quaternions(matrices: NDArray[np.float64]) -> list[list[float]]:
    """``meshcat.animation.js_quaternion`` of each of the (N, 4, 4) ``matrices`` (x, y, z, w):
    meshcat's ``quaternion_from_matrix`` (not "precise": the eigenvector of K's largest
    eigenvalue, w >= 0) in the same arithmetic, with one stacked eigendecomposition instead
    of one call each (an animation of 500 poses of two arms has 6,500)."""
    m = matrices
    k = np.zeros((len(m), 4, 4))
    k[:, 0, 0] = m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2]
    k[:, 1, 0], k[:, 1, 1] = m[:, 0, 1] + m[:, 1, 0], m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2]
    k[:, 2, 0], k[:, 2, 1] = m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    k[:, 2, 2] = m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1]
    k[:, 3, 0], k[:, 3, 1] = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0]
    k[:, 3, 2] = m[:, 1, 0] - m[:, 0, 1]
    k[:, 3, 3] = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    k /= 3.0
    w, v = np.linalg.eigh(k)
    q = v[np.arange(len(m)), :, np.argmax(w, axis=1)][:, [3, 0, 1, 2]]  # w, x, y, z
    q = np.where(q[:, :1] < 0.0, -q, q)
    return [[x, y, z, w_] for w_, x, y, z in q.tolist()]
