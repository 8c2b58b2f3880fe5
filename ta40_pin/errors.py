"""The project's exception types.

Every error the library raises on bad input is a :class:`CalibrationError`, so a
caller (and the command line) can catch one root. Each subclass carries the data a
user needs to fix the problem and says it in its message.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager

__all__ = [
    "CalibrationError",
    "errors_about",
    "TooFewPosesError",
    "InputShapeError",
    "NonFiniteError",
    "ParameterError",
    "UnknownFrameError",
    "URDFError",
]


class CalibrationError(Exception):
    """Root of every error raised by ta40_pin and identification."""

    source: str | None = None
    """The file or data set the error is about, once known (:meth:`at`)."""

    def at(self, source: str) -> CalibrationError:
        """The same error (same class, same fields) with its message prefixed by ``source``.

        For a caller that knows which file a lower layer was working on: ``raise
        err.at(data.source) from err`` keeps what the error carries, where re-raising as a
        new base-class error would drop it.
        """
        located = type(self).__new__(type(self))  # no __init__: subclasses take other arguments
        located.__dict__.update(self.__dict__)
        located.args = (f"{source}: {self}",)
        located.source = source
        return located

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


@contextmanager
def errors_about(source: str) -> Iterator[None]:
    """Re-raise a :class:`CalibrationError` from the block as the same error about ``source``.

    For a caller that knows which file a lower layer is working on::

        with errors_about(data.source):
            check_pose_count(...)

    is ``except CalibrationError as err: raise err.at(data.source) from err`` (:meth:`CalibrationError.at`).

    Args:
        source: The file or data set the block works on, as its errors should name it.
    """
    try:
        yield
    except CalibrationError as err:
        raise err.at(source) from err


class InputShapeError(CalibrationError, ValueError):
    """An array does not have the shape the function needs."""

    def __init__(self, name: str, expected: str, got: tuple[int, ...]):
        self.name, self.expected, self.got = name, expected, tuple(got)
        super().__init__(f"{name} must have shape {expected}, got {self.got}")


class NonFiniteError(CalibrationError, ValueError):
    """An input holds NaN or infinity."""

    def __init__(self, name: str, index: tuple[int, ...]):
        self.name, self.index = name, tuple(int(i) for i in index)
        super().__init__(f"{name} holds a NaN or infinite value at index {self.index}")


class ParameterError(CalibrationError, ValueError):
    """An argument whose value is not allowed (a unit, a count, a limit)."""


class UnknownFrameError(CalibrationError, KeyError):
    """A frame name that the model does not have."""

    def __init__(self, frame: str, available: Iterable[str]):
        self.frame, self.available = frame, sorted(set(available))
        super().__init__(
            f"unknown frame {frame!r}; the model has: {', '.join(self.available)}"
        )


class URDFError(CalibrationError):
    """A URDF file that cannot be read or does not describe a usable chain."""

    def __init__(self, source: str, reason: str):
        self.source, self.reason = source, reason
        super().__init__(f"{source}: {reason}")


class TooFewPosesError(CalibrationError):
    """Fewer equations than parameters to identify."""

    def __init__(self, n_poses: int, n_parameters: int, rows: int):
        self.n_poses, self.n_parameters, self.rows = n_poses, n_parameters, rows
        super().__init__(
            f"{n_poses} poses give {rows * n_poses} equations for {n_parameters} identifiable "
            f"parameters: at least {n_parameters // rows + 1} poses are needed (several times "
            "more in practice)"
        )
