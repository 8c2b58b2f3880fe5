"""The ``ta40-calib`` command line.

It sits on top of both packages and is the only place that talks to people: one line
on a user error (exit status 2), never a traceback for bad input. Each command is one
module of this package with ``register(sub)`` (its subparser and options) and ``run(args)``;
:data:`COMMAND_MODULES` lists them in ``--help`` order, one line per command. The shared argument
types are in :mod:`identification.cli.args`, the printed summaries of a calibration and a
validation in :mod:`identification.cli.summaries`; no command imports this package. Heavy
modules are imported inside each ``run`` so that start-up stays short.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from types import ModuleType
from typing import NoReturn

from ta40_pin.errors import CalibrationError

__all__ = ["main", "COMMANDS", "READS_CALIBRATION"]

COMMAND_MODULES = ("verify", "simulate", "calibrate", "validate", "demo", "parameters", "axes", "report",
                   "view", "make_urdf", "export_dh", "compensate", "plan", "accuracy", "rehearse", "iso9283",
                   "predict", "detect", "import_bag", "history", "export_ros")
"""The command modules, in ``--help`` order: a new command is a module and a line here. Each
module's command is its name with ``-`` for ``_`` (``export_dh``: ``export-dh``)."""


def __getattr__(name: str) -> tuple[ModuleType, ...]:
    """``COMMANDS``, the command modules themselves, imported on first use: a command run
    imports its own module alone (issue 22)."""
    if name == "COMMANDS":
        return tuple(_command_module(module) for module in COMMAND_MODULES)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _command_module(module: str) -> ModuleType:
    return importlib.import_module(f".{module}", __name__)


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error in one line (as every other user error)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Version(argparse.Action):
    """--version: the installed package's version (pyproject.toml), read only when asked."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> NoReturn:
        from importlib.metadata import PackageNotFoundError, version

        try:
            installed = version("ta40-calib")
        except PackageNotFoundError:
            installed = "(not installed: run scripts/setup.sh)"
        print(f"ta40-calib {installed}")
        parser.exit(0)


def _parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The command line's parser: with only the subparser of the command ``argv`` starts with,
    if it names one (the others' options are never read, and their modules not imported);
    else with every command's, for ``--help``, no command or an unknown one. Its messages are
    the same either way: a subparser's usage and errors do not depend on its siblings."""
    parser = _Parser(
        prog="ta40-calib",
        description="Kinematic calibration of serial arms (TA-40 first) on Pinocchio.",
    )
    parser.add_argument("--version", action=_Version, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="one of these (ta40-calib COMMAND --help for its options):")
    named = _module_of(argv[0]) if argv else None
    for module in COMMAND_MODULES if named is None else (named,):
        _command_module(module).register(sub)
    _accept_modified_args(sub)
    return parser


def _module_of(word: str) -> str | None:
    """The module of the command ``word`` names, or None (an option, an unknown command)."""
    module = word.replace("-", "_")
    return module if module in COMMAND_MODULES and "_" not in word else None


def _one_line_warning(command: str) -> Callable[..., None]:
    """``warnings.showwarning`` for the command line: a library warning that got this far
    (numpy's RuntimeWarning on a hostile input, say) is one line, without its source line."""
    def show(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
        print(f"ta40-calib {command}: warning: {category.__name__}: {message}", file=sys.stderr)

    return show


READS_CALIBRATION = ("report", "view", "validate", "predict", "accuracy", "compensate", "iso9283",
                     "export-dh", "axes", "export-ros")
"""The commands that read a calibration directory: each checks it (identification.integrity)."""


def _accept_modified_args(sub: argparse._SubParsersAction) -> None:
    """``--accept-modified`` on every command that reads a calibration directory (one name
    for all: ``--force`` is the replacement of an output). Spelled here rather than imported
    from identification.integrity (its ACCEPT_MODIFIED, in the messages), so that building the
    parser loads no numpy; test_calibration_directory runs every command with it."""
    for name in READS_CALIBRATION:
        if name not in sub.choices:  # a parser for another command alone
            continue
        sub.choices[name].add_argument(
            "--accept-modified", action="store_true",
            help="use a calibration directory whose files differ from the hashes its report.json records "
                 "(edited, replaced or deleted since calibrate), with a warning for each")


@contextlib.contextmanager
def _warnings_on_stderr(command: str) -> Iterator[None]:
    """The library's warnings (logged, level WARNING) as ``ta40-calib CMD: warning: ...`` lines,
    each once (a directory read twice warns once)."""
    seen: set[str] = set()

    def first_time(record: logging.LogRecord) -> bool:
        message = record.getMessage()
        new = message not in seen
        seen.add(message)
        return new

    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(logging.WARNING)
    handler.addFilter(first_time)
    handler.setFormatter(logging.Formatter(f"ta40-calib {command}: warning: %(message)s"))
    logger = logging.getLogger("identification")
    logger.addHandler(handler)
    try:
        yield
    finally:
        logger.removeHandler(handler)


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8
"""glibc's ``mallopt`` parameters (malloc.h)."""
KEEP_FREED_BYTES = 128 * 2**20
"""Freed memory the allocator keeps for the next allocations instead of returning it."""
HEAP_BELOW_BYTES = 32 * 2**20
"""Blocks below this size come from that kept memory, not from pages mapped for each (glibc's
default largest on a 64-bit machine; 128 MB, which takes the 100,000-pose Jacobians in too,
saved no more faults)."""
ARENAS = 1
"""Heaps of the allocator: the residual GP's fold threads take their arrays from the main one,
and the memory they free is kept there for the next arrays, not in a heap per thread."""
USER_VARIABLES = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "GLIBC_TUNABLES")
"""The allocator's thresholds a user may have set (``GLIBC_TUNABLES`` holds any of its settings):
then neither threshold is set here."""
USER_ARENAS = "MALLOC_ARENA_MAX"
"""The user's number of heaps (containers often set it): then :data:`ARENAS` is not set."""


def _keep_freed_memory() -> None:
    """glibc's allocator keeps up to :data:`KEEP_FREED_BYTES` of freed memory and serves blocks
    below :data:`HEAP_BELOW_BYTES` from it, in one heap (:data:`ARENAS`), instead of returning
    each freed megabyte to the system and faulting it back in, zeroed, at the next allocation:
    those page faults were a sixth of a default calibration's CPU (issue 22: the residual GP's
    marginal likelihood makes a dozen arrays of a megabyte at each of its 250 steps). With 4 MB
    and 32 MB, and a heap per thread, 100,000 poses still took 180,000 page faults (0.65 s of
    system time: the fold threads' 32 MB kernels, the robust fit's 2-7 MB per-pose arrays);
    with these, 63,000 (0.3 s), the peak memory 370 MB instead of 342. Numbers are unchanged;
    the memory a process keeps grows by what it freed last, up to that bound. As the BLAS
    variables: the thresholds not where the user set one of :data:`USER_VARIABLES`, the heaps
    not where :data:`USER_ARENAS` or ``GLIBC_TUNABLES`` is set; nothing without glibc."""
    thresholds = not set(USER_VARIABLES) & set(os.environ)
    arenas = not {USER_ARENAS, "GLIBC_TUNABLES"} & set(os.environ)
    if sys.platform != "linux" or not (thresholds or arenas):
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.gnu_get_libc_version  # noqa: B018  glibc's alone: another C library's mallopt differs
    except (OSError, AttributeError):
        return
    if thresholds:
        libc.mallopt(M_TRIM_THRESHOLD, KEEP_FREED_BYTES)
        libc.mallopt(M_MMAP_THRESHOLD, HEAP_BELOW_BYTES)
    if arenas:
        libc.mallopt(M_ARENA_MAX, ARENAS)


BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""The thread counts of the BLAS and OpenMP pools, read when numpy (or scipy) loads them."""


def main(argv: list[str] | None = None) -> int:
    # The linear algebra here is small (a few thousand rows, a few dozen columns): BLAS
    # threads only add overhead, several-fold on a busy machine. Set before numpy loads;
    # a variable the user set wins.
    blas_loaded = "numpy" in sys.modules  # called from Python (the tests): its pools are as they are
    for var in BLAS_VARIABLES:
        os.environ.setdefault(var, "1")
    if not blas_loaded and all(os.environ[var] == "1" for var in BLAS_VARIABLES):
        from ..threads import pools_started_single_threaded

        pools_started_single_threaded()
    _keep_freed_memory()
    started = time.monotonic()
    argv = sys.argv[1:] if argv is None else argv
    args = _parser(argv).parse_args(argv)
    from ..outputs import terminate_as_interrupt
    from ..progress import progress_on_stderr
    from ..spelling import command_line_spelling

    try:
        # SIGTERM cleans up like Ctrl-C; progress on stderr once a run lasts 2 s
        with (terminate_as_interrupt(), command_line_spelling(), warnings.catch_warnings(),
              _warnings_on_stderr(args.command),
              progress_on_stderr(f"ta40-calib {args.command}", started) as progress):
            warnings.showwarning = _one_line_warning(args.command)
            args.progress = progress
            return args.run(args)
    except CalibrationError as err:
        print(f"ta40-calib {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ta40-calib {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a program that stopped reading (| head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as err:  # a bug, not bad input: still one line, the traceback on request
        if os.environ.get("TA40_CALIB_DEBUG"):
            raise
        print(f"ta40-calib {args.command}: internal error: {err.__class__.__name__}: {err} "
              "(set TA40_CALIB_DEBUG=1 to see the traceback)", file=sys.stderr)
        return 1


