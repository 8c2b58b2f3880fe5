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
is back afterwards. threadpoolctl is imported on the first call, not at import time.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

__all__ = ["single_blas_thread"]

F = TypeVar("F", bound=Callable)


def single_blas_thread(func: F) -> F:
    """``func``, run with the BLAS and OpenMP thread pools limited to one thread."""

    @functools.wraps(func)
    def limited(*args, **kwargs):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            return func(*args, **kwargs)

    return limited  # type: ignore[return-value]
