"""LOD chains through the pipeline: per-level GLBs, the MSFT_lod file, error reports."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh

from tests.gltf_validator import assert_all_valid
from tests.meshes import bumpy_sphere, encode
from workers.mesh.gltf_container import read_glb
from workers.pipeline import run_pipeline
from workers.spec import SpecError, resolve_spec


@pytest.fixture(scope="module")
def lod_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lods")
    path = tmp / "bump.ply"
    path.write_bytes(encode(bumpy_sphere(4), "ply"))
    spec = resolve_spec({"methods": ["lee2005"], "lods": [0.5, 0.1, {"faces": 500}]})
    result = run_pipeline(path, "ply", spec, tmp / "out")
    return tmp / "out", result


def test_every_level_is_written_and_valid(lod_run):
    out, result = lod_run
    for name in ("lod1.glb", "lod2.glb", "lod3.glb", "lods.glb"):
        assert name in result.artifacts
    assert_all_valid([out / n for n in ("saliency.glb", "lod1.glb", "lod2.glb", "lod3.glb",
                                        "lods.glb")])


def test_levels_hit_their_targets_and_carry_saliency(lod_run):
    out, result = lod_run
    surface_faces = result.stats["surface_faces"]
    for i, target in enumerate([surface_faces // 2, surface_faces // 10, 500], start=1):
        scene = trimesh.load(out / f"lod{i}.glb", process=False)
        mesh = next(iter(scene.geometry.values()))
        assert abs(len(mesh.faces) - target) <= max(0.01 * target, 2), (i, len(mesh.faces))
        sal = np.asarray(mesh.vertex_attributes["_SALIENCY_LEE2005"]).reshape(-1)
        assert sal.shape == (len(mesh.vertices),)
        assert 0 <= sal.min() and sal.max() <= 1 and sal.max() > 0.5


def test_levels_of_an_input_without_normals_are_welded(lod_run):
    """A PLY without normals: each level has one vertex per position (normals of its
    own), not the input's computed normals split at every corner, and no seams kept."""
    out, result = lod_run
    for i, level in enumerate(result.stats["lods"], start=1):
        mesh = next(iter(trimesh.load(out / f"lod{i}.glb", process=False).geometry.values()))
        assert len(mesh.vertices) == len(np.unique(mesh.vertices, axis=0)) == level["vertices"]
        assert level["seams_kept"] is None


def test_msft_lod_structure(lod_run):
    out, result = lod_run
    gltf, _ = read_glb((out / "lods.glb").read_bytes())
    assert "MSFT_lod" in gltf["extensionsUsed"]
    assert "MSFT_lod" not in gltf.get("extensionsRequired", [])
    root = gltf["nodes"][gltf["scenes"][0]["nodes"][0]]
    ids = root["extensions"]["MSFT_lod"]["ids"]
    assert len(ids) == 3 and len(gltf["scenes"][0]["nodes"]) == 1
    coverage = root["extras"]["MSFT_screencoverage"]
    assert len(coverage) == 4 and coverage == sorted(coverage, reverse=True)
    faces = [gltf["accessors"][gltf["meshes"][gltf["nodes"][n]["mesh"]]["primitives"][0]
                               ["indices"]]["count"] // 3
             for n in [gltf["scenes"][0]["nodes"][0], *ids]]
    assert faces == sorted(faces, reverse=True)
    # A client without MSFT_lod sees LOD0: the full mesh.
    scene = trimesh.load(io.BytesIO((out / "lods.glb").read_bytes()), file_type="glb",
                         process=False)
    shown = scene.to_geometry()
    assert len(shown.faces) == result.stats["input_faces"]


def test_error_report_per_level(lod_run):
    out, result = lod_run
    report = json.loads((out / "report.json").read_text())
    levels = report["lods"]
    assert [lv["level"] for lv in levels] == [1, 2, 3]
    means = [lv["hausdorff"]["mean"] for lv in levels]
    assert all(m > 0 for m in means) and means == sorted(means)  # coarser → larger error
    assert all(lv["notes"] == [] for lv in levels)
    assert result.stats["lods"] == levels


def test_a_qem_level_that_needed_the_engine_says_so(tmp_path):
    path = tmp_path / "cylinder.ply"
    path.write_bytes(encode(trimesh.creation.cylinder(radius=1, height=3, sections=128), "ply"))
    spec = resolve_spec({"methods": ["lee2005"], "lods": [0.2],
                         "simplifier": {"name": "qem", "saliency": "lee2005"}})  # fmt: skip
    run_pipeline(path, "ply", spec, tmp_path / "out")
    level = json.loads((tmp_path / "out" / "report.json").read_text())["lods"][0]
    assert abs(level["faces"] - level["target_faces"]) <= 2
    assert len(level["notes"]) == 1 and "fast-simplification stopped" in level["notes"][0]


def test_lod_spec_validation():
    with pytest.raises(SpecError) as e:
        resolve_spec({"lods": [0.1, 0.5]})
    assert e.value.field == "lods.1"
    with pytest.raises(SpecError) as e:
        resolve_spec({"lods": [1.5]})
    assert e.value.field == "lods.0"
    with pytest.raises(SpecError) as e:
        resolve_spec({"lods": [0.5], "simplifier": {"name": "nope"}})
    assert e.value.field == "simplifier.name"
    with pytest.raises(SpecError) as e:
        resolve_spec({"lods": [0.5], "simplifier": {"saliency": "spectral"}})
    assert e.value.field == "simplifier.saliency"
    with pytest.raises(SpecError) as e:
        resolve_spec({"simplifier": {"name": "qem"}})
    assert e.value.field == "lods"
    spec = resolve_spec({"lods": [0.5, {"faces": 100}]})
    assert spec.simplifier.name == "saliency_weighted" and spec.simplifier.saliency == "learned"
