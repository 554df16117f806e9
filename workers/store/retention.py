"""Retention: uploads are freed with the last job that refers to them, and finished
jobs expire after ``SALIENCE_RETENTION_DAYS``.

An upload is stored once per content (``uploads/<sha[:2]>/<sha>.<format>``) and may be
the input of several jobs: repeated submissions, cache hits, other clients sending the
same bytes. The job store is its reference count: a job refers to its upload until its
artifacts are deleted (``DELETE /v1/jobs/{id}``) or its record expires. Both free the
upload when that was the last reference. The worker pool's reaper runs the expiry
(:func:`expire`) and, less often, a sweep of uploads no job refers to (left by a
server that died between storing an upload and recording its job, or by a version
that never deleted uploads; :func:`sweep_unreferenced`).

Both work on SQLite and PostgreSQL alike, and are safe to run in several pools at once
(scale-out): deleting a record is fenced by its status, deleting a file that another
pass removed first is a no-op.
"""

from __future__ import annotations

import logging
import time

from workers.store.blobs import BlobStore
from workers.store.jobstore import JobStore

log = logging.getLogger("salience.retention")

# An upload on disk that no job refers to is swept only when older than this: the door
# stores an upload a moment before it records the job.
UNREFERENCED_GRACE_S = 3600.0


def release_upload(store: JobStore, blobs: BlobStore, input_path: str | None) -> bool:
    """Delete the upload at ``input_path`` if no job refers to it any more."""
    if not input_path or store.upload_references(input_path):
        return False
    return blobs.delete_upload(input_path)


def expire(store: JobStore, blobs: BlobStore, retention_s: float | None,
           now: float | None = None) -> int:
    """Delete finished jobs that finished over ``retention_s`` ago: artifacts, record,
    and each upload no remaining job refers to. Returns the number of jobs deleted."""
    if retention_s is None:
        return 0
    cutoff = (time.time() if now is None else now) - retention_s
    total = 0
    while True:
        batch = store.expired(cutoff)
        if not batch:
            return total
        for job in batch:
            blobs.delete_artifacts(job["id"])
        deleted = store.delete_finished([j["id"] for j in batch])
        total += deleted
        for path in {j["input_path"] for j in batch if j["input_path"]}:
            release_upload(store, blobs, path)
        if deleted < len(batch):  # someone else's pass got there first; next time
            return total


def sweep_unreferenced(store: JobStore, blobs: BlobStore,
                       grace_s: float = UNREFERENCED_GRACE_S) -> int:
    """Delete stored uploads, older than ``grace_s``, that no job refers to."""
    files = blobs.stored_uploads(older_than_s=grace_s)
    if not files:
        return 0
    referenced = store.referenced_uploads([str(p) for p in files])
    removed = sum(blobs.delete_upload(p) for p in files if str(p) not in referenced)
    if removed:
        log.info("deleted %d uploads no job refers to", removed)
    return removed
