"""The scale-out path for real: Huey on Redis, jobs in PostgreSQL, API and workers apart.

Skipped with a reason when Redis or PostgreSQL is absent; `.ci/run` sets
SALIENCE_REQUIRE_SCALEOUT=1, which turns the skip into a failure.
"""

from __future__ import annotations

import io
import os
import signal

import numpy as np
import pytest
import trimesh

from tests.gltf_validator import assert_valid_glb
from tests.meshes import bumpy_sphere, encode, sphere

pytestmark = [pytest.mark.scaleout, pytest.mark.slow]


def test_redis_postgres_end_to_end(scaleout, tmp_path):
    ready = scaleout.http.get("/readyz").json()
    assert ready["status"] == "ready", ready
    mesh = bumpy_sphere(4)
    ids = [scaleout.submit(encode(mesh, "glb"), f"s{i}.glb", {"cache": False}).json()["id"]
           for i in range(3)]
    workers = set()
    for job_id in ids:
        job = scaleout.wait(job_id)
        assert job["status"] == "succeeded", job
        data = scaleout.http.get(f"/v1/jobs/{job_id}/artifacts/saliency.glb").content
        path = tmp_path / f"{job_id}.glb"
        path.write_bytes(data)
        assert_valid_glb(path)
        scene = trimesh.load(io.BytesIO(data), file_type="glb", process=False)
        out = next(iter(scene.geometry.values()))
        assert len(out.vertices) == len(mesh.vertices)
        assert out.vertex_attributes["_SALIENCY_LEARNED"].dtype == np.float32  # the default method
        assert np.asarray(out.visual.vertex_colors).shape[0] == len(mesh.vertices)
    # The job records really are in PostgreSQL.
    import psycopg

    with psycopg.connect(scaleout.env["SALIENCE_DATABASE_URL"]) as conn:
        rows = conn.execute("SELECT id, status, worker FROM salience_jobs").fetchall()
    assert {r[0] for r in rows} >= set(ids)
    assert all(r[1] == "succeeded" for r in rows if r[0] in ids)
    workers = {r[2] for r in rows if r[0] in ids}
    assert workers  # recorded which worker process ran each job
    text = scaleout.http.get("/metrics").text
    assert 'salience_jobs{status="succeeded"} 3' in text


def test_scaleout_worker_killed_mid_job(scaleout):
    import psycopg

    big = encode(bumpy_sphere(6), "ply")
    job = scaleout.submit(big, "k.ply", {"cache": False,
                                         "methods": {"lee2005": {"algorithm": "exact"}}}).json()
    running = scaleout.wait(job["id"], until=("running", "succeeded", "failed"))
    assert running["status"] == "running", running
    with psycopg.connect(scaleout.env["SALIENCE_DATABASE_URL"]) as conn:
        worker = conn.execute("SELECT worker FROM salience_jobs WHERE id = %s",
                              (job["id"],)).fetchone()[0]
    os.kill(int(worker.rsplit(":", 1)[1]), signal.SIGKILL)
    done = scaleout.wait(job["id"], timeout=180)
    assert done["status"] in ("succeeded", "failed"), done
    if done["status"] == "failed":
        assert done["error"]["code"] in ("worker_lost", "worker_crashed")
    nxt = scaleout.submit(encode(sphere(2), "obj"), "n.obj", {"cache": False}).json()
    assert scaleout.wait(nxt["id"])["status"] == "succeeded"
