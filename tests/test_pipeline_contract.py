"""The method contract (``SaliencyResult``, capabilities on the registry entry) and the
one pipeline that serves static meshes and animations alike."""

from __future__ import annotations

import io
import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from pydantic import BaseModel

from tests.meshes import encode
from workers import saliency
from workers.pipeline import run_pipeline
from workers.saliency import Method, SaliencyResult, methods
from workers.spec import resolve_spec

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(image_width=160, image_height=120, view_sets=[0])  # visual_attention, 4 views
PATCH = 0.35  # angular radius of the red patch (rad)


def test_capabilities_are_declared_consistently_with_the_params():
    table = methods()
    for name, m in table.items():
        fields = m.params.model_fields
        assert m.animated == (m.compute_animation is not None), name
        if m.samples_frames:
            assert {"fps", "keyframes", "max_frames"} <= set(fields), name
        if m.oriented:
            assert "up" in fields, name
    assert table["animated"].animated and table["animated"].samples_frames
    assert table["visual_attention"].renders_colours and table["visual_attention"].oriented
    assert not any(table[n].animated or table[n].renders_colours
                   for n in ("lee2005", "spectral", "local_global", "global_rarity"))


def test_the_pipeline_probes_no_capabilities():
    for name in ("pipeline.py", "pipeline_lods.py"):
        source = (ROOT / "workers" / name).read_text()
        assert not re.search(r"\b(getattr|hasattr)\(", source), name


def _zip(frames: list[bytes], ext: str) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for k, data in enumerate(frames):
            z.writestr(f"f{k}.{ext}", data)
    return buf.getvalue()


def _two_frames(mesh: trimesh.Trimesh) -> bytes:
    moved = mesh.copy()
    moved.vertices = moved.vertices * 1.01
    return _zip([encode(mesh, "ply"), encode(moved, "ply")], "ply")


class _NoParams(BaseModel):
    pass


def _broken(values):
    """A registry entry whose compute breaks the contract with ``values(n)``."""
    return Method(name="broken", params=_NoParams, title="broken", reference="test",
                  compute=lambda mesh, params, progress: SaliencyResult(
                      values(len(mesh.vertices))))


@pytest.mark.parametrize("kind", ["static", "animation"])
@pytest.mark.parametrize("values, message", [
    (lambda n: np.full(n, np.nan), "returned non-finite saliency values"),
    (lambda n: np.zeros(n + 1), "returned shape"),
], ids=["nan", "shape"])
def test_a_method_breaking_the_contract_fails_the_job(tmp_path, monkeypatch, kind, values,
                                                      message):
    """Static methods on an animation get the same checks as on a static mesh."""
    monkeypatch.setitem(saliency.REGISTRY, "broken", _broken(values))
    mesh = trimesh.creation.icosphere(subdivisions=2)
    path = tmp_path / ("in.ply" if kind == "static" else "in.zip")
    path.write_bytes(encode(mesh, "ply") if kind == "static" else _two_frames(mesh))
    spec = resolve_spec({"methods": ["broken"], "thumbnail": None})
    with pytest.raises(RuntimeError, match=f"method broken {message}"):
        run_pipeline(path, "ply" if kind == "static" else "zip", spec, tmp_path / "out")


def _run_job(tmp_path, spec):
    """``spec`` on a two-frame upload through execute_job, as a worker runs it; the job
    record after."""
    import uuid

    from workers.config import load_settings
    from workers.context import make_context
    from workers.runner import execute_job

    ctx = make_context(load_settings(tmp_path / "data"))
    path = tmp_path / "in.zip"
    path.write_bytes(_two_frames(trimesh.creation.icosphere(subdivisions=2)))
    job_id = uuid.uuid4().hex
    ctx.store.create({"id": job_id, "owner": None, "spec": spec.model_dump(mode="json"),
                      "input_name": "in.zip", "input_format": "zip", "input_sha256": "0" * 64,
                      "input_size": path.stat().st_size, "input_path": str(path),
                      "cache_key": spec.cache_key("0" * 64, "zip")})
    execute_job(job_id, ctx)  # the pipeline runs in a forked child, as in a worker
    return ctx.store.get(job_id)


def test_a_broken_method_on_an_animation_is_a_failed_job_with_a_code(tmp_path, monkeypatch):
    monkeypatch.setitem(saliency.REGISTRY, "broken", _broken(lambda n: np.full(n, np.nan)))
    job = _run_job(tmp_path, resolve_spec({"methods": ["broken"], "thumbnail": None}))
    assert job["status"] == "failed"
    assert job["error_code"] == "internal_error"
    assert "method broken returned non-finite saliency values" in job["error_message"]


def test_an_unexpected_error_fails_the_job_without_internals(tmp_path, monkeypatch, capfd):
    secret = str(tmp_path / "private" / "model.bin")

    def crash(n):
        raise FileNotFoundError(2, "No such file or directory", secret)

    monkeypatch.setitem(saliency.REGISTRY, "broken", _broken(crash))
    job = _run_job(tmp_path, resolve_spec({"methods": ["broken"], "thumbnail": None}))
    assert job["status"] == "failed" and job["error_code"] == "internal_error"
    assert "FileNotFoundError" in job["error_message"]
    assert secret not in job["error_message"] and "private" not in job["error_message"]
    assert secret in capfd.readouterr().err  # the worker's log keeps the traceback


def red_patch_sphere() -> trimesh.Trimesh:
    """A grey sphere with a red disc around +x (as tests/test_visual_attention.py's)."""
    m = trimesh.creation.icosphere(subdivisions=4)
    angle = np.arccos(np.clip(m.vertices[:, 0], -1, 1))
    colours = np.tile([128, 128, 128, 255], (len(m.vertices), 1)).astype(np.uint8)
    colours[angle < PATCH] = [230, 20, 20, 255]
    m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=colours)
    return m


def test_visual_attention_on_an_animation_renders_colours_and_writes_salient_points(tmp_path):
    """A static method on an animation: frame 0's surface in the input's colours, and
    its salient points in salient_points.json (the red patch attracts them)."""
    path = tmp_path / "patch.zip"
    path.write_bytes(_two_frames(red_patch_sphere()))
    spec = resolve_spec({"methods": {"visual_attention": {**SMALL, "point_scope": "set"}},
                         "thumbnail": None})
    result = run_pipeline(path, "zip", spec, tmp_path / "out")
    assert {"animation.glb", "salient_points.json"} <= set(result.artifacts)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["saliency"]["visual_attention"]["computed_on"] == "frame 0"
    points = json.loads((tmp_path / "out" / "salient_points.json").read_text())
    positions = np.array([p["position"] for p in points["visual_attention"]["points"]])
    unit = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    assert len(unit) >= 1 and np.all(np.arccos(np.clip(unit[:, 0], -1, 1)) < PATCH)
