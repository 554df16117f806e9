"""The queue: a Huey instance (SQLite file by default, Redis when configured).

The queue only carries job ids. What a job is, and whether it still needs running,
is decided by the job store (see :mod:`workers.store.jobstore`), so a message that is
delivered twice, or late, is harmless.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import threading
import time
from contextlib import nullcontext
from dataclasses import dataclass

from huey import Huey, RedisHuey, SqliteHuey
from huey.consumer import Consumer, ConsumerStopped, Scheduler, Worker

from workers.config import Settings, available_cores, load_settings
from workers.lifetime import die_with_parent
from workers.store import retention
from workers.store.blobs import BlobStore
from workers.store.jobstore import JobStore

log = logging.getLogger("salience.queue")

TASK_NAME = "salience.run_job"


@dataclass
class Context:
    """What a worker or the front end needs to reach the shared state."""

    settings: Settings
    store: JobStore
    blobs: BlobStore
    queue: Queue

    def release_upload(self, input_path: str | None) -> bool:
        """Delete an upload once no job refers to it (after a job's deletion)."""
        return retention.release_upload(self.store, self.blobs, input_path)


class Queue:
    def __init__(self, settings: Settings):
        self.settings = settings
        if settings.redis_url:
            self.huey: Huey = RedisHuey(
                settings.queue_name,
                url=settings.redis_url,
                results=False,
                blocking=True,
                read_timeout=1,
            )
        else:
            settings.data_dir.mkdir(parents=True, exist_ok=True)
            self.huey = SqliteHuey(
                settings.queue_name, filename=str(settings.queue_path), results=False, timeout=30
            )
        self.task = self.huey.task(name=TASK_NAME)(_run_job_task)
        self._enqueue_lock = threading.Lock() if not settings.redis_url else nullcontext()
        self._inherited: list = []
        if not settings.redis_url:  # see JobStore: locks must not cross fork() held
            os.register_at_fork(after_in_child=self._after_fork)

    def _after_fork(self) -> None:
        """In a forked child (a replacement worker, a job child): fresh locks, and a
        connection of its own.

        The consumer forks a replacement for a dead worker while its reaper thread
        uses this same Huey instance; Huey's SQLite storage serialises its one
        connection with a lock, so a worker forked while the reaper held it waited
        forever on its first dequeue, and the job stayed queued. The parent's
        connection is kept, never used or closed here: closing it in the child
        could checkpoint the parent's WAL.
        """
        self._enqueue_lock = threading.Lock()
        storage = self.huey.storage
        storage.lock = threading.Lock()
        if storage._conn is not None:
            self._inherited.append(storage._conn)
            storage._conn = None

    @property
    def backend(self) -> str:
        return "redis" if self.settings.redis_url else "sqlite"

    def enqueue(self, job_id: str) -> None:
        # Same reason as the job store's write lock: SQLite's busy handler sleeps.
        with self._enqueue_lock:
            self.task(job_id)

    def pending(self) -> int:
        return int(self.huey.pending_count())

    def ping(self) -> None:
        if self.settings.redis_url:
            self.huey.storage.conn.ping()
        else:
            self.huey.pending_count()



def make_context(settings: Settings | None = None) -> Context:
    settings = settings or load_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    store = JobStore(settings.database_url)
    store.create_schema()
    return Context(
        settings=settings, store=store, blobs=BlobStore(settings.data_dir), queue=Queue(settings)
    )


_worker_context: Context | None = None


def _context() -> Context:
    global _worker_context
    if _worker_context is None:
        _worker_context = make_context()
    return _worker_context


def _run_job_task(job_id: str) -> None:
    from workers.runner import execute_job

    execute_job(job_id, _context())


# The consumer ------------------------------------------------------------------------

_consumer_pid: int | None = None


def _die_with_consumer() -> None:
    """In a process Huey forked (a worker, the scheduler): die when the consumer does.

    Nothing would stop or restart a worker or scheduler whose consumer is gone, and
    an orphaned pool keeps taking jobs beside the next one. A job a worker was running
    is recovered by the lease reaper like any lost job.
    """
    die_with_parent(signal.SIGKILL, _consumer_pid)


class _Worker(Worker):
    def initialize(self):
        _die_with_consumer()
        super().initialize()


class _Scheduler(Scheduler):
    # Huey starts its scheduler as a process too, and runs no start-up hook there.
    def initialize(self):
        _die_with_consumer()
        super().initialize()


class _Consumer(Consumer):
    worker_class = _Worker
    scheduler_class = _Scheduler


def reap_once(ctx: Context) -> None:
    """Recover jobs whose worker vanished, and queued jobs whose message was lost."""
    s = ctx.settings
    for job in ctx.store.stale_running(s.lease_timeout_s):
        silent = time.time() - (job["heartbeat_at"] or 0)
        who = job["worker"] or "unknown worker"
        if job["attempts"] < s.max_attempts:
            reason = f"{who} stopped heartbeating {silent:.0f} s ago (attempt {job['attempts']})"
            if ctx.store.requeue(job["id"], job["attempts"], reason):
                log.warning("job %s: %s; retrying", job["id"], reason)
                ctx.queue.enqueue(job["id"])
        else:
            msg = (
                f"the worker running this job ({who}) stopped responding {silent:.0f} s "
                f"ago; giving up after {job['attempts']} attempts"
            )
            if ctx.store.fail(job["id"], job["attempts"], "worker_lost", msg):
                log.error("job %s: %s", job["id"], msg)
    # A queued job with nothing pending in the queue lost its message (e.g. a worker
    # was killed between dequeue and claim). Re-sending is harmless: claims are fenced.
    if ctx.queue.pending() == 0:
        for job_id in ctx.store.queued_ids(older_than_s=s.lease_timeout_s):
            log.warning("job %s is queued but not in the queue; re-enqueueing", job_id)
            ctx.queue.enqueue(job_id)


# Retention runs on every 12th reaper pass (once a minute by default), the sweep of
# unreferenced uploads (a directory walk) on every 60th of those; both on the first.
_RETENTION_EVERY = 12
_SWEEP_EVERY = 60


def housekeep_once(ctx: Context, sweep: bool = True) -> None:
    """Expire finished jobs past ``SALIENCE_RETENTION_DAYS``; with ``sweep``, also
    delete old uploads that no job refers to (workers/store/retention.py)."""
    n = retention.expire(ctx.store, ctx.blobs, ctx.settings.retention_s)
    if n:
        log.info("deleted %d jobs finished over %g days ago", n, ctx.settings.retention_days)
    if sweep:
        retention.sweep_unreferenced(ctx.store, ctx.blobs)


def _reaper_loop(ctx: Context, stop: threading.Event) -> None:
    passes = 0
    while not stop.wait(ctx.settings.reap_interval_s):
        try:
            reap_once(ctx)
        except Exception:  # the reaper must outlive a database hiccup
            log.exception("reaper pass failed")
        if passes % _RETENTION_EVERY == 0:
            try:
                housekeep_once(ctx, sweep=passes % (_RETENTION_EVERY * _SWEEP_EVERY) == 0)
            except Exception:
                log.exception("retention pass failed")
        passes += 1


def run_consumer(settings: Settings, processes: int) -> None:
    """Run ``processes`` worker processes until SIGINT/SIGTERM, plus the lease reaper."""
    global _worker_context, _consumer_pid
    # Each worker process's jobs get their share of the cores (unless set): threads
    # beyond it only contend with the other workers' jobs.
    os.environ.setdefault("SALIENCE_THREADS", str(max(1, available_cores() // max(processes, 1))))
    # Import the heavy modules once here so forked workers start warm.
    from workers.pipeline import warm_up

    try:
        warm_up()  # forked workers and their job children start warm
    except Exception:
        log.exception("warm-up job failed; workers will start cold")
    gc.collect()
    gc.freeze()  # keep the inherited heap out of the children's collections (runner.py)
    ctx = make_context(settings)
    _worker_context = ctx
    _consumer_pid = os.getpid()
    consumer = _Consumer(
        ctx.queue.huey,
        workers=processes,
        worker_type="process",
        periodic=False,
        # Redis blocks on the queue; SQLite is polled, and an idle worker's poll interval
        # is the pick-up latency of the next job (a poll is one indexed SELECT).
        initial_delay=0.02,
        backoff=1.2,
        max_delay=0.025,
        health_check_interval=1,
    )
    ctx.store.dispose()  # no pooled connections cross the fork into the workers
    consumer.start()
    stop = threading.Event()
    reaper = threading.Thread(
        target=_reaper_loop, args=(ctx, stop), daemon=True, name="salience-reaper"
    )
    reaper.start()
    log.info("salience worker: %d processes on the %s queue", processes, ctx.queue.backend)
    health_ts = time.monotonic()
    try:
        while True:
            try:
                health_ts = consumer.loop(health_ts)
            except ConsumerStopped:
                break
    finally:
        stop.set()
        ctx.queue.huey.notify_interrupted_tasks()
