"""Check every printed Appendix A entry against Pinocchio.

* ``X, Y, Z`` against the tool placement;
* ``J(r,c)`` against the tool's position Jacobian (LOCAL_WORLD_ALIGNED);
* ``Jid(r,c)`` against the sensitivity of the tool point to each generalized error.
  The sensitivity of the point p to the errors of frame k (nominal rotation R_k,
  origin o_k, from Pinocchio's frame placements) is R_k t + (R_k r) x (p - o_k): a
  translation column is R_k e_i, a rotation column is (R_k e_i) x (p - o_k).
  :func:`sensitivity_fd_error` checks these columns by central finite differences of
  the exactly perturbed model (:func:`ta40_pin.robot.ta40_from_dh`).

The appendix does not say which error each of its 42 columns is: :func:`column_map`
finds out by comparison. A printed column is matched to the sensitivity with which the
most of its 3 rows agree (then the smallest error), as an assignment so that no two
columns take the same error. Some sensitivities are identical (for instance frame 0's
z translation and frame 1's y translation: z0 = y1), and four are zero; such ties are
broken by the block structure found from the unambiguous columns: 6 columns a frame,
frames in order, the same error order within every frame.

All values in mm (positions, translation sensitivities are mm/mm) and mm/rad.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from . import appendix_a
from .generalized_errors import ERROR_NAMES
from .kinematics import frame_placements, tool_jacobians, tool_positions_m
from .robot import Robot, load_ta40, ta40_from_dh

__all__ = [
    "TOLERANCE_MM",
    "EntryCheck",
    "ColumnMatch",
    "Verification",
    "error_sensitivities",
    "sensitivity_fd_error",
    "column_map",
    "verify",
]

TOLERANCE_MM = 1e-9
"""An entry agrees when its largest difference over all configurations is below this."""

N_FRAMES = 7


@dataclass(frozen=True)
class EntryCheck:
    label: str
    agrees: bool
    max_abs_error: float


@dataclass(frozen=True)
class ColumnMatch:
    col: int
    frame: int
    error: str
    rows_agreeing: int
    tied: bool
    """True when another error has the same sensitivity here and the block order decided."""


@dataclass(frozen=True)
class Verification:
    n_configurations: int
    seed: int
    corrected: bool
    entries: tuple[EntryCheck, ...]
    column_map: tuple[ColumnMatch, ...]
    sensitivity_fd_max_error: float

    @property
    def disagreeing(self) -> list[EntryCheck]:
        return [e for e in self.entries if not e.agrees]

    def to_dict(self) -> dict:
        return {
            "n_configurations": self.n_configurations,
            "seed": self.seed,
            "corrected": self.corrected,
            "tolerance_mm": TOLERANCE_MM,
            "entries": [asdict(e) for e in self.entries],
            "column_map": [asdict(c) for c in self.column_map],
            "sensitivity_fd_max_error": self.sensitivity_fd_max_error,
        }


def error_sensitivities(robot: Robot, q_rad: ArrayLike, n_frames: int = N_FRAMES) -> NDArray[np.float64]:
    """d(tool point)/d(errors of frame0..frame{n_frames-1}): (N, 3, 6 * n_frames).

    Columns frame by frame in :data:`ERROR_NAMES` order; mm/mm and mm/rad.
    """
    p_mm = tool_positions_m(robot, q_rad) * 1e3
    out = np.empty(p_mm.shape[:-1] + (3, 6 * n_frames))
    for k in range(n_frames):
        placement = frame_placements(robot, q_rad, f"frame{k}")
        rotation, origin_mm = placement[..., :3, :3], placement[..., :3, 3] * 1e3
        lever_mm = p_mm - origin_mm
        for i in range(3):
            axis = rotation[..., :, i]
            out[..., :, 6 * k + i] = axis
            out[..., :, 6 * k + 3 + i] = np.cross(axis, lever_mm)
    return out


def sensitivity_fd_error(
    q_rad: ArrayLike, sensitivities: NDArray[np.float64], step: float = 1e-4
) -> float:
    """Largest gap between ``sensitivities`` and central differences of the exact model.

    Each of the 42 errors is stepped by +-``step`` (mm or rad) in a new perturbed
    TA-40 built from the DH table; the gap is reported in mm per unit error.
    """
    worst = 0.0
    for col in range(6 * N_FRAMES):
        errors = np.zeros((N_FRAMES, 6))
        errors.flat[col] = step
        plus = tool_positions_m(ta40_from_dh(errors_mm_rad=errors), q_rad)
        minus = tool_positions_m(ta40_from_dh(errors_mm_rad=-errors), q_rad)
        fd = (plus - minus) * 1e3 / (2 * step)
        worst = max(worst, float(np.abs(fd - sensitivities[..., col]).max()))
    return worst


def _column_costs(printed: NDArray[np.float64], sens: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                  NDArray[np.float64]]:
    """rows_agreeing[c, j] and a normalised error[c, j] for printed column c vs sensitivity j."""
    gap = np.abs(printed[:, :, :, None] - sens[:, :, None, :]).max(axis=0)  # (3, 42, 42)
    rows_agreeing = (gap < TOLERANCE_MM).sum(axis=0)
    scale = 1.0 + np.abs(sens).max(axis=(0, 1))
    return rows_agreeing, gap.max(axis=0) / scale


def column_map(printed: NDArray[np.float64], sens: NDArray[np.float64]) -> tuple[ColumnMatch, ...]:
    """Which generalized error each printed column of the identification Jacobian is."""
    n_cols = printed.shape[-1]
    rows_agreeing, norm_error = _column_costs(printed, sens)
    cost = (3 - rows_agreeing) + 1e-3 * np.minimum(norm_error, 1.0)
    _, first = linear_sum_assignment(cost)
    # A match is unique when no other sensitivity fits the printed column as well.
    best = cost.min(axis=1, keepdims=True)
    tied = np.isclose(cost, best, rtol=0, atol=1e-12).sum(axis=1) > 1
    unique = ~tied & (rows_agreeing[np.arange(n_cols), first] == 3)
    frame_votes = Counter((c // 6) - (first[c] // 6) for c in range(n_cols) if unique[c])
    slot_votes: list[Counter[int]] = [Counter() for _ in range(6)]
    for c in range(n_cols):
        if unique[c]:
            slot_votes[c % 6][first[c] % 6] += 1
    frame_shift = frame_votes.most_common(1)[0][0] if frame_votes else 0
    slot_error = [v.most_common(1)[0][0] if v else s for s, v in enumerate(slot_votes)]
    expected = np.array([6 * (c // 6 - frame_shift) + slot_error[c % 6] for c in range(n_cols)])
    tie_break = 1e-9 * (np.arange(sens.shape[-1])[None, :] != expected[:, None])
    _, final = linear_sum_assignment(cost + tie_break)
    return tuple(
        ColumnMatch(
            col=c + 1,
            frame=int(final[c] // 6),
            error=ERROR_NAMES[final[c] % 6],
            rows_agreeing=int(rows_agreeing[c, final[c]]),
            tied=bool(tied[c]),
        )
        for c in range(n_cols)
    )


def _check(label: str, closed: NDArray[np.float64], reference: NDArray[np.float64]) -> EntryCheck:
    err = float(np.abs(closed - reference).max())
    return EntryCheck(label, err < TOLERANCE_MM, err)


def verify(
    n_configurations: int = 1000,
    seed: int = 0,
    corrected: bool = False,
    check_fd: bool = True,
    robot: Robot | None = None,
) -> Verification:
    """Compare every Appendix A entry with Pinocchio at random configurations.

    Configurations are uniform over the joint limits of the bundled TA-40.
    ``corrected=True`` checks the corrected closed forms instead of the printed ones.
    """
    robot = robot or load_ta40()
    q = robot.random_configurations(n_configurations, seed)
    closed = appendix_a.closed_form_entries(q, corrected)
    entries = []
    position_mm = tool_positions_m(robot, q) * 1e3
    for i, label in enumerate("XYZ"):
        entries.append(_check(label, closed[label], position_mm[:, i]))
    jac_mm = tool_jacobians(robot, q, rows=3) * 1e3
    for r in range(3):
        for c in range(6):
            label = f"J({r + 1},{c + 1})"
            entries.append(_check(label, closed[label], jac_mm[:, r, c]))
    sens = error_sensitivities(robot, q)
    printed_jid = appendix_a.identification_jacobian(q, corrected)
    mapping = column_map(printed_jid, sens)
    for r in range(3):
        for m in mapping:
            label = f"Jid({r + 1},{m.col})"
            j = 6 * m.frame + ERROR_NAMES.index(m.error)
            entries.append(_check(label, closed[label], sens[:, r, j]))
    order = {label: k for k, label in enumerate(appendix_a.labels())}
    entries.sort(key=lambda e: order[e.label])
    fd_error = sensitivity_fd_error(q[:100], sens[:100]) if check_fd else float("nan")
    return Verification(n_configurations, seed, corrected, tuple(entries), mapping, fd_error)
