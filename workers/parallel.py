"""Split a kernel's rows between the job's threads.

The kernels are numba functions compiled with ``nogil=True`` that fill rows
``[lo, hi)`` of their output; :func:`over_ranges` cuts the rows into one range per
thread (``SALIENCE_THREADS``) and runs the ranges at once in Python threads.

numba's own parallel loops (``prange``) are not used. With numba's PyPI wheels the
threading layer is GNU OpenMP, and a process forked after it has run one OpenMP loop
is killed when it runs another ("Terminating: fork() called from a process
already using GNU OpenMP"); job runners fork a child per job. numba's
``workqueue`` layer hangs in such a child instead, and ``tbb`` needs a ``tcmlib``
that is not installable from PyPI for this platform.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from workers.config import job_threads

#: One pool per process and thread count, kept between calls: a job calls
#: :func:`over_ranges` about a hundred times, and each new pool would start its
#: threads again (a start waits until the new thread runs). Recreated after a fork
#: (threads do not survive one). No lock guards it: a lock held by another thread at a fork would
#: stay locked in the child, and two threads racing here only make one pool too many.
_pool: dict[str, tuple[int, int, ThreadPoolExecutor]] = {}
_PREFIX = "ranges"


def _executor(threads: int) -> ThreadPoolExecutor:
    held = _pool.get("ranges")
    if held is None or held[0] != os.getpid() or held[1] != threads:
        if held is not None and held[0] == os.getpid():
            held[2].shutdown(wait=False)  # SALIENCE_THREADS changed
        held = _pool["ranges"] = (os.getpid(), threads,
                                  ThreadPoolExecutor(threads, thread_name_prefix=_PREFIX))
    return held[2]


def row_ranges(count: int, min_rows: int = 1) -> list[int]:
    """Bounds of one range of rows per thread: ``[0, …, count]``, at most
    ``SALIENCE_THREADS`` ranges and none with fewer than ``min_rows`` rows (one range
    below 2·min_rows)."""
    threads = max(1, min(job_threads(), count // max(int(min_rows), 1)))
    return [count * t // threads for t in range(threads + 1)]


def over_ranges(count: int, kernel: Callable[[int, int], object], min_rows: int = 1) -> None:
    """Run ``kernel(lo, hi)`` over ``[0, count)`` cut into one range per thread.

    Parameters
    ----------
    count : int
        Number of rows.
    kernel : callable
        Processes rows lo … hi − 1; should release the GIL (a nogil numba function).
    min_rows : int, optional
        Fewest rows a thread gets: fewer rows run on fewer threads (one below
        2·min_rows), where a thread would cost more than it saves.
    """
    bounds = row_ranges(count, min_rows)
    threads = len(bounds) - 1
    # A kernel that itself calls over_ranges runs its ranges in its own thread: waiting
    # on the pool from one of the pool's threads could wait forever.
    if threads == 1 or threading.current_thread().name.startswith(_PREFIX):
        kernel(0, count)
        return
    pool = _executor(job_threads())
    list(pool.map(lambda t: kernel(bounds[t], bounds[t + 1]), range(threads)))


__all__ = ["over_ranges", "row_ranges"]
