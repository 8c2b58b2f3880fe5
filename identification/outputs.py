"""Output locations: checked before any work, written whole or not at all, and never
replacing what this tool did not write.

* :func:`check_output_dir` (and :func:`check_output_file` for one-file outputs) refuse,
  before anything is read or fitted, an output that could not be written (under a
  regular file, in a read-only directory) or must not be replaced.
* ``force`` replaces only a directory that holds a previous output of ta40-calib,
  recognised by its marker file and by holding nothing but what that command writes
  (:data:`OUTPUT_KINDS`). A directory that holds an input of the command, the current
  directory (or one of its parents), a regular file, a symbolic link, or a directory
  holding anything else is never replaced.
* Every output, a file or a directory, is refused when it is a symbolic link, a device,
  a FIFO or a socket (a rename would replace ``/dev/null``), an input of the command or
  inside an input directory (the calibration directory a command reads), or inside the
  package's own files (:func:`bundled_directories`: ``urdf/ta40.urdf`` feeds every default
  command). A one-file output that exists is replaced only with ``force``, and only a
  regular file: :func:`write_output_file` checks and writes it, the one way the commands
  write a file.
* :func:`atomic_output_dir` writes everything into a hidden temporary directory beside
  the target, ``.NAME.tmp-PID-XXXX``, renamed into place only when all files are
  written. An error, Ctrl-C, SIGTERM or SIGHUP on the way removes it and leaves the
  target as it was; one that a kill -9 left behind is removed by the next run that
  writes the same target, once the process named by its PID is gone.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import signal
import stat
import sys
import tempfile
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from ta40_pin.errors import CalibrationError

from .spelling import option, output_option, pass_option

__all__ = [
    "OUTPUT_KINDS",
    "OutputExistsError",
    "OutputKind",
    "OutputLocationError",
    "Terminated",
    "atomic_output_dir",
    "bundled_directories",
    "check_output_dir",
    "check_output_file",
    "interrupt_answered",
    "recognise_output",
    "remove_stale_temporaries",
    "signals_held",
    "terminate_as_interrupt",
    "write_output_file",
]

log = logging.getLogger(__name__)


class OutputExistsError(CalibrationError):
    """The output directory exists (a previous output of this tool) and ``force`` is off."""

    def __init__(self, path: Path):
        self.path = path
        super().__init__(f"{path} already exists: choose another {output_option()} or "
                         f"{pass_option('force')} to replace it")


class OutputLocationError(CalibrationError):
    """An output location that cannot be written, or must not be replaced.

    ``in_the_way`` names what is there (files of the directory, the input it holds),
    ``reason`` says why the location is refused.
    """

    def __init__(self, path: Path, reason: str, in_the_way: tuple[str, ...] = ()):
        self.path, self.reason, self.in_the_way = Path(path), reason, tuple(in_the_way)
        super().__init__(f"{path} {reason}")


@dataclass(frozen=True)
class OutputKind:
    """What one command writes into its output directory, to recognise it later."""

    command: str
    marker: str | None
    """The file every such directory holds (None: recognised by its directories alone)."""
    marker_keys: tuple[str, ...] = ()
    """Keys the marker must hold at its top level, when it is JSON."""
    files: frozenset[str] = frozenset()
    """The other files it may hold."""
    directories: Mapping[str, str] = field(default_factory=dict)
    """Sub-directories it may hold, each itself an output of the named kind."""
    patterns: tuple[str, ...] = ()
    """Regular expressions of the other files it may hold, when their names are numbered."""


OUTPUT_KINDS: dict[str, OutputKind] = {
    "calibrate": OutputKind(
        "calibrate", "report.json", ("robot", "estimates", "identifiable_parameters"),
        frozenset({"calibrated.urdf", "nominal.urdf", "poses.csv", "model.json",
                   "scene.html", "ta40_calibrated_dh.urdf", "camera_info.yaml"}),  # scene.html: `view`
        {"report": "report"},  # `report DIR`
    ),
    "simulate": OutputKind(
        "simulate", "truth.json", ("true_errors", "seed", "noise_mm"),
        frozenset({"calibration.csv", "heldout.csv"}),
    ),
    "simulate images": OutputKind(  # identification.images.simulated: simulate --images
        "simulate", "truth.json", ("true_errors", "seed", "noise_mm", "board_in_tool"),
        frozenset({"images.csv", "heldout_images.csv", "target.txt", "render.json"}),
        patterns=(r"image_\d{4,}\.png", r"heldout_\d{4,}\.png")),
    "report": OutputKind(  # identification.report: PAGE, FIGURES, SCENE, HISTORY_FIGURE
        "report", "report.html", (),
        frozenset({"scene.html", "errors_histogram.svg", "errors_per_pose.svg", "estimates.svg",
                   "singular_values.svg", "expected_error_map.svg", "history_trend.svg",
                   # the PNGs of reports before the SVG figures (so --force replaces those too)
                   "errors_histogram.png", "errors_per_pose.png", "estimates.png",
                   "singular_values.png", "expected_error_map.png", "history_trend.png"}),
    ),
    "demo": OutputKind("demo", None, directories={"data": "simulate", "calibration": "calibrate"}),
    "export-ros": OutputKind(  # identification.ros_export
        "export-ros", "export.json", ("schema", "calibration"), frozenset({"README.md"}),
        {"urdf": "export-ros urdf", "config": "export-ros config"},
    ),
    "import-bag images": OutputKind(  # identification.bag_images
        "import-bag", "import.json", ("schema", "images"), frozenset({"images.csv", "camera_info.yaml"}),
        patterns=(r"image_\d{4,}\.png",)),
    "export-ros urdf": OutputKind("export-ros", "calibrated.urdf"),
    "export-ros config": OutputKind("export-ros", "kinematics.yaml"),
    "detect": OutputKind("detect", "target.json", ("points", "image_size", "images"),
                         frozenset({"pixels.csv"})),
    "render": OutputKind("render", "render.json", ("target", "camera", "images"),  # identification.images
                         frozenset({"images.csv"}), patterns=(r"image_\d{4,}\.png",)),
}
"""Every kind of output directory ta40-calib writes, by the command that writes it."""


def _temporary_name(name: str) -> re.Pattern[str]:
    """Names of the temporaries of target ``name``: ``.NAME.tmp-PID-XXXX``, ``.NAME.old-PID-XXXX``."""
    return re.compile(rf"\.{re.escape(name)}\.(?:tmp|old)-(?P<pid>\d+)-")


def _is_own_temporary(entry: str, members: Iterable[str]) -> bool:
    """A hidden temporary this tool makes for one of ``members`` (a directory or a file)."""
    return any(_temporary_name(m).match(entry) or re.fullmatch(rf"\.{re.escape(m)}\.\w+\.tmp", entry)
               for m in members)


def _marked(path: Path, kind: OutputKind) -> bool:
    if kind.marker is None or not (path / kind.marker).is_file():
        return False
    if not kind.marker_keys:
        return True
    try:
        content = json.loads((path / kind.marker).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(content, dict) and all(key in content for key in kind.marker_keys)


def _foreign(path: Path, kind: OutputKind) -> list[str] | None:
    """Entries of ``path`` that ``kind`` does not write, or None if ``path`` is not of that kind."""
    entries = sorted(os.listdir(path))
    if kind.marker is None:
        if not any(d in entries for d in kind.directories):
            return None
    elif not _marked(path, kind):
        return None
    members = {*kind.files, *kind.directories, *([kind.marker] if kind.marker else [])}
    foreign = []
    for entry in entries:
        full = path / entry
        if entry == kind.marker:
            continue
        if entry in kind.directories:
            ok = not full.is_symlink() and full.is_dir() and \
                _foreign(full, OUTPUT_KINDS[kind.directories[entry]]) == []
        elif entry in kind.files or any(re.fullmatch(p, entry) for p in kind.patterns):
            ok = not full.is_symlink() and full.is_file()
        else:
            ok = _is_own_temporary(entry, members)
        if not ok:
            foreign.append(entry + ("/" if full.is_dir() else ""))
    return foreign


def recognise_output(path: str | Path) -> OutputKind | None:
    """The kind of ta40-calib output directory ``path`` is, or None if it holds anything else."""
    path = Path(path)
    if path.is_symlink() or not path.is_dir():
        return None
    for kind in OUTPUT_KINDS.values():
        if _foreign(path, kind) == []:
            return kind
    return None


def _what_is_in(path: Path) -> tuple[str, ...]:
    """What keeps ``path`` from being recognised: the foreign entries of the kind it is
    closest to (its marker is there), else all its entries."""
    for kind in OUTPUT_KINDS.values():
        foreign = _foreign(path, kind)
        if foreign:
            return tuple(foreign)
    return tuple(e + ("/" if (path / e).is_dir() else "") for e in sorted(os.listdir(path)))


def _listed(names: tuple[str, ...], most: int = 5) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _check_parent(path: Path) -> None:
    """The nearest existing directory above ``path`` is a directory this process can write."""
    ancestor = Path(os.path.abspath(path)).parent
    while not (ancestor.exists() or ancestor.is_symlink()):
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputLocationError(path, f"cannot be created: {ancestor} is a file, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputLocationError(path, f"cannot be created: {ancestor} is not writable "
                                  "(permission denied or a read-only file system)")
    try:  # access(2) does not know everything (root in /sys, some network file systems)
        os.rmdir(tempfile.mkdtemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=ancestor))
    except OSError as err:
        raise OutputLocationError(path, f"cannot be created: cannot write in {ancestor} "
                                  f"({err.strerror})") from err


def _inputs_inside(path: Path, inputs: Iterable[str | Path]) -> tuple[str, ...]:
    """The inputs that are ``path`` itself or lie below it (resolved paths compared)."""
    target = path.resolve()
    inside = []
    for item in inputs:
        if item is None or not Path(item).exists():  # "<memory>", "<urdf text>": no file
            continue
        resolved = Path(item).resolve()
        if resolved == target or target in resolved.parents:
            inside.append(str(item))
    return tuple(inside)


SPECIAL_FILES = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                 (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


def bundled_directories() -> tuple[Path, ...]:
    """The package's own files, never an output: the two packages and the repository's
    ``urdf/`` and ``data/`` beside them (where ``ta40_pin.urdf_gen.TA40_URDF_PATH`` lies)."""
    import ta40_pin

    robot = Path(ta40_pin.__file__).resolve().parent
    return (robot, Path(__file__).resolve().parent, robot.parent / "urdf", robot.parent / "data")


def _within(path: Path, directory: Path) -> bool:
    return path == directory or directory in path.parents


def _refuse_protected(path: Path, inputs: Iterable[str | Path], own: Iterable[str | Path] = ()) -> None:
    """Refuse an output that is a link, a device, a FIFO or a socket, an input of the command
    or inside an input directory, or inside the package (unless it is one of ``own``)."""
    if path.is_symlink():
        raise OutputLocationError(path, "is a symbolic link: ta40-calib never writes through one or "
                                  f"replaces it; choose another {output_option()}")
    mode = path.stat().st_mode if path.exists() else 0
    for is_kind, kind in SPECIAL_FILES:
        if is_kind(mode):
            raise OutputLocationError(path, f"is {kind}, not a regular file: ta40-calib writes regular "
                                      f"files only; choose another {output_option()}")
    target = path.resolve()
    for item in inputs:
        if item is not None and Path(item).exists() and _within(target, Path(item).resolve()):
            where = "is" if target == Path(item).resolve() else f"is inside {item}, which is"
            raise OutputLocationError(path, f"{where} an input of this command: it is never written; "
                                      f"choose another {output_option()}", (str(item),))
    if any(target == Path(o).resolve() for o in own):
        return
    for directory in bundled_directories():
        if _within(target, directory):
            raise OutputLocationError(path, f"is inside {directory}, the files of the ta40-calib package: "
                                      f"they are never written; choose another {output_option()}")


def check_output_dir(out: str | Path, force: bool = False, inputs: Iterable[str | Path] = ()) -> Path:
    """Refuse an output directory that cannot or must not be written; return it as a Path.

    Called before any work, and again when the output is written. ``inputs`` are the
    files the command reads: a directory holding one of them is never replaced. Stale
    temporaries of earlier killed runs for the same target are removed on the way.
    """
    out = Path(out)
    inputs = tuple(inputs)
    _refuse_protected(out, inputs)
    if out.exists():
        if not out.is_dir():
            raise OutputLocationError(out, "is a file, not a directory: it is never replaced; "
                                      f"choose another {output_option()}")
        cwd = Path.cwd().resolve()
        if out.resolve() == cwd or out.resolve() in cwd.parents:
            raise OutputLocationError(out, "is the current directory or holds it: it is never "
                                      f"replaced; choose another {output_option()}")
        held = _inputs_inside(out, inputs)
        if held:
            raise OutputLocationError(out, f"holds {_listed(held)}, an input of this command: it is "
                                      f"never replaced; choose another {output_option()}", held)
        if recognise_output(out) is None and os.listdir(out):
            foreign = _what_is_in(out)
            raise OutputLocationError(
                out, f"already exists and holds files ta40-calib did not write ({_listed(foreign)}): "
                f"{option('force')} replaces only a previous output of ta40-calib; choose another "
                f"{output_option()}", foreign)
        if not force:
            raise OutputExistsError(out)
    _check_parent(out)
    remove_stale_temporaries(out)
    return out


def check_output_file(path: str | Path, inputs: Iterable[str | Path] = (), force: bool = False,
                      own: Iterable[str | Path] = ()) -> Path:
    """Refuse a one-file output (``predict --out``, ``plan --out``) that must not be written.

    ``inputs`` are the files and directories the command reads: the output is none of them
    and lies inside none. An existing regular file is replaced only with ``force``, or when
    it is one of ``own``: the command's own default file, rewritten each run (``view``'s
    ``DIR/scene.html``, ``make-urdf``'s bundled URDF, which may also lie in the package).
    Directories, links, devices, FIFOs and sockets never are.
    """
    path = Path(path)
    own = tuple(own)
    _refuse_protected(path, inputs, own)
    if path.is_dir():
        raise OutputLocationError(path, "is a directory: give the path of a file")
    if path.exists() and not force and not any(path.resolve() == Path(o).resolve() for o in own):
        raise OutputExistsError(path)
    _check_parent(path)
    return path


def write_output_file(path: str | Path, text: str, inputs: Iterable[str | Path] = (), force: bool = False,
                      own: Iterable[str | Path] = ()) -> Path:
    """Write a one-file output whole (a temporary file beside it, renamed), once
    :func:`check_output_file` accepts it again: nothing came into its place since the
    command started. The one way the commands write a file."""
    from ta40_pin.files import write_text_atomic

    return write_text_atomic(check_output_file(path, inputs, force, own), text)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temporaries(out: str | Path) -> list[Path]:
    """Remove the temporaries of ``out`` left by runs that were killed; return them.

    They are named after their process (``.NAME.tmp-PID-XXXX``); one whose process
    still runs, or that is this one, is left alone.
    """
    out = Path(out)
    parent = out.parent
    if os.name == "nt" or not parent.is_dir():  # os.kill(pid, 0) would end the process on Windows
        return []
    pattern = _temporary_name(out.name)
    removed = []
    for entry in sorted(os.listdir(parent)):
        match = pattern.match(entry)
        if match is None or int(match["pid"]) == os.getpid() or _alive(int(match["pid"])):
            continue
        stale = parent / entry
        shutil.rmtree(stale, ignore_errors=True)
        log.info("removed %s, left by process %s that no longer runs", stale, match["pid"])
        removed.append(stale)
    return removed


INTERRUPTING_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
"""Signals that end a run as Ctrl-C does (SIGHUP: the terminal closed)."""

REDELIVER_S = 0.5
"""How long after an interrupt it is raised again, and again, until its cleanup has begun."""


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Ctrl-C, the :data:`INTERRUPTING_SIGNALS` and the redelivering alarm are held (noted, not
    lost) through the block and raised again after it, to their own handlers: for steps that
    must not stop halfway, such as the two renames that replace an output by its new version
    (stopped between them, the old one was set aside and the new one removed: neither left).
    Python handles signals in its main thread whichever thread the system gave them to, so
    they are held by handlers, not by a thread's signal mask. Outside the main thread (no
    handler can be set there) the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {}
    for sig in (signal.SIGINT, signal.SIGALRM, *INTERRUPTING_SIGNALS):
        if signal.getsignal(sig) is not None:  # None: a handler set from C, which cannot be restored
            previous[sig] = signal.signal(sig, lambda signum, frame: arrived.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(arrived):
            signal.raise_signal(sig)


class Terminated(KeyboardInterrupt):
    """A Ctrl-C, SIGTERM or SIGHUP, raised as a KeyboardInterrupt (every ``except
    KeyboardInterrupt`` cleans up after it) of its own class. CPython 3.11 marks the process as
    ended by an unhandled Ctrl-C when a plain KeyboardInterrupt leaves an ``exec`` of a string
    (dataclasses build their methods so: a signal during a lazy import), even one caught later,
    and the process then ended by SIGINT (status -2), not 130, after its message. The mark is
    set for that exact class only."""


_received: list[int] = []
"""The interrupting signal received and not yet answered: the process's own signal state."""
_alarm_before: list[Any] = []
"""SIGALRM's handler before the first interrupt took it over (:func:`_raise_again`): a
caller's own timer is left alone until an interrupt ends the run."""


def _interrupt(signum: int, frame: FrameType | None) -> NoReturn:
    if not _received:
        _received.append(signum)
    if hasattr(signal, "setitimer"):  # not on Windows
        if not _alarm_before:
            _alarm_before.append(signal.signal(signal.SIGALRM, _raise_again))
        signal.setitimer(signal.ITIMER_REAL, REDELIVER_S)  # see _raise_again
    raise Terminated(f"signal {signum}")


def _raise_again(signum: int, frame: FrameType | None) -> None:
    """SIGALRM after an interrupt: raise it again unless its cleanup has begun (a
    KeyboardInterrupt is being handled, or is the context of the exception being handled: a
    cleanup's own ``except OSError``). A compiled module may swallow an exception raised
    while it runs Python code: numpy.random's first import clears one raised in abc.register,
    and the run then went on to its end, deaf to the signal (CI: a 'demo' ignored SIGTERM)."""
    handled = sys.exc_info()[1]
    while handled is not None and not isinstance(handled, KeyboardInterrupt):
        handled = handled.__context__
    if _received and handled is None:
        _interrupt(_received[0], frame)


def _end_redelivery() -> None:
    """No interrupt raised again: the timer of :func:`_interrupt` stopped and SIGALRM's handler
    given back."""
    _received.clear()
    if _alarm_before:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, _alarm_before.pop())


def interrupt_answered() -> None:
    """For code that takes an interrupt as its normal end (``view``'s Ctrl-C stops its server):
    the interrupt is not raised again (:func:`_raise_again`) while that code finishes."""
    _end_redelivery()


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Turn Ctrl-C, SIGTERM and SIGHUP into KeyboardInterrupt (:class:`Terminated`) for the
    duration, so cleanup code runs; one that some code swallowed is raised again every
    :data:`REDELIVER_S` until its cleanup begins.

    A signal the process was started with ignored stays ignored, as Python leaves an
    ignored SIGINT: ``nohup ta40-calib calibrate ...`` keeps running when the terminal
    closes (SIGHUP), and a background job of a script ignores SIGINT.
    """
    previous = {}
    try:
        for sig in (signal.SIGINT, *INTERRUPTING_SIGNALS):
            if signal.getsignal(sig) != signal.SIG_IGN:
                previous[sig] = signal.signal(sig, _interrupt)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    outermost = _interrupt not in previous.values()
    try:
        yield
    finally:
        if outermost:
            _end_redelivery()
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def atomic_output_dir(
    out: str | Path, force: bool = False, inputs: Iterable[str | Path] = ()
) -> Iterator[Path]:
    """Yield a temporary directory that becomes ``out`` when the block succeeds.

    ``out`` is checked by :func:`check_output_dir` first (``force``, ``inputs``) and
    once more just before it is replaced.
    """
    from ta40_pin.files import parents_made_for

    inputs = tuple(inputs)
    out = check_output_dir(out, force, inputs)
    with parents_made_for(out):  # a run that writes nothing leaves no new parent either
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it 0700; the result is an ordinary directory
        try:
            with terminate_as_interrupt():
                yield tmp
                if out.exists() or out.is_symlink():
                    check_output_dir(out, force, inputs)  # nothing new appeared in the meantime
                    with signals_held():  # the old output set aside, the new one in its place
                        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
                        out.rename(old / out.name)
                        tmp.rename(out)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    tmp.rename(out)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
