"""Worker processes that never outlive an interrupt: :func:`process_pool`.

``concurrent.futures.ProcessPoolExecutor`` used as a ``with`` block waits, on the way out
of an exception, for every task queued: a Ctrl-C printed "interrupted" and the command went
on for minutes, and after a SIGTERM its workers ran on as orphans. The pool here cancels
the queued tasks and terminates its workers at once on any exception (KeyboardInterrupt
included: the command line turns SIGTERM and SIGHUP into it,
:func:`identification.outputs.terminate_as_interrupt`). Its workers ignore SIGINT, which a
Ctrl-C at a terminal sends to the whole process group (the main process answers it by
ending them), and take SIGTERM at its default, not the handler a forked worker inherits.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.context import BaseContext

__all__ = ["process_pool"]

JOIN_TIMEOUT_S = 1.0
"""How long each terminated worker is waited for."""

MANAGER_TIMEOUT_S = 5.0
"""How long the pool's manager thread is waited for once its workers are ended."""


def _start(initializer: Callable[[], None] | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if initializer is not None:
        initializer()


def _quiet_manager(previous: Callable[[threading.ExceptHookArgs], object]
                   ) -> Callable[[threading.ExceptHookArgs], object]:
    """A thread excepthook that drops the pipe errors (EBADF, EOF) of a killed pool's manager
    thread, which reads its workers' pipes after they are gone (seen once in CI: 'OSError:
    [Errno 9] Bad file descriptor' after 'interrupted; nothing was written'), and passes on the rest."""
    def hook(args: threading.ExceptHookArgs) -> object:
        manager = type(args.thread).__name__ == "_ExecutorManagerThread"
        if manager and isinstance(args.exc_value, (OSError, EOFError)):
            return None
        return previous(args)
    return hook


def _end_at_once(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued tasks, end the workers now, and wait (bounded) for the manager thread
    to close its pipes. Not waited for, it raced the interpreter's exit: ``concurrent.futures``
    wakes every manager thread at exit without the pool's lock, and wrote to a pipe the thread
    was closing (CI: 'Exception ignored in: <module 'threading'> ... OSError: [Errno 9] Bad
    file descriptor' after 'interrupted; nothing was written')."""
    threading.excepthook = _quiet_manager(threading.excepthook)
    processes = list((getattr(pool, "_processes", None) or {}).values())  # no public API before 3.14
    manager = getattr(pool, "_executor_manager_thread", None)  # None before the first submit
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.kill()  # no handler to run: a worker forked before _start has the parent's
    for process in processes:
        process.join(JOIN_TIMEOUT_S)
    if manager is not None:
        manager.join(MANAGER_TIMEOUT_S)  # it sees its workers gone and closes its pipes


@contextlib.contextmanager
def process_pool(workers: int, initializer: Callable[[], None] | None = None,
                 context: BaseContext | None = None) -> Iterator[ProcessPoolExecutor]:
    """A ``ProcessPoolExecutor`` of ``workers`` processes (started by ``context``, default the
    platform's), each running ``initializer`` first, shut down normally at the end of the
    block and at once on any exception."""
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_start,
                               initargs=(initializer,))
    try:
        yield pool
    except BaseException:
        _end_at_once(pool)
        raise
    pool.shutdown()
