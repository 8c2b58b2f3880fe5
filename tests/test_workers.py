"""identification.workers: a pool that an interrupt ends at once, and leaves nothing behind."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from identification.workers import _quiet_manager, process_pool


def test_a_killed_pools_manager_thread_pipe_error_is_not_printed_after_the_interrupt():
    """After an interrupt ends the pool at once, its manager thread may read a dead worker's pipe:
    CI once printed 'OSError: [Errno 9] Bad file descriptor' below 'interrupted; nothing was
    written'. That thread's pipe errors are dropped; any other thread's error still reaches the hook."""
    seen = []
    hook = _quiet_manager(seen.append)
    manager = type("_ExecutorManagerThread", (), {})()
    hook(SimpleNamespace(thread=manager, exc_value=OSError(9, "Bad file descriptor")))
    hook(SimpleNamespace(thread=manager, exc_value=EOFError()))
    assert seen == []
    other = SimpleNamespace(thread=object(), exc_value=OSError(9, "Bad file descriptor"))
    bug = SimpleNamespace(thread=manager, exc_value=ValueError("a bug"))
    hook(other)
    hook(bug)
    assert seen == [other, bug]


def _sleep(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_a_pool_ended_by_an_interrupt_leaves_no_pipe_for_the_exit_to_race_with():
    """CI printed 'Exception ignored in: <module 'threading'> ... OSError: [Errno 9] Bad file
    descriptor' after a SIGTERM: at exit, concurrent.futures wrote to the wake-up pipe of a
    manager thread that was still closing it. Once the block is left by an exception, that
    thread has ended and its pipe is closed, so the exit has nothing to write to."""
    import concurrent.futures.process as futures_process

    with pytest.raises(KeyboardInterrupt):
        with process_pool(2) as pool:
            for _ in range(6):
                pool.submit(_sleep, 30.0)
            time.sleep(0.3)  # the workers take their first tasks
            raise KeyboardInterrupt
    managers = list(futures_process._threads_wakeups.items())
    assert all(not thread.is_alive() and wakeup._closed for thread, wakeup in managers), managers
