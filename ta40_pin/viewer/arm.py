"""An arm in the scene: a tree of nodes, one per joint, nested as the kinematic tree
(``arm/joint1/joint2/...``). Each node carries the joint's placement in its parent joint
(Pinocchio's ``liMi``) and its link's geometry, so moving the arm sets one transform per
joint and an animation never takes it apart between poses."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..errors import CalibrationError
from ..kinematics import check_configurations
from ..robot import Robot
from ._common import Color, as_homogeneous, cylinder_between, make_material, node_name
from .meshes import VisualShape, draw_visual, visual_shapes

if TYPE_CHECKING:
    from meshcat import Visualizer

__all__ = ["GHOST_RGBA", "PRIMITIVE_RGBA", "ArmView", "show_arm", "show_ghost"]

log = logging.getLogger(__name__)

GHOST_RGBA = (0.55, 0.75, 1.0, 0.3)
"""Translucent light blue: a second arm seen through."""
PRIMITIVE_RGBA = (0.8, 0.8, 0.82, 1.0)
"""Stick figure of an arm whose URDF has no visual geometry."""


@dataclass(frozen=True, eq=False)
class ArmView:
    """An arm drawn under ``path``: one scene node per joint, nested as the kinematic tree.

    ``joint_paths[j]`` is the node of Pinocchio joint ``j`` (``joint_paths[0]`` is the
    arm's root, at ``placement`` in the parent node).
    """

    robot: Robot
    path: str
    joint_paths: tuple[str, ...]
    placement: NDArray[np.float64]
    """The root's placement in the parent node, 4x4, m."""
    drawing: str
    """``"visuals"`` (the URDF's visual geometry) or ``"primitives"`` (a stick figure)."""
    n_shapes: int

    def joint_transforms(self, q_rad: ArrayLike) -> list[tuple[str, NDArray[np.float64]]]:
        """(node path, placement of the joint in its parent joint, 4x4 m) for every joint."""
        q = check_configurations(q_rad, self.robot.nq)[0][0]
        return list(zip(self.joint_paths[1:], self.joint_placements(q[None, :])[0]))

    def joint_placements(self, q_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, njoints - 1, 4, 4) m: at each row of ``q_rad`` (N, nq), every joint's placement in its
        parent joint (Pinocchio's ``liMi``), the nodes ``joint_paths[1:]``."""
        model = self.robot.model
        data = model.createData()
        out = np.empty((len(q_rad), model.njoints - 1, 4, 4))
        for k, q in enumerate(q_rad):
            pin.forwardKinematics(model, data, q)
            for j in range(1, model.njoints):
                out[k, j - 1] = data.liMi[j].homogeneous
        return out

    def display(self, vis: Visualizer, q_rad: ArrayLike) -> None:
        """Put the arm at configuration ``q_rad`` (shape (nq,))."""
        for path, matrix in self.joint_transforms(q_rad):
            vis[path].set_transform(matrix)


def _joint_paths(model: pin.Model, root: str) -> tuple[str, ...]:
    paths = [root]
    for j in range(1, model.njoints):
        paths.append(f"{paths[model.parents[j]]}/{node_name(model.names[j])}")
    return tuple(paths)


def _package_dirs(extra: Iterable[str | Path]) -> list[str]:
    """Where ``package://`` URIs are looked up: ``extra``, then example-robot-data's share dir."""
    from ..robots import example_robots_dir

    dirs = [str(Path(d)) for d in extra]
    with contextlib.suppress(CalibrationError):
        dirs.append(str(example_robots_dir().parent.parent))  # .../share/example-robot-data/robots
    return dirs


def _draw_visuals(vis: Visualizer, shapes: list[VisualShape], paths: tuple[str, ...],
                  color_rgba: Color | None) -> int:
    """Each visual under its joint's node (``{link}_{i}``, ``_visual`` added where that
    is a joint's name too)."""
    taken = {p.rsplit("/", 1)[-1] for p in paths}
    for shape in shapes:
        leaf = node_name(shape.name)
        leaf = f"{leaf}_visual" if leaf in taken else leaf
        draw_visual(vis, f"{paths[shape.parent_joint]}/{leaf}", shape, color_rgba)
    return len(shapes)


def _stick_figure(vis: Visualizer, robot: Robot, paths: tuple[str, ...], color_rgba: Color,
                  radius_m: float | None,
                  inflate: float) -> int:
    """Cylinders from each joint to its children and link frames, a drum along each joint
    axis, a plinth under the base link (the link the first joint hangs from)."""
    import meshcat.geometry as mg

    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, pin.neutral(model))
    starts = {j: np.zeros(3) for j in range(1, model.njoints)}
    ends: dict[int, list[tuple[str, NDArray[np.float64]]]] = {j: [] for j in range(model.njoints)}
    for j in range(1, model.njoints):
        ends[model.parents[j]].append((model.names[j], model.jointPlacements[j].translation))
    for frame in model.frames:
        if frame.type == pin.FrameType.BODY and frame.parentJoint > 0:
            ends[frame.parentJoint].append((frame.name, frame.placement.translation))
    base = pin.SE3.Identity()
    first = [j for j in range(1, model.njoints) if model.parents[j] == 0]
    if first:  # the base link, not the root: a calibrated URDF's root is the instrument
        joint_frame = model.getFrameId(model.names[first[0]], pin.FrameType.JOINT)
        base = model.frames[model.frames[joint_frame].parentFrame].placement
    starts[0] = base.translation
    lengths = [np.linalg.norm(t - starts[j]) for j, items in ends.items() for _, t in items]
    if radius_m is None:
        radius_m = float(np.clip(0.02 * sum(lengths), 0.005, 0.06))
    radius_m *= inflate
    material = make_material(color_rgba)

    def rod(node: str, a: ArrayLike, b: ArrayLike, radius: float) -> None:
        vis[node].set_object(mg.Cylinder(float(np.linalg.norm(np.subtract(b, a))), radius), material)
        vis[node].set_transform(cylinder_between(a, b))

    n = 0
    for j, items in ends.items():
        seen: list[NDArray[np.float64]] = []
        for name, t in items:
            if np.linalg.norm(t - starts[j]) < 1e-6 or any(np.allclose(t, s, atol=1e-6) for s in seen):
                continue
            seen.append(t)
            rod(f"{paths[j]}/link_to_{node_name(name)}", starts[j], t, radius_m)
            n += 1
        if j == 0:
            down = base.rotation[:, 2] * 1.5 * radius_m
            rod(f"{paths[0]}/plinth", base.translation - down, base.translation, 2.2 * radius_m)
        else:
            motion = pin.getJointJacobian(model, data, j, pin.LOCAL)[:, model.joints[j].idx_v]
            axis = motion[3:] if np.linalg.norm(motion[3:]) > 1e-9 else motion[:3]
            half = 1.4 * radius_m * axis / np.linalg.norm(axis)
            rod(f"{paths[j]}/axis", -half, half, 1.35 * radius_m)
        n += 1
    return n


def show_arm(
    vis: Visualizer,
    robot: Robot,
    q_rad: ArrayLike | None = None,
    path: str = "arm",
    *,
    placement: pin.SE3 | ArrayLike | None = None,
    color_rgba: Color | None = None,
    package_dirs: Iterable[str | Path] = (),
    primitives: bool | None = None,
    radius_m: float | None = None,
    inflate: float = 1.0,
) -> ArmView:
    """Draw ``robot`` under ``path`` at ``q_rad`` (default: neutral), its root at ``placement``.

    The URDF's visual geometry is read by yourdfpy and drawn by :mod:`.meshes`;
    ``package://`` meshes are looked up in ``package_dirs``, then in example-robot-data,
    relative ones beside the URDF file. A URDF without visuals, or whose meshes
    cannot be found, is drawn as a stick figure (``primitives=True`` forces it):
    cylinders of ``radius_m`` (default: 2% of the summed link lengths) from each joint to
    the next, a drum along each joint axis, all ``inflate`` times thicker. ``color_rgba``
    overrides every colour; an alpha below 1 makes the arm translucent.
    """
    model = robot.model
    paths = _joint_paths(model, path)
    shapes = None if primitives else visual_shapes(robot, _package_dirs(package_dirs))
    vis[path].delete()
    if shapes is not None:
        n = _draw_visuals(vis, shapes, paths, color_rgba)
        drawing = "visuals"
    else:
        n = _stick_figure(vis, robot, paths, color_rgba or PRIMITIVE_RGBA, radius_m, inflate)
        drawing = "primitives"
    matrix = np.eye(4) if placement is None else as_homogeneous(placement)
    vis[path].set_transform(matrix)
    arm = ArmView(robot, path, paths, matrix, drawing, n)
    arm.display(vis, pin.neutral(model) if q_rad is None else q_rad)
    return arm


def show_ghost(vis: Visualizer, robot: Robot, q_rad: ArrayLike | None = None, path: str = "ghost", *,
               placement: pin.SE3 | ArrayLike | None = None,
               color_rgba: Color = GHOST_RGBA, inflate: float = 1.3,
               **kwargs: Any) -> ArmView:  # show_arm's other options
    """:func:`show_arm` in one translucent colour: a second arm (say, the nominal) seen through.

    A stick figure is drawn ``inflate`` times thicker, so that it shows as a shell round an
    arm it coincides with.
    """
    return show_arm(vis, robot, q_rad, path, placement=placement, color_rgba=color_rgba,
                    inflate=inflate, **kwargs)
