"""How a message spells what it names: one of its caller's options (``--force`` on the
command line, ``force=True`` in Python), and a count (:func:`plural`: "1 row", "2 rows").

A library message says what to do ("pass force=True to replace it"). The option is the
same for both callers, its spelling is not: the API's keyword by default, the command
line's flag inside :func:`command_line_spelling`, which the command line enters around
each command.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextvars import ContextVar

__all__ = ["command_line_spelling", "drop_option", "option", "output_option", "output_named", "pass_option",
           "plural"]

_ON_COMMAND_LINE: ContextVar[bool] = ContextVar("on_command_line", default=False)
_OUTPUT_FLAG: ContextVar[str] = ContextVar("output_flag", default="--out")


@contextlib.contextmanager
def command_line_spelling() -> Iterator[None]:
    """Messages raised in this block name options as the command line's flags."""
    token = _ON_COMMAND_LINE.set(True)
    try:
        yield
    finally:
        _ON_COMMAND_LINE.reset(token)


def option(name: str) -> str:
    """A boolean option turned on, as the caller spells it: ``--axis-tolerance`` or
    ``axis_tolerance=True``."""
    return "--" + name.replace("_", "-") if _ON_COMMAND_LINE.get() else f"{name}=True"


def pass_option(name: str) -> str:
    """'pass --force' or 'pass force=True'."""
    return f"pass {option(name)}"


def drop_option(name: str) -> str:
    """'drop --strict' or 'pass strict=False'."""
    return f"drop --{name.replace('_', '-')}" if _ON_COMMAND_LINE.get() else f"pass {name}=False"


def output_option() -> str:
    """What names the output: the command line's ``--out`` (or the flag :func:`output_named`
    set), the API's path."""
    return _OUTPUT_FLAG.get() if _ON_COMMAND_LINE.get() else "output path"


@contextlib.contextmanager
def output_named(flag: str) -> Iterator[None]:
    """Messages raised in this block name the output as ``flag`` on the command line (a
    command whose output option is not ``--out``: ``simulate --images``)."""
    token = _OUTPUT_FLAG.set(flag)
    try:
        yield
    finally:
        _OUTPUT_FLAG.reset(token)


def plural(count: int, word: str, words: str | None = None) -> str:
    """'1 row', '2 rows', '0 rows'; ``words`` for a plural that is not ``word`` + 's'."""
    return f"{count} {word if count == 1 else words or word + 's'}"
