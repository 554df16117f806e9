"""The service end to end: real uvicorn, real worker processes, real HTTP."""

from __future__ import annotations

import io
import json
import os
import signal
import time

import numpy as np
import pytest
import trimesh

from tests.conftest import start_embedded
from tests.gltf_validator import assert_valid_glb
from tests.meshes import bump_vertices, bumpy_sphere, encode, sphere
from workers.config import available_cores

pytestmark = pytest.mark.slow


def _read_glb(data: bytes) -> trimesh.Trimesh:
    scene = trimesh.load(io.BytesIO(data), file_type="glb", process=False)
    geoms = list(scene.geometry.values()) if isinstance(scene, trimesh.Scene) else [scene]
    assert len(geoms) == 1
    return geoms[0]


def _check_succeeded_job(server, job: dict, mesh: trimesh.Trimesh, tmp_path) -> dict:
    assert job["status"] == "succeeded", job
    names = {a["name"] for a in job["artifacts"]}
    assert {"saliency.glb", "saliency.npz", "report.json"} <= names
    assert job["progress"]["fraction"] == 1.0
    assert {"load", "repair", "lee2005", "export"} <= set(job["timings"])
    # A worker sets numba up in its warm-up, before any job: no job pays for it.
    assert "startup" not in job["timings"]
    assert job["stats"]["input_vertices"] == len(mesh.vertices)
    glb = server.http.get(f"/v1/jobs/{job['id']}/artifacts/saliency.glb")
    assert glb.status_code == 200
    assert glb.headers["content-type"] == "model/gltf-binary"
    path = tmp_path / f"{job['id']}.glb"
    path.write_bytes(glb.content)
    assert_valid_glb(path)
    out = _read_glb(glb.content)
    assert len(out.vertices) == len(mesh.vertices)
    assert len(out.faces) == len(mesh.faces)
    colors = np.asarray(out.visual.vertex_colors)
    assert colors.shape == (len(mesh.vertices), 4)
    attr = np.asarray(out.vertex_attributes["_SALIENCY_LEE2005"]).reshape(-1)
    assert attr.dtype == np.float32 and attr.shape == (len(mesh.vertices),)
    assert 0.0 <= attr.min() and attr.max() <= 1.0
    npz = np.load(io.BytesIO(server.http.get(
        f"/v1/jobs/{job['id']}/artifacts/saliency.npz").content))
    np.testing.assert_allclose(npz["lee2005"], attr, atol=1e-6)
    report = server.http.get(f"/v1/jobs/{job['id']}/artifacts/report.json").json()
    assert report["spec"]["methods"]["lee2005"]["scales"] == [2, 3, 4, 5, 6]
    return {"glb": out, "saliency": attr}


def test_upload_poll_download_glb(embedded, tmp_path):
    mesh = bumpy_sphere(4)
    r = embedded.submit(encode(mesh, "ply"), "bumpy.ply", {"methods": ["lee2005"],
                                                            "cache": False})
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"].endswith(f"/v1/jobs/{job['id']}")
    assert job["status"] in ("queued", "running", "succeeded")
    # Progress is reported while it runs and ends at 1.0.
    done = embedded.wait(job["id"])
    got = _check_succeeded_job(embedded, done, mesh, tmp_path)
    # The paper's behaviour survives the round trip: the bump is where saliency is.
    sal = got["saliency"]
    bump = bump_vertices(mesh)
    assert sal[bump].mean() > 2 * sal[~bump].mean()


@pytest.mark.parametrize("fmt", ["obj", "stl", "off", "glb"])
def test_every_input_format(embedded, tmp_path, fmt):
    mesh = sphere(2)
    r = embedded.submit(encode(mesh, fmt), f"ball.{fmt}", {"cache": False})
    assert r.status_code == 202, r.text
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "succeeded", job
    assert job["input"]["format"] == fmt
    glb = embedded.http.get(f"/v1/jobs/{job['id']}/artifacts/saliency.glb").content
    path = tmp_path / f"{fmt}.glb"
    path.write_bytes(glb)
    assert_valid_glb(path)


def test_cache_returns_earlier_artifacts(embedded):
    data = encode(bumpy_sphere(3, direction=(1, 0, 0)), "obj")
    first = embedded.wait(embedded.submit(data, "c.obj", {"methods": ["lee2005"]}).json()["id"])
    assert first["status"] == "succeeded"
    second = embedded.submit(data, "c.obj", {"methods": {"lee2005": {}}}).json()
    assert second["status"] == "succeeded"  # immediately: nothing was recomputed
    assert second["cached_from"] == first["id"]
    assert second["id"] != first["id"]
    a = embedded.http.get(f"/v1/jobs/{first['id']}/artifacts/saliency.npz").content
    b = embedded.http.get(f"/v1/jobs/{second['id']}/artifacts/saliency.npz").content
    assert a == b
    third = embedded.submit(data, "c.obj", {"cache": False}).json()
    assert third["cached_from"] is None
    assert embedded.wait(third["id"])["status"] == "succeeded"
    # A different parameter is a different result.
    fourth = embedded.submit(data, "c.obj", {"methods": {"lee2005": {"scales": [2, 3]}}})
    assert fourth.json()["cached_from"] is None


def test_list_jobs_newest_first_and_paginated(embedded):
    ids = [embedded.submit(encode(sphere(1), "obj"), f"l{i}.obj", {"cache": False}).json()["id"]
           for i in range(3)]
    page = embedded.http.get("/v1/jobs", params={"limit": 2}).json()
    assert [j["id"] for j in page["jobs"]] == ids[::-1][:2]
    assert page["total"] >= 3 and page["next"]
    nxt = embedded.http.get(page["next"]).json()
    assert nxt["jobs"][0]["id"] == ids[0]
    for i in ids:
        embedded.wait(i)


def test_methods_health_ready_metrics(embedded):
    methods = embedded.http.get("/v1/methods").json()["methods"]
    lee = next(m for m in methods if m["name"] == "lee2005")
    assert lee["defaults"]["scales"] == [2, 3, 4, 5, 6]
    assert "properties" in lee["parameters"]
    assert embedded.http.get("/healthz").json()["status"] == "ok"
    ready = embedded.http.get("/readyz").json()
    assert ready["checks"] == {"job_store": "ok", "queue": "ok"}
    text = embedded.http.get("/metrics").text
    assert 'salience_jobs{status="succeeded"}' in text
    assert "salience_queue_depth " in text
    embedded.wait(embedded.submit(encode(sphere(1), "obj"), "m.obj", {"cache": False})
                  .json()["id"])
    text = embedded.http.get("/metrics").text
    assert 'salience_stage_seconds_count{stage="lee2005"}' in text


def test_delete_cancels_and_removes_artifacts(embedded):
    job = embedded.wait(embedded.submit(encode(sphere(2), "obj"), "d.obj",
                                        {"cache": False}).json()["id"])
    assert job["status"] == "succeeded"
    gone = embedded.http.delete(f"/v1/jobs/{job['id']}").json()
    assert gone["artifacts"] == []
    r = embedded.http.get(f"/v1/jobs/{job['id']}/artifacts/saliency.glb")
    assert r.status_code == 404 and r.json()["error"]["code"] == "artifact_not_found"
    assert not (embedded.data_dir / "artifacts" / job["id"]).exists()


def test_cancel_running_job(embedded):
    # Big enough to still be running when the DELETE arrives.
    big = encode(bumpy_sphere(6), "ply")
    job = embedded.submit(big, "big.ply", {"cache": False,
                                           "methods": {"lee2005": {"algorithm": "exact"}}}).json()
    embedded.wait(job["id"], until=("running", "succeeded", "failed"))
    cancelled = embedded.http.delete(f"/v1/jobs/{job['id']}").json()
    assert cancelled["status"] == "cancelled", cancelled
    time.sleep(1.0)
    assert embedded.http.get(f"/v1/jobs/{job['id']}").json()["status"] == "cancelled"
    nxt = embedded.submit(encode(sphere(1), "obj"), "after.obj", {"cache": False}).json()
    assert embedded.wait(nxt["id"])["status"] == "succeeded"


def test_time_limit_fails_the_job_with_reason(embedded):
    big = encode(bumpy_sphere(6), "ply")
    job = embedded.submit(big, "slow.ply", {"cache": False, "time_limit_s": 0.3,
                                            "methods": {"lee2005": {"algorithm": "exact"}}})
    done = embedded.wait(job.json()["id"])
    assert done["status"] == "failed"
    assert done["error"]["code"] == "time_limit_exceeded"
    assert "0.3 s" in done["error"]["message"]


def test_killed_worker_job_is_retried_and_next_job_succeeds(tmp_path):
    server = start_embedded(tmp_path / "data", workers=1)
    try:
        big = encode(bumpy_sphere(6), "ply")
        job = server.submit(big, "k.ply", {"cache": False,
                                           "methods": {"lee2005": {"algorithm": "exact"}}}).json()
        running = server.wait(job["id"], until=("running", "succeeded", "failed"))
        assert running["status"] == "running", running
        worker_pid = _worker_pid(server, job["id"])
        os.kill(worker_pid, signal.SIGKILL)
        done = server.wait(job["id"], timeout=180)
        # Retried once on a fresh worker process (Huey restarts it), or failed saying why.
        assert done["status"] in ("succeeded", "failed"), done
        if done["status"] == "failed":
            assert done["error"]["code"] in ("worker_lost", "worker_crashed")
        else:
            assert done["attempts"] == 2
        nxt = server.submit(encode(sphere(2), "obj"), "next.obj", {"cache": False}).json()
        assert server.wait(nxt["id"], timeout=60)["status"] == "succeeded"
    finally:
        server.close()


def test_threaded_methods_run_in_forked_job_children(tmp_path):
    # Job children are forked from a worker that ran its warm-up job. Spectral's two
    # concurrent GIL-releasing decompositions and the parallel kernels of local_global
    # and global_rarity must work there, on two threads.
    server = start_embedded(tmp_path / "data", workers=1, extra_env={"SALIENCE_THREADS": "2"})
    try:
        mesh = bumpy_sphere(3)  # 642 vertices, its own spectral proxy
        methods = {"spectral": {}, "local_global": {},
                   "global_rarity": {}}  # fmt: skip
        job = server.submit(encode(mesh, "ply"), "t.ply", {"cache": False,
                                                          "methods": methods}).json()
        done = server.wait(job["id"], timeout=300)
        assert done["status"] == "succeeded", done
        npz = np.load(io.BytesIO(server.http.get(
            f"/v1/jobs/{job['id']}/artifacts/saliency.npz").content))
        bump = bump_vertices(mesh)
        for name in methods:
            assert npz[name].shape == (len(mesh.vertices),)
            assert np.ptp(npz[name]) > 0.5, name
        assert npz["spectral"][bump].mean() > npz["spectral"][~bump].mean()
    finally:
        server.close()


def _worker_pid(server, job_id: str) -> int:
    from workers.store.jobstore import JobStore

    store = JobStore(f"sqlite:///{server.data_dir / 'jobs.sqlite3'}")
    worker = store.get(job_id)["worker"]
    store.dispose()
    return int(worker.rsplit(":", 1)[1])


def test_queued_jobs_survive_a_restart(tmp_path):
    data = tmp_path / "data"
    api_only = start_embedded(data, workers=0)
    try:
        job = api_only.submit(encode(sphere(2), "obj"), "r.obj", {"cache": False}).json()
        time.sleep(0.5)
        assert api_only.http.get(f"/v1/jobs/{job['id']}").json()["status"] == "queued"
    finally:
        api_only.close()
    server = start_embedded(data, workers=1)
    try:
        assert server.wait(job["id"], timeout=60)["status"] == "succeeded"
    finally:
        server.close()


def test_api_keys_required_and_scoped(tmp_path):
    server = start_embedded(tmp_path / "data", workers=1,
                            extra_env={"SALIENCE_API_KEYS": "alpha-key,beta-key"})
    try:
        r = server.http.get("/v1/jobs")
        assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
        assert server.http.get("/healthz").status_code == 200
        bad = server.http.get("/v1/jobs", headers={"X-API-Key": "nope"})
        assert bad.status_code == 401
        alpha = {"Authorization": "Bearer alpha-key"}
        beta = {"X-API-Key": "beta-key"}
        job = server.submit(encode(sphere(1), "obj"), "a.obj", {}, headers=alpha).json()
        assert server.wait(job["id"], headers=alpha)["status"] == "succeeded"
        assert server.http.get(f"/v1/jobs/{job['id']}", headers=beta).status_code == 404
        assert server.http.get("/v1/jobs", headers=beta).json()["total"] == 0
        assert server.http.get("/v1/jobs", headers=alpha).json()["total"] == 1
        # Beta's identical upload is not served from alpha's cache.
        again = server.submit(encode(sphere(1), "obj"), "a.obj", {}, headers=beta).json()
        assert again["cached_from"] is None
        server.wait(again["id"], headers=beta)
    finally:
        server.close()


def test_report_records_spec_and_stats(embedded):
    job = embedded.wait(embedded.submit(encode(sphere(2), "obj"), "rep.obj",
                                        {"cache": False}).json()["id"])
    report = json.loads(embedded.http.get(
        f"/v1/jobs/{job['id']}/artifacts/report.json").content)
    assert report["stats"]["input_vertices"] == 162
    # Two worker processes share the cores: each job gets cores ÷ 2 threads (unless
    # the environment sets SALIENCE_THREADS).
    expected = int(os.environ.get("SALIENCE_THREADS") or max(1, available_cores() // 2))
    assert report["stats"]["threads"] == expected
    assert report["spec"]["color_by"] == "learned"  # the default method
    assert set(report["timings_s"]) >= {"load", "repair", "learned"}


def test_stopping_serve_stops_its_workers(tmp_path):
    server = start_embedded(tmp_path / "data", workers=1)
    try:
        job = server.wait(server.submit(encode(sphere(1), "obj"), "s.obj", {}).json()["id"])
        worker_pid = _worker_pid(server, job["id"])
    finally:
        server.close()  # SIGTERM to `salience serve`, as a process manager would send
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            os.kill(worker_pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    raise AssertionError(f"worker process {worker_pid} outlived `salience serve`")


def test_long_poll_answers_when_the_job_ends(embedded):
    job = embedded.submit(encode(bumpy_sphere(4), "obj"), "lp.obj", {"cache": False}).json()
    t0 = time.monotonic()
    done = embedded.http.get(f"/v1/jobs/{job['id']}", params={"wait": 30}).json()
    assert done["status"] == "succeeded", done
    assert time.monotonic() - t0 < 25  # returned on completion, not at the deadline
    t0 = time.monotonic()
    again = embedded.http.get(f"/v1/jobs/{job['id']}", params={"wait": 30}).json()
    assert again["status"] == "succeeded" and time.monotonic() - t0 < 1
    r = embedded.http.get(f"/v1/jobs/{job['id']}", params={"wait": 61})
    assert r.status_code == 422 and r.json()["error"]["field"] == "query.wait"


def test_submit_cli_waits_with_progress_and_downloads(embedded, tmp_path):
    import subprocess
    import sys

    mesh = tmp_path / "m.obj"
    mesh.write_bytes(encode(sphere(2), "obj"))
    r = subprocess.run([sys.executable, "-m", "service.cli", "submit", str(mesh), "--server",
                        embedded.base, "-m", "lee2005", "--wait", "-o", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["status"] == "succeeded"
    assert (tmp_path / "out" / "saliency.glb").stat().st_size > 0


def test_lods_over_http(embedded, tmp_path):
    from tests.gltf_validator import assert_all_valid

    spec = {"cache": False, "lods": [0.25, {"faces": 300}],
            "simplifier": {"name": "saliency_weighted"}}
    job = embedded.wait(embedded.submit(encode(bumpy_sphere(4), "obj"), "lod.obj",
                                        spec).json()["id"], timeout=300)
    assert job["status"] == "succeeded", job
    names = {a["name"] for a in job["artifacts"]}
    assert {"lod1.glb", "lod2.glb", "lods.glb"} <= names
    levels = job["stats"]["lods"]
    assert [lv["level"] for lv in levels] == [1, 2]
    assert {"simplify", "lod_export"} <= set(job["timings"])
    paths = []
    for name in ("lod1.glb", "lod2.glb", "lods.glb"):
        path = tmp_path / name
        path.write_bytes(embedded.http.get(f"/v1/jobs/{job['id']}/artifacts/{name}").content)
        paths.append(path)
    assert_all_valid(paths)
    simplifiers = embedded.http.get("/v1/simplifiers").json()["simplifiers"]
    assert {"qem", "saliency_weighted"} <= {s["name"] for s in simplifiers}


def _separate_gltf(mesh: trimesh.Trimesh) -> dict[str, bytes]:
    """``mesh`` as a .gltf and the .bin files its buffers name (trimesh's export)."""
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh))
    assert len(files) > 1 and all(not u["uri"].startswith("data:")
                                  for u in json.loads(files["model.gltf"])["buffers"])
    return files


def test_gltf_uploaded_with_the_files_it_names(embedded):
    mesh = sphere(2)
    files = _separate_gltf(mesh)
    parts = [("file", (name, data)) for name, data in files.items()]
    r = embedded.http.post("/v1/jobs", files=parts, data={"spec": json.dumps({"cache": False})})
    assert r.status_code == 202, r.text
    assert r.json()["input"]["format"] == "gltf"
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "succeeded", job
    assert job["stats"]["input_vertices"] == len(mesh.vertices)

    def post(named):
        return embedded.http.post("/v1/jobs", files=[("file", x) for x in named])

    bins = [n for n in files if n.endswith(".bin")]
    # A buffer's file left out: the glTF still names it, and the door says so.
    r = post([(n, d) for n, d in files.items() if n != bins[0]])
    assert r.status_code == 422 and bins[0] in r.json()["error"]["message"], r.text
    # A file no URI names, or a .bin without any glTF.
    r = post([*files.items(), ("stray.png", b"\x89PNG\r\n\x1a\n")])
    assert r.status_code == 422 and "'stray.png'" in r.json()["error"]["message"], r.text
    assert r.json()["error"]["code"] == "invalid_request"
    r = post([(bins[0], files[bins[0]])])
    assert r.status_code == 415 and "beside the one .gltf" in r.json()["error"]["message"]
    assert ".obj" in r.json()["error"]["message"]  # and what a mesh can be


def test_gzipped_uploads_are_unpacked_at_the_door(embedded):
    import gzip

    mesh = sphere(2)
    r = embedded.submit(gzip.compress(encode(mesh, "off")), "ball.off.gz", {"cache": False})
    assert r.status_code == 202, r.text
    assert r.json()["input"]["name"] == "ball.off" and r.json()["input"]["format"] == "off"
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "succeeded", job
    assert job["stats"]["input_vertices"] == len(mesh.vertices)
    # Frames may come gzipped too, one part each.
    frames = [("file", (f"f{k}.obj.gz", gzip.compress(encode(mesh, "obj")))) for k in range(2)]
    r = embedded.http.post("/v1/jobs", files=frames,
                           data={"spec": json.dumps({"methods": ["animated"]})})  # fmt: skip
    assert r.status_code == 202, r.text
    assert r.json()["input"]["format"] == "zip"
    assert embedded.wait(r.json()["id"])["status"] == "succeeded"
    # Not gzip, a cut stream, and a gzipped file that is no mesh.
    r = embedded.submit(encode(mesh, "obj"), "plain.obj.gz")
    assert r.status_code == 422 and "is not gzip data" in r.json()["error"]["message"]
    r = embedded.submit(gzip.compress(encode(mesh, "obj"))[:-20], "cut.obj.gz")
    assert r.status_code == 422 and "not a complete gzip stream" in r.json()["error"]["message"]
    r = embedded.submit(gzip.compress(b"hello"), "notes.txt.gz")
    assert r.status_code == 415 and "'.txt'" in r.json()["error"]["message"], r.text


def test_a_zipped_folder_with_one_gltf_is_that_gltf(embedded):
    import zipfile

    mesh = sphere(2)
    files = _separate_gltf(mesh)
    doc = json.loads(files["model.gltf"])
    for b in doc["buffers"]:  # the buffers in a subfolder, as exporters write them
        files["model/data/" + b["uri"]] = files.pop(b["uri"])
        b["uri"] = "data/" + b["uri"]
    files["model/scene.gltf"] = json.dumps(doc).encode()
    del files["model.gltf"]
    files["model/license.txt"] = b"CC-BY"  # what model sites put beside it: ignored

    def zipped(members):
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, data in members.items():
                zf.writestr(name, data)
        return out.getvalue()

    r = embedded.submit(zipped(files), "model.zip", {"cache": False})
    assert r.status_code == 202, r.text
    assert r.json()["input"]["format"] == "gltf" and r.json()["input"]["name"] == "scene.gltf"
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "succeeded", job
    assert job["stats"]["input_vertices"] == len(mesh.vertices)
    # A URI out of the archive, and a buffer file missing from it.
    doc["buffers"][0]["uri"] = "../../outside.bin"
    r = embedded.submit(zipped({**files, "model/scene.gltf": json.dumps(doc).encode()}), "x.zip")
    assert r.status_code == 422 and "outside the archive" in r.json()["error"]["message"]
    missing = {k: v for k, v in files.items() if not k.startswith("model/data/")}
    r = embedded.submit(zipped(missing), "y.zip")
    assert r.status_code == 422 and "not part of the upload" in r.json()["error"]["message"]
