"""Bad input gets a clear error and loses nothing; the service keeps serving."""

from __future__ import annotations

import pytest

from tests.meshes import encode, obj_text, sphere

pytestmark = pytest.mark.slow


def _error(r, status: int, code: str | None = None) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and body["error"]["message"], body
    if code:
        assert body["error"]["code"] == code, body
    return body["error"]


def _still_serving(server) -> None:
    r = server.submit(encode(sphere(1), "obj"), "ok.obj", {"cache": False})
    assert r.status_code == 202
    assert server.wait(r.json()["id"])["status"] == "succeeded"


def test_garbage_bytes(embedded):
    junk = bytes(range(256)) * 64
    for name in ("junk.obj", "junk.glb", "junk.ply", "junk.off"):
        err = _error(embedded.submit(junk, name), 422, "malformed_mesh")
        assert err["field"] == "file"
    _still_serving(embedded)


def test_truncated_glb(embedded):
    glb = encode(sphere(3), "glb")
    err = _error(embedded.submit(glb[: len(glb) // 2], "cut.glb"), 422, "malformed_mesh")
    assert "bytes" in err["message"]
    _still_serving(embedded)


def test_obj_with_nan_fails_the_job_clearly(embedded):
    m = sphere(1)
    v = m.vertices.copy()
    v[7] = [float("nan"), 0.0, 0.0]
    r = embedded.submit(obj_text(v, m.faces), "nan.obj", {"cache": False})
    assert r.status_code == 202
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "failed"
    assert job["error"]["code"] == "non_finite"
    assert "nan" in job["error"]["message"].lower()
    _still_serving(embedded)


def test_empty_inputs(embedded):
    _error(embedded.submit(b"", "empty.obj"), 422, "empty_upload")
    r = embedded.submit(b"# just a comment\nv 0 0 0\nv 1 0 0\n", "nofaces.obj",
                        {"cache": False})
    if r.status_code == 202:
        job = embedded.wait(r.json()["id"])
        assert job["status"] == "failed"
        assert job["error"]["code"] in ("empty_mesh", "no_faces")
    else:
        _error(r, 422)
    _still_serving(embedded)


def test_oversize_upload(embedded):
    big = b"v 0 0 0\n" * (9 * 1024 * 1024 // 8 + 10)  # > the fixture's 8 MiB limit
    err = _error(embedded.submit(big, "big.obj"), 413, "too_large")
    assert "MiB" in err["message"]
    _still_serving(embedded)


def test_unknown_format(embedded):
    err = _error(embedded.submit(b"hello", "mesh.xyz"), 415, "unsupported_format")
    assert ".obj" in err["message"]


def test_invalid_specs(embedded):
    data = encode(sphere(1), "obj")
    r = embedded.http.post("/v1/jobs", files={"file": ("a.obj", data)}, data={"spec": "{nope"})
    assert _error(r, 422, "invalid_spec")["field"] == "spec"
    err = _error(embedded.submit(data, "a.obj", {"methods": ["no_such_method"]}), 422,
                 "invalid_spec")
    assert err["field"] == "spec.methods.no_such_method"
    assert "lee2005" in err["message"]  # says what is known
    err = _error(embedded.submit(data, "a.obj", {"methods": {"lee2005": {"scales": "big"}}}),
                 422, "invalid_spec")
    assert err["field"].startswith("spec.methods.lee2005.scales")
    err = _error(embedded.submit(data, "a.obj", {"colour_by": "x"}), 422, "invalid_spec")
    assert "colour_by" in err["field"]
    err = _error(embedded.submit(data, "a.obj", {"color_by": "spectral"}), 422, "invalid_spec")
    assert err["field"] == "spec.color_by"
    _error(embedded.submit(data, "a.obj", {"colormap": "rainbow"}), 422, "invalid_spec")


def test_malformed_requests(embedded):
    _error(embedded.http.post("/v1/jobs", json={"a": 1}), 415, "unsupported_media_type")
    r = embedded.http.post("/v1/jobs", files={"spec": ("s.json", b"{}")})
    _error(r, 422)
    r = embedded.http.post("/v1/jobs", data={"spec": "{}"},
                           headers={"content-type": "multipart/form-data; boundary=x"})
    assert "multipart" in _error(r, 400, "bad_request")["message"]


def test_unknown_job_and_route(embedded):
    _error(embedded.http.get("/v1/jobs/deadbeef"), 404, "job_not_found")
    _error(embedded.http.delete("/v1/jobs/deadbeef"), 404, "job_not_found")
    _error(embedded.http.get("/v1/nothing-here"), 404, "not_found")
    _error(embedded.http.get("/v1/jobs", params={"limit": 0}), 422)
