"""The consumer forks replacement workers while its reaper thread uses the queue."""

from __future__ import annotations

import os
import signal
import threading

from workers.config import load_settings
from workers.queue import Queue


def test_a_worker_forked_while_another_thread_uses_the_sqlite_queue_can_dequeue(tmp_path):
    # Huey's SQLite storage serialises its one connection with a lock. The reaper
    # thread holds it for each pending() / enqueue(); a worker forked at that moment
    # inherited it held, and its first dequeue waited forever (a job stuck queued).
    settings = load_settings(tmp_path).with_(redis_url=None)
    queue = Queue(settings)
    queue.enqueue("job-1")
    storage = queue.huey.storage
    held, release = threading.Event(), threading.Event()

    def reaper():
        with storage.lock:  # as inside storage.db(): what pending() holds
            held.set()
            release.wait(30)

    thread = threading.Thread(target=reaper)
    thread.start()
    held.wait(10)
    pid = os.fork()
    if pid == 0:  # the replacement worker
        signal.alarm(20)  # a hang fails the test instead of stalling the suite
        try:
            ok = queue.pending() == 1 and queue.huey.dequeue() is not None
        except BaseException:  # noqa: BLE001 - any failure is the child's exit status
            ok = False
        os._exit(0 if ok else 1)
    try:
        _, status = os.waitpid(pid, 0)
    finally:
        release.set()
        thread.join()
    assert os.WIFEXITED(status), f"the forked worker hung or died ({status})"
    assert os.WEXITSTATUS(status) == 0
    assert queue.pending() == 0  # the child's dequeue reached the parent's queue file
