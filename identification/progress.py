"""Progress lines on stderr for long runs of the command line, from the library's log.

The library never prints: it logs what it is doing (loggers under ``identification``:
INFO for a stage, such as "fitting 25 parameters to 200000 poses", DEBUG for a solver
step). The command line attaches a :class:`ProgressHandler` for the duration of a
command (:func:`progress_on_stderr`), with this policy:

* nothing at all while the command has run for less than ``delay_s`` (2 s, or
  ``TA40_CALIB_PROGRESS_DELAY_S`` from the environment): a short run prints only its result;
* from then on every stage as one line, with the time since the command started; the
  stage under way when ``delay_s`` passes is printed then, not when the next one starts;
* solver steps at most one line per ``interval_s`` (5 s): a periodic line, never a flood.

``clock`` is injectable, so the policy is tested with a fake clock, not a slow run.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import TextIO

__all__ = ["ProgressHandler", "progress_on_stderr", "progress_delay_s", "DELAY_S", "INTERVAL_S"]

DELAY_S = 2.0
"""Runs shorter than this show no progress."""

DELAY_VARIABLE = "TA40_CALIB_PROGRESS_DELAY_S"
"""The environment variable that sets the delay in seconds instead of :data:`DELAY_S`
(``0``: a line for every stage from the start; a test of the lines need not run 2 s)."""

INTERVAL_S = 5.0
"""At most one solver-step line per this many seconds."""


class ProgressHandler(logging.Handler):
    """Writes ``prefix [elapsed s] message`` lines to ``stream`` under the policy above."""

    def __init__(self, stream: TextIO, prefix: str, start: float | None = None,
                 delay_s: float = DELAY_S, interval_s: float = INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__(logging.DEBUG)
        self.stream, self.prefix, self.clock = stream, prefix, clock
        self.delay_s, self.interval_s = delay_s, interval_s
        self.start = clock() if start is None else start
        self._pending: logging.LogRecord | None = None
        self._last_step = -float("inf")
        self.timer: threading.Timer | None = None

    def emit(self, record: logging.LogRecord) -> None:
        now = self.clock()
        if now - self.start < self.delay_s:
            if record.levelno >= logging.INFO:
                self._pending = record  # the stage under way, should the run get long
            return
        self._pending = None
        if record.levelno < logging.INFO:
            if now - self._last_step < self.interval_s:
                return
            self._last_step = now
        self._write(record, now)

    def flush_pending(self) -> None:
        """Print the stage under way if the run has lasted ``delay_s`` (the timer calls this)."""
        with self.lock or contextlib.nullcontext():
            now = self.clock()
            if self._pending is not None and now - self.start >= self.delay_s:
                self._write(self._pending, now)
                self._pending = None

    def idle(self) -> None:
        """No stage is under way any more (say, a command now waits for the user)."""
        with self.lock or contextlib.nullcontext():
            self._pending = None
            if self.timer is not None:
                self.timer.cancel()

    def _write(self, record: logging.LogRecord, now: float) -> None:
        try:
            self.stream.write(f"{self.prefix}: [{now - self.start:.1f} s] {record.getMessage()}\n")
            self.stream.flush()
        except Exception:  # a closed or broken stream must not stop the calibration
            self.handleError(record)


def progress_delay_s() -> float:
    """The delay before the first progress line: :data:`DELAY_VARIABLE` when it holds a
    number of seconds >= 0, else :data:`DELAY_S` (a malformed value must not stop a run)."""
    text = os.environ.get(DELAY_VARIABLE, "")
    try:
        value = float(text)
    except ValueError:
        return DELAY_S
    return value if value >= 0.0 and math.isfinite(value) else DELAY_S


def _is_terminal(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


@contextlib.contextmanager
def progress_on_stderr(prefix: str, start: float | None = None,
                       stream: TextIO | None = None) -> Iterator[ProgressHandler]:
    """Attach a :class:`ProgressHandler` to the ``identification`` logger for the block.

    ``start`` is when the command started (``time.monotonic()``; default: now). A timer
    prints the stage under way once :func:`progress_delay_s` have passed since then.

    Only a person watching a terminal needs progress: when ``stream`` is not a terminal (a
    script, a log file, a test capturing stderr) nothing is attached, unless the
    environment sets ``TA40_CALIB_PROGRESS=1``. So a slow run on a busy machine never adds
    a progress line before a one-line error that a script reads.
    """
    out = stream or sys.stderr
    handler = ProgressHandler(out, prefix, start, delay_s=progress_delay_s())
    if not (_is_terminal(out) or os.environ.get("TA40_CALIB_PROGRESS") == "1"):
        yield handler
        return
    logger = logging.getLogger("identification")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    handler.timer = threading.Timer(max(handler.start + handler.delay_s - time.monotonic(), 0.0),
                                    handler.flush_pending)
    handler.timer.daemon = True
    handler.timer.start()
    try:
        yield handler
    finally:
        handler.idle()
        logger.removeHandler(handler)
        logger.setLevel(level)
