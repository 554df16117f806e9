"""Process lifetimes: every process a worker pool starts dies with the one that started
it, and one data directory has at most one embedded worker pool.

A pool is ``salience serve`` → ``salience worker`` (the Huey consumer, with the lease
reaper) → N worker processes and Huey's scheduler → one forked child per running job.
A kill -9 anywhere in that chain runs no clean-up code, so each process asks the kernel
for a parent-death signal (Linux ``prctl(PR_SET_PDEATHSIG)``) as it starts, and checks
that its parent is still the one it was started by (the parent may have died before
the request was made).

The pool lock is an ``flock`` on ``<data dir>/pool.lock``: the kernel releases it when
the last process holding the open file goes, so the lock of a killed pool never
outlives the pool, and a restart waits only for the old pool's processes to exit.
Every process of the pool inherits the open file, so the lock is free exactly when
none of them is left.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import logging
import os
import signal
import time
from pathlib import Path

log = logging.getLogger("salience.lifetime")

_PR_SET_PDEATHSIG = 1

LOCK_NAME = "pool.lock"


def die_with_parent(sig: int = signal.SIGKILL, parent: int | None = None) -> None:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux).

    ``parent``: the pid of the process that started this one. If it is already gone
    (it died before the request took effect; this process now belongs to init or a
    subreaper) the signal is sent at once.
    """
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig))
    except OSError:  # not Linux: the supervisor's kill on exit still covers normal paths
        return
    if parent is not None and os.getppid() != parent:
        os.kill(os.getpid(), sig)


class PoolBusy(RuntimeError):
    """Another worker pool holds this data directory."""


class PoolLock:
    """The one-pool-per-data-directory lock (see the module docstring)."""

    def __init__(self, fd: int, path: Path):
        self.fd, self.path = fd, path

    @classmethod
    def acquire(cls, data_dir: Path, wait_s: float = 20.0) -> PoolLock:
        """Take the lock, writing this pid into it.

        A holder that is still alive means a live pool: refuse at once. A holder that
        is gone while the lock is still held means its pool is still exiting (its
        processes die with it): wait up to ``wait_s`` for them before refusing.
        """
        data_dir.mkdir(parents=True, exist_ok=True)
        path = data_dir / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        deadline = time.monotonic() + wait_s
        told = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise
            holder = _holder(fd)
            if holder is not None and _alive(holder):
                os.close(fd)
                raise PoolBusy(f"another salience worker pool (pid {holder}) is running on "
                               f"the data directory {data_dir}; stop it first, or give this "
                               "one its own --data-dir")
            if time.monotonic() > deadline:
                os.close(fd)
                raise PoolBusy(f"the worker pool of a stopped salience process (pid "
                               f"{holder}) on the data directory {data_dir} has not exited "
                               f"after {wait_s:g} s; find its processes holding {path}")
            if not told:
                log.warning("waiting for the worker pool of pid %s on %s to exit", holder,
                            data_dir)
                told = True
            time.sleep(0.1)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return cls(fd, path)

    @classmethod
    def inherited(cls, fd: int, data_dir: Path) -> PoolLock:
        """The lock a parent (``salience serve``) took and passed down as ``fd``.

        ``flock`` belongs to the open file, which the parent and this process share,
        so taking it again succeeds here and nowhere else.
        """
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            raise PoolBusy(f"the pool lock passed as fd {fd} is not held: {exc}") from None
        return cls(fd, data_dir / LOCK_NAME)

    def release(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def _holder(fd: int) -> int | None:
    try:
        return int(os.pread(fd, 32, 0).split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie (killed, not yet reaped by its parent) is not a live pool.
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")
