"""An eliminated parameter, and the chain's geometry at zero that the elimination rules read.

Below the measurement models (:mod:`identification.instruments`), whose rules name
what they eliminate, and :mod:`identification.redundancy`, which applies them and
re-exports these names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ta40_pin.generalized_errors import ERROR_NAMES

if TYPE_CHECKING:
    from .kinematic_errors import ErrorModel

__all__ = ["Elimination", "absorbed_by_next", "error_frames_at_zero", "tool_on_axes"]


@dataclass(frozen=True)
class Elimination:
    """One parameter left out, the rule that removes it, and where its effect goes."""

    parameter: str
    rule: str
    absorbed_by: tuple[tuple[str, float], ...] = ()
    """(parameter, coefficient): a unit of the eliminated one equals these, to first order."""


def error_frames_at_zero(em: ErrorModel) -> list[pin.SE3]:
    """World placements of error frames 0..n at q = 0 and zero errors, in metres."""
    frames = em.error_frames(np.zeros(em.n_parameters), np.zeros((1, em.n_joints)))[0]
    return [pin.SE3(f[:3, :3], f[:3, 3] * 1e-3) for f in frames]


def absorbed_by_next(em: ErrorModel, frames: list[pin.SE3], k: int,
                     twist: NDArray[np.float64]) -> tuple[tuple[str, float], ...]:
    """A unit twist of frame k expressed in frame k+1's errors (first order)."""
    k_to_next = frames[k].inverse() * frames[k + 1]
    coeffs = k_to_next.inverse().action @ twist
    return tuple(
        (f"frame{k + 1}.{ERROR_NAMES[i]}", float(c))
        for i, c in enumerate(coeffs)
        if abs(c) > 1e-9  # below that, round-off of the frame products
    )


def tool_on_axes(em: ErrorModel, frames: list[pin.SE3],
                 axis_tolerance_mm: float) -> list[tuple[int, float, float]]:
    """The trailing joints whose axes pass through the tool point, last joint first.

    Each entry is (k, height_mm, off_axis_mm) for joint k+1, whose axis is frame k's z:
    the point's height along that axis and its distance from it. The walk stops at the
    first joint (from the tool back) that moves the point: a prismatic joint, or a
    revolute one whose axis misses the point by more than ``axis_tolerance_mm``. Every
    joint after that one leaves the point where it is, so its distance from the axes
    before it does not depend on their angles, and q = 0 serves.
    """
    out = []
    tool = frames[-1].translation / 1e-3
    for k in range(em.n_joints - 1, -1, -1):
        if em.joint_types[k] != "revolute":
            break
        point = frames[k].actInv(tool * 1e-3) / 1e-3
        off_axis_mm = float(np.hypot(point[0], point[1]))
        if off_axis_mm > axis_tolerance_mm:
            break
        out.append((k, float(point[2]), off_axis_mm))
    return out
