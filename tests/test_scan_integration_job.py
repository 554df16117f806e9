"""The ``integrate`` job (002 Sec. 5.3): spec rules, the door's intake of scans, the
pipeline's artifacts and report, the CLI and the HTTP API, and bad input."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import trimesh

from service.intake.errors import IntakeError
from service.intake.prepare import Intake, Part, sniff
from tests.gltf_validator import assert_valid_glb
from tests.test_bad_input import _error
from tests.test_scan_integration import _scan
from workers import zipsafe
from workers.mesh.gltf_container import read_glb
from workers.spec import SpecError, resolve_spec


def _scans(tmp_path, far=False):
    """Two registered scans of a bumpy sphere (top and bottom, differently sampled, of
    different sizes) as PLY files; with ``far`` the second is moved away."""
    top, _ = _scan(4, (0, 0, 0), lambda c: c[:, 2] > -0.3, bump=True)
    bottom, _ = _scan(4, (17, 29, 41), lambda c: c[:, 2] < 0.3, bump=True)
    if far:
        bottom.vertices = bottom.vertices + [5.0, 0.0, 0.0]
    paths = []
    for name, m in (("a_top.ply", top), ("b_bottom.ply", bottom)):
        m.export(tmp_path / name)
        paths.append(tmp_path / name)
    return paths, top, bottom


SPEC = {"methods": ["spectral"], "integrate": {}}


@pytest.mark.parametrize("raw, field", [
    ({"integrate": {}}, "integrate"),  # learned (the default) has no per-scale maps
    ({"methods": ["spectral", "lee2005"], "integrate": {}}, "methods"),
    ({**SPEC, "lods": [0.5]}, "lods"),
    ({**SPEC, "smooth": {}}, "smooth"),
    ({**SPEC, "sample": {}}, "sample"),
    ({**SPEC, "integrate": {"overlap": 0}}, "integrate.overlap"),
    ({**SPEC, "integrate": {"icp_iterations": 2.5}}, "integrate.icp_iterations"),
    ({**SPEC, "segment": {"saliency": "lee2005"}}, "segment.saliency"),
])
def test_integrate_specs_that_cannot_run_name_the_field(raw, field):
    with pytest.raises(SpecError) as err:
        resolve_spec(raw)
    assert err.value.field == field


def test_an_integrate_spec_segments_each_scan_and_keeps_other_keys():
    spec = resolve_spec({**SPEC, "segment": {"beta": 1.0}})
    assert spec.segment.saliency == "spectral" and spec.segment.beta == 1.0
    assert spec.integrate.sphere == 1.5 and spec.thumbnail is None
    plain = resolve_spec({"methods": ["spectral"]})
    assert "integrate" not in plain.model_dump(mode="json")
    assert plain.cache_key("x", "zip") != resolve_spec(SPEC).cache_key("x", "zip")
    assert resolve_spec(SPEC).cache_key("x", "zip") != spec.cache_key("x", "zip")


def _parts(paths):
    return [sniff(Part(filename=p.name, path=p, size=p.stat().st_size)) for p in paths]


def _intake(tmp_path):
    count = iter(range(10**6))
    return Intake(lambda name: tmp_path / f"made{next(count)}_{name}", 1 << 30,
                  owns_parts=False)


def test_the_intake_packs_scans_of_different_sizes_and_refuses_one(tmp_path):
    paths, top, bottom = _scans(tmp_path)
    assert len(top.vertices) != len(bottom.vertices)
    # As frames, the two files would be refused: they do not share one connectivity.
    with pytest.raises(IntakeError) as err:
        _intake(tmp_path).prepare(_parts(paths))
    assert err.value.code == "frame_mismatch"
    f = _intake(tmp_path).prepare(_parts(paths), scans=True)
    assert f.format == "zip" and "(+1 scans)" in f.filename
    with zipfile.ZipFile(f.path) as zf:
        assert zf.namelist() == ["a_top.ply", "b_bottom.ply"]
    with pytest.raises(IntakeError) as err:
        _intake(tmp_path).prepare(_parts(paths[:1]), scans=True)
    assert (err.value.status, err.value.code, err.value.field) == (422, "too_few_scans", "file")


def _zip(tmp_path, members: dict[str, bytes]):
    path = tmp_path / "scans.zip"
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def test_a_zip_of_scans_is_checked_for_count_and_readable_members(tmp_path):
    one = trimesh.creation.icosphere(1).export(file_type="ply")
    for members, code in (
            ({"a.ply": one}, "too_few_scans"),
            ({f"s{k}.ply": one for k in range(zipsafe.MAX_SCANS + 1)}, "too_many_scans"),
            ({"a.ply": one, "b.ply": b"not a ply at all"}, "malformed_mesh"),
            ({"a.ply": one, "../b.ply": one}, "unsafe_archive")):
        path = _zip(tmp_path, members)
        with pytest.raises(IntakeError) as err:
            _intake(tmp_path).prepare(_parts([path]), scans=True)
        assert err.value.code == code, (code, err.value.message)
    path = _zip(tmp_path, {"a.ply": one, "b.ply": one})
    assert _intake(tmp_path).prepare(_parts([path]), scans=True).path == path


def test_cli_run_integrate_writes_the_point_set_and_report(tmp_path, capsys):
    from service.cli import main

    paths, top, bottom = _scans(tmp_path)
    out = tmp_path / "out"
    assert main(["run", *map(str, paths), "--integrate", "-m", "spectral", "-o", str(out),
                 "-q"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["artifacts"] == ["integrated.ply", "integrated.glb", "report.json"]
    cloud = trimesh.load(out / "integrated.ply", process=False)
    header = (out / "integrated.ply").read_bytes()[:400]
    assert b"property float nx" in header and b"property uchar salient" in header
    # The two scans overlap in a band: fewer points than both, more than either.
    assert max(len(top.vertices), len(bottom.vertices)) < len(cloud.vertices) < \
        len(top.vertices) + len(bottom.vertices)
    report = json.loads((out / "report.json").read_text())
    assert report["input"]["scans"] == ["a_top.ply", "b_bottom.ply"]
    scans = report["stats"]["scans"]
    assert [s["surface_vertices"] for s in scans] == [len(top.vertices), len(bottom.vertices)]
    assert all(0 < s["salient_share"] < 0.5 for s in scans)
    (step,) = report["integration"]["steps"]
    assert step["scan"] == 2 and min(step["overlap"]) > 0
    assert report["stats"]["points"] == len(cloud.vertices)
    assert {"load", "repair", "spectral", "segmentation", "integration",
            "export"} <= set(report["timings_s"])
    assert_valid_glb(out / "integrated.glb")
    gltf, binary = read_glb((out / "integrated.glb").read_bytes())
    (prim,) = gltf["meshes"][0]["primitives"]
    assert prim["mode"] == 0 and {"POSITION", "NORMAL", "COLOR_0", "_SALIENCY_SPECTRAL",
                                  "_SALIENT"} <= set(prim["attributes"])
    acc = gltf["accessors"][prim["attributes"]["_SALIENT"]]
    start = gltf["bufferViews"][acc["bufferView"]]["byteOffset"]
    salient = np.frombuffer(binary, np.float32, acc["count"], start)
    assert int(salient.sum()) == report["stats"]["salient_points"] > 0


def test_cli_run_integrate_refuses_one_scan_and_scans_that_do_not_overlap(tmp_path, capsys):
    from service.cli import main

    paths, _, _ = _scans(tmp_path, far=True)
    out = str(tmp_path / "out")
    assert main(["run", str(paths[0]), "--integrate", "-m", "spectral", "-o", out]) == 2
    assert "two or more registered scans" in capsys.readouterr().err
    assert main(["run", *map(str, paths), "--integrate", "-m", "spectral", "-o", out,
                 "-q"]) == 1
    err = capsys.readouterr().err
    assert "scan_integration" in err and "do not overlap" in err


def _post(server, files, spec):
    return server.http.post("/v1/jobs", files=[("file", (p.name, p.read_bytes()))
                                               for p in files],
                            data={"spec": json.dumps(spec)})


@pytest.mark.slow
def test_an_integration_job_over_http(embedded, tmp_path):
    paths, _, _ = _scans(tmp_path)
    r = _post(embedded, paths, {**SPEC, "cache": False})
    assert r.status_code == 202, r.text
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "succeeded", job
    names = {a["name"] for a in job["artifacts"]}
    assert names == {"integrated.ply", "integrated.glb", "report.json"}
    glb = embedded.http.get(f"/v1/jobs/{job['id']}/artifacts/integrated.glb")
    assert glb.headers["content-type"] == "model/gltf-binary"
    assert read_glb(glb.content)[0]["meshes"][0]["primitives"][0]["mode"] == 0
    # A zip of the same scans is the same job input.
    data = io.BytesIO()
    with zipfile.ZipFile(data, "w") as zf:
        for p in paths:
            zf.write(p, p.name)
    r = embedded.submit(data.getvalue(), "scans.zip", {**SPEC, "cache": False})
    assert r.status_code == 202, r.text
    assert embedded.wait(r.json()["id"])["status"] == "succeeded"


@pytest.mark.slow
def test_bad_integration_input_is_refused_or_fails_saying_why(embedded, tmp_path):
    paths, _, _ = _scans(tmp_path, far=True)
    err = _error(_post(embedded, paths[:1], SPEC), 422, "too_few_scans")
    assert err["field"] == "file"
    err = _error(_post(embedded, paths, {**SPEC, "lods": [0.5]}), 422, "invalid_spec")
    assert err["field"] == "spec.lods"
    err = _error(_post(embedded, paths, {"integrate": {}}), 422, "invalid_spec")
    assert err["field"] == "spec.integrate" and "per-scale" in err["message"]
    r = _post(embedded, paths, {**SPEC, "cache": False})
    assert r.status_code == 202, r.text
    job = embedded.wait(r.json()["id"])
    assert job["status"] == "failed"
    assert job["error"]["code"] == "scan_integration"
    assert "do not overlap" in job["error"]["message"]


def test_scans_of_very_different_sampling_get_a_note(tmp_path):
    from workers.pipeline import run_pipeline

    fine, _ = _scan(4, (0, 0, 0), lambda c: c[:, 2] > -0.3)
    coarse, _ = _scan(2, (17, 29, 41), lambda c: c[:, 2] < 0.3)
    path = _zip(tmp_path, {"a.ply": fine.export(file_type="ply"),
                           "b.ply": coarse.export(file_type="ply")})
    result = run_pipeline(path, "zip", resolve_spec(SPEC), tmp_path / "out")
    edges = [s["mean_edge_length"] for s in result.stats["scans"]]
    assert edges[1] > 3 * edges[0]
    assert any("mean edge lengths range" in n for n in result.stats["load_notes"])
