"""The jobs: submit (``POST /v1/jobs``), list, read (with a long poll), cancel and delete,
download an artifact. The door's checks of an upload are :mod:`service.intake`."""

from __future__ import annotations

import asyncio
import logging
import re
import time
import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Request, Response
from fastapi.responses import FileResponse
from starlette.concurrency import run_in_threadpool

from service import limits, webhooks
from service.errors import ApiError
from service.intake import door, formats, multipart
from service.intake.prepare import Part
from service.routes.deps import Ctx, Owner, responses, status_watch
from service.schemas import Job, JobList, job_from_record
from workers.context import Context
from workers.spec import ResolvedSpec
from workers.store.submission import ActiveLimitReached, IdempotencyConflict

log = logging.getLogger("salience.service")

router = APIRouter(tags=["jobs"])
Watch = Annotated["StatusWatch", Depends(status_watch)]

_LONG_POLL_S = 0.05
_JOB_ID = re.compile(r"[0-9a-f]{32}")
#: Largest ``offset`` of ``GET /v1/jobs`` (SQLite and PostgreSQL take 64-bit offsets;
#: a bigger number was a 500).
MAX_OFFSET = 2**31 - 1


def _job_or_404(ctx: Context, job_id: str, owner: str | None) -> dict:
    # A job id is 32 hex digits; anything else (a NUL byte, 10 kB) is not looked up.
    rec = None
    if _JOB_ID.fullmatch(job_id):
        rec = ctx.store.get(job_id, owner if ctx.settings.api_keys else None)
    if rec is None:
        raise ApiError(404, "job_not_found", f"no job with id {job_id[:64]!r}")
    return rec


@router.post(
    "/v1/jobs", status_code=202, response_model=Job,
    responses={200: {"model": Job, "description": "The job an earlier request with the "
                     "same Idempotency-Key and the same upload and spec made."},
               **responses(400, 401, 413, 415, 422, 429, 503)},
    callbacks=webhooks.callback_routes,
    openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {
        "schema": {"type": "object", "required": ["file"], "properties": {
            "file": {"type": "array", "items": {"type": "string", "format": "binary"},
                     "description": "The mesh: " + ", ".join(formats.EXTENSIONS) +
                     ". Several 'file' parts are the frames of one animation (same "
                     "connectivity, ordered by natural sort of their names), or one "
                     ".gltf and the .bin and image files its buffers and images name "
                     "(matched by file name; embedded before the job is stored); a .zip "
                     "of frames, or of one .gltf and its files. With integrate in the "
                     "spec, several parts (or one .zip) are two or more registered range "
                     "scans instead, of any sizes. A file named *.gz is unpacked first "
                     "(e.g. bunny.obj.gz)."},
            "spec": {"type": "string", "description": "JSON job spec (JobSpec schema)",
                     "contentMediaType": "application/json"},
        }}}}}},
)
async def create_job(request: Request, response: Response, owner: Owner, ctx: Ctx,
                     idempotency_key: Annotated[str | None, Header(
                         alias="Idempotency-Key",
                         description="Makes a retried submission safe: within 24 h, the "
                         "same key (per API key) with the same upload and spec returns "
                         "the first job (200), never a second one; with a different "
                         "upload or spec it is a 422.")] = None):
    """Upload a mesh with a job spec; the job is queued for the workers.

    An identical upload with an identical spec returns a new job that reuses the
    earlier succeeded job's artifacts (``cached_from``), unless ``"cache": false``.
    A spec's ``callback`` gets the job's events POSTed to it, signed (see the
    callbacks of this operation, and ``GET /v1/webhook-secret``).
    """
    idem = webhooks.idempotency_key(idempotency_key)
    hooks, caps = request.app.state.hooks, request.app.state.limits
    temp = ctx.blobs.new_temp(".upload")
    got = await multipart.receive(request, temp, ctx.settings.max_upload_bytes)
    body_done = time.perf_counter()
    # Everything after the last byte that reads, inflates, parses or hashes the upload
    # runs in the thread pool: on the event loop it would stall every other request.
    spec, f, path, created = await run_in_threadpool(door.accept, ctx, got, temp)
    # Run on the event loop, not in the thread pool: these are a few quick SQLite or
    # PostgreSQL statements, and a pool thread would wait for the GIL behind every
    # concurrent upload being parsed (benchmarks/service_overhead.py measures it).
    try:
        if spec.callback is not None:  # resolves a name: in the pool, and only then
            await run_in_threadpool(webhooks.check_callback, spec, hooks)
        rec, created_job = _submit(ctx, owner, f, path, spec, idem, caps)
    except BaseException:
        if created:  # a refused submission leaves no upload behind, unless a job
            # recorded meanwhile (the 503's failed record, or an identical upload that
            # adopted the same blob) refers to it
            await run_in_threadpool(ctx.release_upload, str(path))
        raise
    job = job_from_record(rec)
    if not created_job:  # the first job of this Idempotency-Key
        response.status_code = 200
        response.headers["Idempotent-Replayed"] = "true"
    response.headers["Location"] = job.url
    # What the server spent after the last byte arrived (benchmarks/service_overhead.py).
    response.headers["Server-Timing"] = (
        f"after-upload;dur={(time.perf_counter() - body_done) * 1000:.2f}")
    return job


@router.get("/v1/jobs", response_model=JobList, responses=responses(401, 422))
def list_jobs(request: Request, owner: Owner, ctx: Ctx,
              limit: Annotated[int, Query(ge=1, le=200)] = 20,
              offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
              status: Annotated[str | None, Query(
                  pattern="^(queued|running|succeeded|failed|cancelled)$")] = None):
    """Jobs, newest first."""
    rows, total = ctx.store.list(owner if ctx.settings.api_keys else None, limit, offset,
                                 status)
    nxt = None
    if offset + len(rows) < total:
        nxt = str(request.url.include_query_params(offset=offset + limit, limit=limit))
    return JobList(jobs=[job_from_record(r) for r in rows], total=total, limit=limit,
                   offset=offset, next=nxt)


@router.get("/v1/jobs/{job_id}", response_model=Job,
            responses=responses(401, 404, 422))
async def get_job(job_id: str, owner: Owner, ctx: Ctx, watch: Watch,
                  wait: Annotated[float, Query(
                      ge=0, le=60, allow_inf_nan=False,
                      description="Long poll: wait up to this many seconds "
                      "for the job to finish before answering (0: answer now).")] = 0):
    """Status, progress, timings, statistics, error and artifacts of one job."""
    rec = await run_in_threadpool(_job_or_404, ctx, job_id, owner)
    if wait and rec["status"] in _ACTIVE:
        await watch.wait(job_id, wait)
        rec = await run_in_threadpool(_job_or_404, ctx, job_id, owner)
    return job_from_record(rec)


@router.delete("/v1/jobs/{job_id}", response_model=Job,
               responses=responses(401, 404))
def delete_job(job_id: str, owner: Owner, ctx: Ctx):
    """Cancel a queued or running job, and delete the job's artifacts.

    The record stays (status ``cancelled`` if it was still active) so the client can
    see what happened.
    """
    rec = _job_or_404(ctx, job_id, owner)
    ctx.store.cancel(job_id)
    ctx.blobs.delete_artifacts(job_id)
    ctx.store.mark_artifacts_deleted(job_id)
    ctx.release_upload(rec["input_path"])  # with the last job that refers to it
    return job_from_record(_job_or_404(ctx, job_id, owner))


@router.get("/v1/jobs/{job_id}/artifacts/{name}", responses={
    200: {"content": {"model/gltf-binary": {}, "application/json": {},
                      "application/octet-stream": {}, "image/png": {}}},
    **responses(401, 404)})
def get_artifact(job_id: str, name: str, owner: Owner, ctx: Ctx):
    """Download one artifact (``saliency.glb``, ``saliency.npz``, ``report.json``,
    ``thumbnail.png``, ``lod1.glb``, …)."""
    rec = _job_or_404(ctx, job_id, owner)
    known = {a["name"]: a for a in rec.get("artifacts") or []}
    path = ctx.blobs.artifact_path(job_id, name) if name in known else None
    if path is None:
        have = ", ".join(known) or "none yet"
        raise ApiError(404, "artifact_not_found",
                       f"job {job_id} has no artifact {name!r} (artifacts: {have})")
    return FileResponse(path, media_type=known[name]["media_type"], filename=name)


_ACTIVE = ("queued", "running")


class StatusWatch:
    """One poller for every long poll (``GET /v1/jobs/{id}?wait=``).

    Each waiting request awaits an event with its own deadline; one task checks the
    status column of every waited-for job every 50 ms, in the thread pool (the store's
    driver is synchronous), and wakes the waiters of those that finished. So the store
    sees one query per distinct job per tick however many clients wait, the event loop
    runs no queries, and a wait ends on its deadline whatever the store does.
    """

    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.waiters: dict[str, set[asyncio.Event]] = {}
        self.task: asyncio.Task | None = None
        self.loop: asyncio.AbstractEventLoop | None = None

    async def wait(self, job_id: str, timeout: float) -> None:
        """Return when the job has left queued/running, or after ``timeout`` seconds."""
        loop = asyncio.get_running_loop()
        if loop is not self.loop:  # a new event loop (tests): start afresh
            self.loop, self.waiters, self.task = loop, {}, None
        event = asyncio.Event()
        self.waiters.setdefault(job_id, set()).add(event)
        if self.task is None or self.task.done():
            self.task = loop.create_task(self._run())
        try:
            await asyncio.wait_for(event.wait(), timeout)
        except TimeoutError:
            pass
        finally:
            waiting = self.waiters.get(job_id)
            if waiting is not None:
                waiting.discard(event)
                if not waiting:
                    del self.waiters[job_id]

    async def _run(self) -> None:
        while self.waiters:
            await asyncio.sleep(_LONG_POLL_S)
            ids = list(self.waiters)
            try:
                finished = await run_in_threadpool(self._finished, ids)
            except Exception:  # the store is down: the waits end on their deadlines
                log.warning("long poll: could not read job statuses", exc_info=True)
                continue
            for job_id in finished:
                for event in self.waiters.get(job_id, ()):
                    event.set()

    def _finished(self, ids: list[str]) -> list[str]:
        return [i for i in ids if self.ctx.store.status(i) not in _ACTIVE]


def _submit(ctx: Context, owner: str | None, f: Part, path, spec: ResolvedSpec,
            idem: str | None = None,
            caps: limits.LimitSettings | None = None) -> tuple[dict, bool]:
    """Record the job (a cache hit: succeeded at once, with the earlier job's artifacts)
    and queue it; ``(record, created)``, where ``created`` is False for the earlier job
    of the same ``Idempotency-Key`` and request. 422 ``idempotency_key_reused`` for a key
    reused with another request, 429 at the owner's cap on active jobs, 503
    ``queue_unavailable`` when the queue is down."""
    key = spec.cache_key(f.sha256, f.format)
    base = {
        "id": uuid.uuid4().hex, "owner": owner, "spec": spec.model_dump(mode="json"),
        "input_name": f.filename, "input_format": f.format, "input_sha256": f.sha256,
        "input_size": f.size, "input_path": str(path), "cache_key": key,
    }
    caps = caps or limits.LimitSettings()
    guard = {"max_active": caps.max_active_jobs or None, "idempotency": None}
    if idem is not None:
        guard["idempotency"] = (idem, webhooks.fingerprint(spec, f.sha256, f.format,
                                                           f.filename))
    record = base
    hit = ctx.store.find_cached(key, owner) if spec.cache else None
    if hit is not None:
        ctx.blobs.copy_artifacts(hit["id"], base["id"])
        now = time.time()
        record = {
            **base, "status": "succeeded", "progress": 1.0, "stage": "done (cached)",
            "started_at": now, "finished_at": now, "cached_from": hit["id"],
            "stats": hit["stats"], "timings": hit["timings"],
            "artifacts": ctx.blobs.list_artifacts(base["id"]),
        }
    try:
        rec, created = ctx.store.submit(record, **guard)
    except IdempotencyConflict as exc:
        ctx.blobs.delete_artifacts(base["id"])
        raise ApiError(422, "idempotency_key_reused",
                       f"Idempotency-Key {idem!r} was used within the last 24 h for a "
                       f"different upload or spec (job {exc.job_id}); use a new key for a "
                       "new request", field="Idempotency-Key", job_id=exc.job_id) from None
    except ActiveLimitReached as exc:
        limits.count_refusal(owner, limits.ACTIVE_JOBS)
        raise ApiError(429, "too_many_active_jobs",
                       f"this API key already has {exc.active} queued or running jobs, its "
                       f"limit (max_active_jobs = {exc.limit}); submit again when one ends",
                       headers={"Retry-After": str(caps.active_retry_after_s)},
                       limit=limits.ACTIVE_JOBS) from None
    if not created or hit is not None:
        if not created:
            ctx.blobs.delete_artifacts(base["id"])  # a cache hit's copy for the replay
        return rec, created
    try:
        ctx.queue.enqueue(rec["id"])
    except Exception as exc:
        # The record stays, failed, and the 503 names it: the client can see it and retry.
        log.error("could not queue job %s: %s: %s", rec["id"], type(exc).__name__, exc)
        ctx.store.fail(rec["id"], None, "queue_unavailable",
                       f"could not queue the job: the job queue was unreachable "
                       f"({type(exc).__name__})")
        if idem is not None:  # a retry with the same key makes a new job
            ctx.store.release_idempotency_key(owner, idem, rec["id"])
        raise ApiError(503, "queue_unavailable",
                       f"the job queue is unreachable ({type(exc).__name__}); job {rec['id']} "
                       "was recorded as failed: submit again later",
                       job_id=rec["id"]) from None
    return rec, True
