"""An animation through poses: arms and markers moved joint by joint."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ..kinematics import check_configurations
from ._common import points_m, translation_matrix
from .arm import ArmView

if TYPE_CHECKING:
    from meshcat import Visualizer
    from meshcat.animation import Animation

__all__ = ["animate_poses", "js_quaternions"]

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
    from meshcat.animation import Animation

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
    animation = Animation(default_framerate=fps)
    per_pose = seconds_per_pose * fps
    poses = [[t for arm, q in sequences for t in arm.joint_transforms(q[k])]
             + [(path, translation_matrix(p[k])) for path, p in markers.items()] for k in range(n_poses)]
    quaternions = iter(js_quaternions(np.array([m for pose in poses for _, m in pose])))
    for k, transforms in enumerate(poses):
        frames = [k * per_pose] + ([k * per_pose + hold_fraction * per_pose] if hold_fraction else [])
        # each pose's values once, set at both of its frames: those of set_transform
        values = [(path, list(matrix[:3, 3]), next(quaternions)) for path, matrix in transforms]
        for frame in frames:
            with animation.at_frame(vis, frame) as frame_vis:
                for path, position, quaternion in values:
                    node = frame_vis[path]
                    node.set_property("position", "vector3", position)
                    node.set_property("quaternion", "quaternion", quaternion)
    vis.set_animation(animation, play=play, repetitions=1)
    return animation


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
