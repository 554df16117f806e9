"""Uploads are freed with the last job that refers to them; finished jobs expire after
SALIENCE_RETENTION_DAYS (workers/store/retention.py), on SQLite and PostgreSQL."""

from __future__ import annotations

import hashlib
import os
import time
import uuid

import pytest
import sqlalchemy as sa

from workers.config import load_settings
from workers.store import retention
from workers.store.blobs import BlobStore
from workers.store.jobstore import JobStore, jobs

DAY = 86400.0


@pytest.fixture()
def stores(job_store, tmp_path):
    return job_store, BlobStore(tmp_path / "data")


def _upload(blobs: BlobStore, content: bytes) -> str:
    sha = hashlib.sha256(content).hexdigest()
    path = blobs.uploads / sha[:2] / f"{sha}.obj"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(content)
    return str(path)


def _job(store: JobStore, blobs: BlobStore, path: str, *, finished_days_ago: float | None,
         status: str = "succeeded") -> str:
    """A job on ``path`` with an artifact; finished that many days ago (None: queued)."""
    job_id = uuid.uuid4().hex
    store.create({"id": job_id, "spec": {}, "input_name": "m.obj", "input_format": "obj",
                  "input_path": path})
    (blobs.job_dir(job_id)).mkdir(parents=True)
    (blobs.job_dir(job_id) / "report.json").write_text("{}")
    if finished_days_ago is None:
        when = time.time() - 40 * DAY  # queued for long: still not to be expired
        values = {"created_at": when}
    else:
        attempt = store.claim(job_id, "test:1")
        if status == "succeeded":
            assert store.succeed(job_id, attempt, timings={}, stats={}, artifacts=[])
        else:
            assert store.fail(job_id, attempt, "mesh_invalid", "no faces")
        when = time.time() - finished_days_ago * DAY
        values = {"created_at": when - 5, "started_at": when - 4, "finished_at": when}
    with store.engine.begin() as conn:  # set the clock back in the store
        conn.execute(jobs.update().where(jobs.c.id == job_id).values(**values))
    return job_id


def _delete(store: JobStore, blobs: BlobStore, job_id: str) -> bool:
    """What DELETE /v1/jobs/{id} does to the stores."""
    rec = store.get(job_id)
    store.cancel(job_id)
    blobs.delete_artifacts(job_id)
    store.mark_artifacts_deleted(job_id)
    return retention.release_upload(store, blobs, rec["input_path"])


def test_an_upload_is_freed_with_the_last_job_that_refers_to_it(stores):
    store, blobs = stores
    shared = _upload(blobs, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    other = _upload(blobs, b"v 0 0 0\nv 2 0 0\nv 0 2 0\nf 1 2 3\n")
    first = _job(store, blobs, shared, finished_days_ago=0)
    cached = _job(store, blobs, shared, finished_days_ago=0)  # e.g. a cache hit of it
    queued = _job(store, blobs, other, finished_days_ago=None)
    assert store.upload_references(shared) == 2
    assert not _delete(store, blobs, first)
    assert os.path.isfile(shared)  # the cached job still refers to it
    assert _delete(store, blobs, cached)
    assert not os.path.exists(shared)
    assert os.path.isfile(other)  # another upload, referred to by a queued job
    assert store.get(queued)["status"] == "queued"


def test_retention_expires_old_finished_jobs_their_artifacts_and_uploads(stores):
    store, blobs = stores
    old_only = _upload(blobs, b"# old\n")
    shared = _upload(blobs, b"# shared\n")
    queued_upload = _upload(blobs, b"# queued\n")
    old = _job(store, blobs, old_only, finished_days_ago=31)
    old_failed = _job(store, blobs, shared, finished_days_ago=45, status="failed")
    recent = _job(store, blobs, shared, finished_days_ago=29)
    queued = _job(store, blobs, queued_upload, finished_days_ago=None)

    assert retention.expire(store, blobs, 30 * DAY) == 2
    for gone in (old, old_failed):
        assert store.get(gone) is None
        assert not blobs.job_dir(gone).exists()
    assert not os.path.exists(old_only)
    assert os.path.isfile(shared)  # the recent job still refers to it
    for kept in (recent, queued):
        assert store.get(kept) is not None
        assert blobs.job_dir(kept).is_dir()
    assert os.path.isfile(queued_upload)
    # Once the recent job is past the retention too, its upload goes with it.
    assert retention.expire(store, blobs, 30 * DAY, now=time.time() + 2 * DAY) == 1
    assert store.get(recent) is None and not os.path.exists(shared)
    assert store.get(queued)["status"] == "queued"


def test_retention_zero_keeps_every_job(stores, monkeypatch, tmp_path):
    store, blobs = stores
    path = _upload(blobs, b"# kept\n")
    job = _job(store, blobs, path, finished_days_ago=3650)
    monkeypatch.setenv("SALIENCE_RETENTION_DAYS", "0")
    settings = load_settings(tmp_path)
    assert settings.retention_s is None
    assert retention.expire(store, blobs, settings.retention_s) == 0
    assert store.get(job) is not None and os.path.isfile(path)


def test_the_sweep_deletes_old_uploads_no_job_refers_to(stores):
    store, blobs = stores
    referenced = _upload(blobs, b"# referenced\n")
    orphan = _upload(blobs, b"# orphan\n")
    fresh_orphan = _upload(blobs, b"# being recorded right now\n")
    freed = _upload(blobs, b"# its job was deleted\n")
    _job(store, blobs, referenced, finished_days_ago=1)
    gone = _job(store, blobs, freed, finished_days_ago=1)
    store.mark_artifacts_deleted(gone)
    two_hours_ago = time.time() - 7200
    for p in (referenced, orphan, freed):
        os.utime(p, (two_hours_ago, two_hours_ago))
    assert retention.sweep_unreferenced(store, blobs) == 2
    assert os.path.isfile(referenced) and os.path.isfile(fresh_orphan)
    assert not os.path.exists(orphan) and not os.path.exists(freed)


def test_delete_upload_touches_only_the_upload_folder(tmp_path):
    blobs = BlobStore(tmp_path / "data")
    outside = tmp_path / "data" / "jobs.sqlite3"
    outside.write_bytes(b"x")
    assert not blobs.delete_upload(outside)
    assert not blobs.delete_upload(blobs.uploads / ".." / "jobs.sqlite3")
    assert outside.exists()


def test_an_old_store_gets_the_upload_index(tmp_path):
    url = f"sqlite:///{tmp_path / 'jobs.sqlite3'}"
    engine = sa.create_engine(url)
    with engine.begin() as conn:  # the table as an earlier version made it, no index
        conn.execute(sa.text("CREATE TABLE salience_jobs (id VARCHAR(32) PRIMARY KEY, "
                             "input_path VARCHAR(1024))"))
    engine.dispose()
    store = JobStore(url)
    store.create_schema()
    names = {ix["name"] for ix in sa.inspect(store.engine).get_indexes("salience_jobs")}
    store.dispose()
    assert "ix_salience_jobs_input_path" in names


@pytest.mark.parametrize("raw", ["-1", "abc", "nan"])
def test_a_bad_retention_is_a_clear_error_at_start(raw, monkeypatch, tmp_path):
    monkeypatch.setenv("SALIENCE_RETENTION_DAYS", raw)
    with pytest.raises(ValueError, match="SALIENCE_RETENTION_DAYS"):
        load_settings(tmp_path)


def test_retention_defaults_to_30_days(monkeypatch, tmp_path):
    monkeypatch.delenv("SALIENCE_RETENTION_DAYS", raising=False)
    assert load_settings(tmp_path).retention_s == 30 * DAY
