"""An animation through poses: arms and markers moved joint by joint."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

from numpy.typing import ArrayLike

from ..errors import ParameterError
from ..kinematics import check_configurations
from ._common import points_m, translation_matrix
from .arm import ArmView

if TYPE_CHECKING:
    from meshcat import Visualizer
    from meshcat.animation import Animation, js_position, js_quaternion

__all__ = ["animate_poses"]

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
    from meshcat.animation import Animation, js_position, js_quaternion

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
    for k in range(n_poses):
        frames = [k * per_pose] + ([k * per_pose + hold_fraction * per_pose] if hold_fraction else [])
        transforms = [t for arm, q in sequences for t in arm.joint_transforms(q[k])]
        transforms += [(path, translation_matrix(p[k])) for path, p in markers.items()]
        # each pose's quaternions once, not once per frame (an eigendecomposition each):
        # the same values as set_transform's, set at both frames
        values = [(path, js_position(matrix), js_quaternion(matrix)) for path, matrix in transforms]
        for frame in frames:
            with animation.at_frame(vis, frame) as frame_vis:
                for path, position, quaternion in values:
                    node = frame_vis[path]
                    node.set_property("position", "vector3", position)
                    node.set_property("quaternion", "quaternion", quaternion)
    vis.set_animation(animation, play=play, repetitions=1)
    return animation
