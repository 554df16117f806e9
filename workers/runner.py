"""Running one job inside a worker: claim it, compute it in a child, keep the lease.

The pipeline runs in a forked child so that nothing a mesh does to it (a crash in
native code, runaway memory, a time limit) can take the worker down. The worker
process supervises: it relays progress to the job record, renews the lease with a
heartbeat, kills the child when the job is cancelled or over its time limit, and
records the outcome. If the worker itself is killed, the child dies with it (parent
death signal) and the reaper in the consumer re-queues the job once the lease lapses.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import time
import traceback
from typing import Any

from pydantic import ValidationError

from workers.context import Context
from workers.lifetime import die_with_parent
from workers.spec import ResolvedSpec
from workers.store.jobstore import CANCELLED, RUNNING

log = logging.getLogger("salience.runner")

_PROGRESS_WRITE_INTERVAL_S = 0.5


def _child(conn, input_path: str, input_format: str, spec: ResolvedSpec, out_dir: str) -> None:
    """Body of the forked child. Sends ("progress", f, stage) ... then one final message."""
    from workers.mesh.errors import MeshError
    from workers.pipeline import run_pipeline
    from workers.saliency import ContractError

    last = [0.0]

    def progress(fraction: float, stage: str) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.1 or fraction >= 1.0:
            last[0] = now
            conn.send(("progress", float(fraction), stage))

    try:
        result = run_pipeline(input_path, input_format, spec, out_dir, progress)
        conn.send(("done", {"stats": result.stats, "timings": result.timings}))
    except MeshError as exc:
        conn.send(("error", exc.code, exc.message))
    except MemoryError:
        conn.send(("error", "out_of_memory", "the job ran out of memory"))
    except ContractError as exc:  # worded for the caller: which method, what was wrong
        traceback.print_exc()
        conn.send(("error", "internal_error", str(exc)))
    except Exception as exc:
        # A bug: the traceback goes to the worker's log; the caller learns no paths or
        # internals, only the kind of error and where to look.
        traceback.print_exc()
        conn.send(("error", "internal_error", f"an unexpected error ({type(exc).__name__}) "
                   "occurred while computing the job; the worker's log has the details"))


def _fork_child(input_path: str, input_format: str, spec: ResolvedSpec, out_dir: str):
    recv, send = multiprocessing.Pipe(duplex=False)
    # Without this the child's garbage collector walks every inherited object and
    # copy-on-write duplicates the pages they live on: 5-8% slower jobs (measured on
    # a 100K-face lee2005 job, benchmarks/service_overhead.py).
    gc.freeze()
    worker_pid = os.getpid()
    pid = os.fork()
    if pid == 0:  # child
        code = 0
        try:
            recv.close()
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            die_with_parent(signal.SIGKILL, worker_pid)
            _child(send, input_path, input_format, spec, out_dir)
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    gc.unfreeze()
    send.close()
    return pid, recv


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


def _exit_reason(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = f"signal {sig}"
        hint = " (likely out of memory)" if sig == signal.SIGKILL else ""
        return f"the process computing the job was killed by {name}{hint}"
    return f"the process computing the job exited with status {os.WEXITSTATUS(status)}"


def execute_job(job_id: str, ctx: Context) -> None:
    """Run one job to an end state. Safe to call for a job that is no longer queued."""
    store, settings = ctx.store, ctx.settings
    worker = f"{socket.gethostname()}:{os.getpid()}"
    attempt = store.claim(job_id, worker)
    if attempt is None:
        log.info("job %s not claimable (cancelled, done or taken); skipping", job_id)
        return
    job = store.get(job_id)
    assert job is not None
    if not os.path.isfile(job["input_path"]):
        # Its upload was freed with the last other job that used it, at the moment this
        # one was submitted (retention.py), or removed by hand.
        store.fail(job_id, attempt, "input_missing",
                   "the uploaded mesh of this job is no longer stored; submit it again")
        return
    try:  # validated once here; the child runs this same typed spec
        spec = ResolvedSpec.model_validate(job["spec"])
    except ValidationError as exc:  # e.g. a method or parameter this version no longer has
        store.fail(job_id, attempt, "invalid_spec",
                   f"the job's spec is not valid here: {exc.errors()[0]['msg']}")
        return
    out_dir = ctx.blobs.job_dir(job_id)
    shutil.rmtree(out_dir, ignore_errors=True)  # a retry starts from nothing

    limit = spec.time_limit(settings.job_time_limit_s)
    started = time.monotonic()
    pid, conn = _fork_child(job["input_path"], job["input_format"], spec, str(out_dir))
    outcome: tuple | None = None
    progress: tuple[float, str] | None = None
    last_write = 0.0
    try:
        while True:
            try:
                if conn.poll(_PROGRESS_WRITE_INTERVAL_S):
                    msg = conn.recv()
                    if msg[0] == "progress":
                        progress = (msg[1], msg[2])
                    else:
                        outcome = msg
            except (EOFError, OSError):
                outcome = outcome or ("died",)
            now = time.monotonic()
            if outcome is not None:
                break
            if now - started > limit:
                _kill(pid)
                store.fail(
                    job_id,
                    attempt,
                    "time_limit_exceeded",
                    f"the job ran longer than its time limit of {limit:g} s "
                    f"(stage: {progress[1] if progress else 'starting'})",
                )
                shutil.rmtree(out_dir, ignore_errors=True)
                return
            due = settings.heartbeat_s if progress is None else _PROGRESS_WRITE_INTERVAL_S
            if now - last_write >= due:
                status = store.heartbeat(job_id, attempt, *(progress or (None, None)))
                progress = None
                last_write = now
                if status != RUNNING:
                    _kill(pid)
                    log.info("job %s is %s; stopped its computation", job_id, status)
                    if status == CANCELLED:
                        ctx.blobs.delete_artifacts(job_id)
                    return
    except KeyboardInterrupt:  # the consumer is shutting down: hand the job back
        _kill(pid)
        if store.requeue(job_id, attempt, "the worker was shut down while running it"):
            ctx.queue.enqueue(job_id)
        raise

    _, wait_status = os.waitpid(pid, 0)
    conn.close()
    elapsed = time.monotonic() - started
    _finish(ctx, job_id, attempt, outcome, wait_status, elapsed)


def _finish(
    ctx: Context, job_id: str, attempt: int, outcome: tuple, wait_status: int, elapsed: float
) -> None:
    store = ctx.store
    kind = outcome[0]
    if kind == "done":
        result: dict[str, Any] = outcome[1]
        artifacts = ctx.blobs.list_artifacts(job_id)
        if not store.succeed(
            job_id, attempt, timings=result["timings"], stats=result["stats"], artifacts=artifacts
        ):
            ctx.blobs.delete_artifacts(job_id)  # cancelled while finishing
        else:
            log.info("job %s succeeded in %.2f s", job_id, elapsed)
        return
    if kind == "error":
        _, code, message = outcome
        store.fail(job_id, attempt, code, message)
        ctx.blobs.delete_artifacts(job_id)
        log.info("job %s failed: %s: %s", job_id, code, message)
        return
    # The child died without a word: a crash, or the OOM killer. Retry once.
    reason = _exit_reason(wait_status)
    ctx.blobs.delete_artifacts(job_id)
    if attempt < ctx.settings.max_attempts:
        if store.requeue(job_id, attempt, reason):
            ctx.queue.enqueue(job_id)
            log.warning("job %s: %s; retrying", job_id, reason)
    else:
        store.fail(job_id, attempt, "worker_crashed", f"{reason}; gave up after {attempt} attempts")
