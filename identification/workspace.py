"""The workspace a calibration covers: each joint's calibrated range, and poses beyond it.

A calibration is checked only where its data are. Its joint terms (compliance, transmission
harmonics) are fitted on the joint angles the data covered, and a harmonic extrapolated over
the URDF limits (+-2 pi on a UR5) can be off by millimetres where the data (about 2 rad a
joint) put it within 0.02 mm. So a calibration keeps the calibrated range, the min..max of
each joint over the rows the fit kept (model.json ``calibrated_range``), and

* accuracy predictions are made over it by default (:func:`workspace_poses`);
* ``predict`` and ``compensate`` count the poses beyond it on a joint that carries a joint
  term (:func:`extrapolated_rows`), and refuse them with ``--strict``.

Units: rad, m for a prismatic joint (the model's joint units).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

if TYPE_CHECKING:
    from pathlib import Path

    from .calibrated_model import CalibratedModel
    from .kinematic_errors import ErrorModel

__all__ = ["Extrapolation", "JointRange", "WORKSPACES", "calibrated_range_of", "extrapolation",
           "extrapolated_rows", "term_joints", "workspace_poses"]

Array = NDArray[np.float64]

WORKSPACES = ("calibrated", "limits", "data")
"""The named workspaces of ``accuracy --calibration --workspace`` (else a pose file): uniform
within each joint's calibrated range, uniform within the URDF limits, or the poses the fit
kept (the data's own joint combinations; a calibration record's only)."""


@dataclass(frozen=True, eq=False)
class JointRange:
    """Per-joint interval [lower, upper] (n,), rad (m for a prismatic joint)."""

    lower: Array
    upper: Array

    @classmethod
    def of(cls, q_rad: Array) -> JointRange:
        """The range the poses ``q_rad`` (N, n) cover."""
        q = np.asarray(q_rad, float)
        if q.ndim != 2 or len(q) == 0:
            raise CalibrationError("a calibrated range needs at least one pose")
        return cls(q.min(axis=0), q.max(axis=0))

    def outside(self, q_rad: Array, tolerance: float = 1e-9) -> NDArray[np.bool_]:
        """(N, n) True where a joint of a pose is beyond the range."""
        q = np.asarray(q_rad, float)
        return np.asarray((q < self.lower - tolerance) | (q > self.upper + tolerance))

    def sample(self, n: int, seed: int = 0) -> Array:
        """``n`` poses uniform within the range (fixed seed)."""
        return np.random.default_rng([seed, 17]).uniform(self.lower, self.upper, size=(n, len(self.lower)))

    def to_json(self) -> dict[str, list[float]]:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist()}

    @classmethod
    def from_json(cls, content: Any, n_joints: int) -> JointRange:
        """The range of model.json's ``calibrated_range``; CalibrationError names what is wrong."""
        try:
            lower, upper = (np.array(content[k], float).reshape(n_joints) for k in ("lower", "upper"))
        except (TypeError, KeyError, ValueError) as err:
            raise CalibrationError(f"must be {{lower, upper}}, {n_joints} numbers each") from err
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower <= upper)):
            raise CalibrationError("must hold finite lower <= upper")
        return cls(lower, upper)


def term_joints(em: ErrorModel, identified: tuple[int, ...]) -> tuple[int, ...]:
    """The joints (0-based) that carry a fitted joint term (``joint3.sin1``: joint 2); a term
    acting on frames (a wrench-linear compliance) depends on every joint."""
    n_geometric = getattr(em, "n_geometric", em.n_parameters)
    frames = {em.layout[i].frame for i in identified if i >= n_geometric}
    if any(not f.startswith("joint") for f in frames):
        return tuple(range(em.n_joints))
    return tuple(sorted(int(f.removeprefix("joint")) - 1 for f in frames))


def extrapolated_rows(q_rad: Array, calibrated: JointRange, joints: tuple[int, ...]) -> NDArray[np.intp]:
    """Indices of the poses beyond the calibrated range on one of ``joints``."""
    beyond = calibrated.outside(q_rad)[:, list(joints)] if joints else np.zeros((len(q_rad), 0), bool)
    return np.flatnonzero(beyond.any(axis=1))


def workspace_poses(choice: str, calibrated: JointRange, em: ErrorModel, n: int = 500,
                    seed: int = 0) -> Array:
    """``n`` poses of the workspace ``choice``: uniform within the calibrated range or the
    URDF joint limits (:data:`WORKSPACES`)."""
    if choice == "calibrated":
        return calibrated.sample(n, seed)
    if choice == "limits":
        return em.random_configurations(n, seed=seed + 1)
    if choice == "data":
        raise CalibrationError("the workspace 'data' is the poses of a calibration record (accuracy "
                               "--calibration)")
    raise CalibrationError(f"the workspace is one of {', '.join(WORKSPACES)} or a pose file, not {choice!r}")


def calibrated_range_of(model: CalibratedModel, directory: Path) -> tuple[JointRange | None, str]:
    """(the calibrated range, where it comes from) of the calibration in ``directory``:
    model.json's; for a model.json before version 4, the range of poses.csv's kept rows;
    None when neither is there."""
    from .pose_table import POSES_FILE, read_pose_table

    if model.calibrated_range is not None:
        return model.calibrated_range, "model.json"
    try:
        poses = read_pose_table(directory / POSES_FILE, model.n_joints)
    except (OSError, CalibrationError):
        return None, "none: model.json has no calibrated range and poses.csv cannot be read"
    kept = poses.q_rad[~np.asarray(poses.outlier, bool)]
    return JointRange.of(kept), f"the {len(kept)} kept rows of poses.csv (model.json has no calibrated range)"


@dataclass(frozen=True, eq=False)
class Extrapolation:
    """The poses beyond the calibrated range of a joint that carries a joint term."""

    rows: NDArray[np.intp]
    """0-based indices of those poses."""
    joints: tuple[int, ...]
    """The joints (0-based) that carry a joint term."""
    source: str
    """Where the calibrated range comes from."""

    def message(self, n_poses: int, what: str = "poses") -> str:
        """One line: how many, on which joints, and what it means."""
        names = ", ".join(f"q{j + 1}" for j in self.joints)
        return (f"{len(self.rows)} of {n_poses} {what} beyond the calibrated range of a joint with a "
                f"joint term ({names}; range from {self.source}): the terms are extrapolated there")


def extrapolation(model: CalibratedModel, directory: Path, q_rad: Array) -> Extrapolation | None:
    """The poses of ``q_rad`` beyond the calibrated range of a term's joint (None: no joint
    terms, or no range known)."""
    joints = model.term_joints
    calibrated, source = calibrated_range_of(model, directory)
    if not joints or calibrated is None:
        return None
    return Extrapolation(extrapolated_rows(q_rad, calibrated, joints), joints, source)
