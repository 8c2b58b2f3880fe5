"""A robot's calibrations over time, for the report: read from a history database
(:mod:`identification.history`, opened read-only: the report never modifies it).

    trend = history_trend("cells.db", report_json_text, tolerance_mm=0.1)   # robot: the one it is of
    write_report("cal", history=trend)

Per calibration of the robot, oldest first: its held-out RMS (the chosen model's
cross-validated RMS; where there is none, only the fit's residual RMS) and its residual RMS.
Between each two consecutive calibrations, :func:`identification.history.diff`: the
tool-position change over their common workspace with its 1-sigma uncertainty u, and the
verdict against the tolerance, the numbers ``ta40-calib history DB --diff A B`` prints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..history import Drift, Entry, HistoryError, diff, entries, find_entry

__all__ = ["HistoryTrend", "history_trend"]


@dataclass(frozen=True)
class HistoryTrend:
    """The calibrations of one robot in a history database, and the drift between neighbours."""

    database: str
    robot: str
    entries: tuple[Entry, ...]
    """Oldest first."""
    drifts: tuple[Drift, ...]
    """``drifts[i]``: ``entries[i + 1]`` against ``entries[i]``."""
    tolerance_mm: float
    current: int | None
    """The id of the report's own calibration (its report.json is stored), or None."""


def history_trend(database: str | Path, report_json: str | None, robot: str | None = None,
                  tolerance_mm: float = 0.1) -> HistoryTrend:
    """The trend of ``robot`` in ``database``; by default the robot of the calibration whose
    report.json is the text ``report_json``. A :class:`~identification.history.HistoryError`
    (one line, naming the file) for a missing or foreign database, a calibration that is not
    in it when no ``robot`` is given, or a robot without calibrations."""
    current = None if report_json is None else find_entry(database, report_json)
    if robot is None:
        if current is None:
            raise HistoryError(database, "does not hold this calibration (its report.json): pass --robot ID, "
                                         "the arm whose history to draw")
        robot = current.robot
    listed = tuple(entries(database, robot))
    if not listed:
        raise HistoryError(database, f"has no calibrations of robot {robot!r} (ta40-calib history DB "
                                     "lists them)")
    drifts = tuple(diff(database, a.id, b.id, tolerance_mm) for a, b in zip(listed, listed[1:]))
    mine = current.id if current is not None and current.robot == robot else None
    return HistoryTrend(str(database), robot, listed, drifts, tolerance_mm, mine)
