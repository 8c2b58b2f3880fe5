"""Answers kept for the last calibration record asked about.

A calibration record is a value (a frozen dataclass that no code changes): the same record
asks the same question, the same answer. The report asks several of them more than once
(its figure and its page the same accuracy prediction; the ISO 9283 section the complete
model twice), and each costs tenths of a second: the last record's answers are kept, by
question, and dropped as soon as another record is asked about.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["last_record_answer"]

T = TypeVar("T")

_record: list[CalibrationRecord] = []
_answers: dict[str, Any] = {}


def last_record_answer(record: CalibrationRecord, question: str, compute: Callable[[], T]) -> T:
    """``compute()``, or its kept answer if ``record`` is the last record asked about and
    ``question`` was asked of it (an error is not kept: asked again, it is computed again)."""
    if not _record or _record[0] is not record:
        _record[:] = [record]
        _answers.clear()
    if question not in _answers:
        _answers[question] = compute()
    return _answers[question]  # type: ignore[no-any-return]
