"""One BLAS thread for the library's calibration entry points (threadpoolctl).

The dense algebra of a calibration is small or cut into small blocks: QR of 1024 x 26
blocks, SVDs of 26 x 26 triangles, 3 x 3 eigenproblems per pose. BLAS threads only add
overhead to it, and much more when the machine's cores are busy with other work, as a
user's usually are. Measured on a 2-core machine: the 600,000-row blocked QR takes
0.11 s with one OpenBLAS thread and 3.3 s with two (other work running);
``calibrate_measurements`` on the real UR5 data is several times slower with default
threads once every core is loaded (``benchmarks/bench_speed.py``, section d). The
command line also sets ``OPENBLAS_NUM_THREADS=1`` before numpy loads (that also keeps
OpenBLAS from starting its thread pool); :func:`single_blas_thread` gives every other
entry point the same speed: the limit holds inside the call and the caller's setting
is back afterwards. threadpoolctl is imported on the first call, not at import time, and
not at all once the command line has said that every pool started with one thread
(:func:`pools_started_single_threaded`: then there is nothing to limit).
Measured on the UR5 data with every core busy: 9.6x the CLI's time without the scope.
"""

from __future__ import annotations

import functools
import sys
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any, TypeVar, cast

__all__ = ["single_blas_thread", "pools_started_single_threaded"]

F = TypeVar("F", bound=Callable)

_state = threading.local()  # per thread: the sys.modules size when its outermost scope began
_controller = None
_controller_modules = -1
_single_from_start = False


def pools_started_single_threaded() -> None:
    """Record that every BLAS and OpenMP pool of this process starts with one thread: the
    command line calls it when it set ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` and
    ``MKL_NUM_THREADS`` to 1 (or found them so) before numpy loaded. :func:`single_blas_thread`
    then runs its function as it is, without threadpoolctl's import and library scans
    (10-15 ms of a geometric calibration, issue 22): the limit it would set is the one in
    force. Nothing in the packages raises a pool's threads afterwards."""
    global _single_from_start
    _single_from_start = True


def _limiter() -> AbstractContextManager[object]:
    """A context that limits every BLAS/OpenMP pool loaded so far to one thread.

    threadpoolctl's controller is kept between calls (building one scans the loaded
    libraries: about 1 ms, against 0.01 ms to apply it) and built again once modules have
    been imported since, as a new extension may bring its own BLAS (scipy does).
    """
    global _controller, _controller_modules
    if _controller is None or len(sys.modules) != _controller_modules:
        from threadpoolctl import ThreadpoolController

        _controller, _controller_modules = ThreadpoolController(), len(sys.modules)
    return _controller.limit(limits=1)


def single_blas_thread(func: F) -> F:
    """``func``, run with the BLAS and OpenMP thread pools limited to one thread.

    Only the outermost decorated call of a thread sets the limit (and restores the
    caller's afterwards); calls nested in it run as they are unless modules were
    imported in between.
    """

    @functools.wraps(func)
    def limited(*args: Any, **kwargs: Any) -> Any:  # func's own arguments and result
        outer = getattr(_state, "modules", None)
        if _single_from_start or outer == len(sys.modules):
            return func(*args, **kwargs)
        with _limiter():
            _state.modules = len(sys.modules)
            try:
                return func(*args, **kwargs)
            finally:
                _state.modules = outer

    return cast(F, limited)  # functools.wraps keeps func's signature
