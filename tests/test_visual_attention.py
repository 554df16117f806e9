"""Method visual_attention (Rouhafzay & Cretu) on built meshes: views, projection,
guided weights, occlusion test, SVM training, salient points through the pipeline."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest
import trimesh

from tests.meshes import bump_vertices, bumpy_sphere, encode
from workers.mesh.errors import MeshError
from workers.render import Renderer, mesh_colouring
from workers.saliency import methods
from workers.saliency.visual_attention import MethodParams, analyse
from workers.saliency.visual_attention.method import _render_view, extra_view
from workers.saliency.visual_attention.salient_points import select_salient_points

SMALL = dict(image_width=160, image_height=120, view_sets=[0])  # 4 views at 160×120
PATCH = 0.35  # angular radius of the red patch (rad)


def red_patch_sphere(direction=(1.0, 0.0, 0.0)) -> tuple[trimesh.Trimesh, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=4)
    d = np.asarray(direction, float)
    angle = np.arccos(np.clip(m.vertices @ d, -1, 1))
    colours = np.tile([128, 128, 128, 255], (len(m.vertices), 1)).astype(np.uint8)
    colours[angle < PATCH] = [230, 20, 20, 255]
    m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=colours)
    return m, angle


@pytest.fixture(scope="module")
def patch_run():
    m, angle = red_patch_sphere()
    return m, angle, analyse(m, MethodParams(**SMALL))


def test_registered_and_returns_a_valid_map():
    method = methods()["visual_attention"]
    mesh = bumpy_sphere(3)
    result = method.compute(mesh, method.params(**SMALL), lambda f, s: None)
    assert method.renders_colours and not method.animated
    v = result.values
    assert v.shape == (len(mesh.vertices),)
    assert np.all(np.isfinite(v)) and v.min() == 0.0 and v.max() == 1.0
    pts = result.salient_points
    assert len(pts.vertices) >= 1
    assert np.all((pts.vertices >= 0) & (pts.vertices < len(mesh.vertices)))
    assert len(np.unique(pts.vertices)) == len(pts.vertices)
    np.testing.assert_allclose(pts.positions, mesh.vertices[pts.vertices])
    # Deterministic: the same run again gives the same map and points.
    again = method.compute(mesh, method.params(**SMALL), lambda f, s: None)
    np.testing.assert_array_equal(again.values, v)
    np.testing.assert_array_equal(again.salient_points.vertices, pts.vertices)


def test_projected_point_lands_on_the_vertex_under_it():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    r = Renderer(mesh)
    p = MethodParams(**SMALL)
    view = _render_view(r, mesh_colouring(mesh), np.zeros(len(mesh.vertices)), 30.0, 20.0, p)
    px, _ = view.camera.project(mesh.vertices)
    facing = np.flatnonzero(mesh.vertices @ view.camera.basis[0] > 0.5)
    assert len(facing) > 20
    for v in facing:
        col, row = np.rint(px[v]).astype(int)
        # A saliency map lit at that one pixel selects it, and it projects back to v.
        smap = np.zeros(view.mask.shape)
        smap[row, col] = 1.0
        (sel,) = select_salient_points(smap, view.mask, p)
        assert tuple(sel) == (row, col)
        assert view.nearest[row, col] == v


def test_red_patch_lights_up_and_gets_the_points(patch_run):
    m, angle, res = patch_run
    patch = angle < PATCH
    # The view facing the patch (azimuth 90° looks from +x) has the highest Eq. 3 level.
    facing = int(np.flatnonzero((res.viewpoints == [90.0, 0.0]).all(axis=1))[0])
    assert int(np.argmax(res.levels)) == facing
    # Back-projected map: higher on the patch than off it.
    assert res.saliency[patch].mean() > 1.5 * res.saliency[~patch].mean()
    # With the 90% rule over the whole set, every salient point is on the patch.
    grey, _ = red_patch_sphere()
    grey.visual = trimesh.visual.ColorVisuals(grey, vertex_colors=[128, 128, 128, 255])
    res_set = analyse(m, MethodParams(**SMALL, point_scope="set"))
    assert len(res_set.points.vertices) >= 1
    assert np.all(angle[res_set.points.vertices] < PATCH)
    plain = analyse(grey, MethodParams(**SMALL, point_scope="set"))
    assert not np.all(angle[plain.points.vertices] < PATCH)


@pytest.mark.parametrize("weighting", ["euclidean", "ssim"])
def test_guided_weights_from_interest_points(patch_run, weighting):
    m, angle, _ = patch_run
    ids = np.flatnonzero(angle < 0.1)
    res = analyse(m, MethodParams(**SMALL, weighting=weighting,
                                  interest_points=m.vertices[ids].tolist()))
    assert res.mode == weighting
    by_view = {tuple(v): w for v, w in zip(map(tuple, res.viewpoints), res.weights,
                                           strict=False)}
    # The back view (270°, from −x) sees no interest point: equal weights there.
    assert set(by_view[(270.0, 0.0)].values()) == {1.0}
    w = by_view[(90.0, 0.0)]
    assert len(set(np.round(list(w.values()), 6))) > 1
    if weighting == "euclidean":
        # The brightest spots of a colour map are on the red patch, where the points are.
        best_colour = max(w["color"], w["dkl"])
        assert best_colour >= max(v for k, v in w.items() if k not in ("color", "dkl"))
    # Vertex ids give the same result as their positions.
    by_id = analyse(m, MethodParams(**SMALL, weighting=weighting, interest_points=ids.tolist()))
    np.testing.assert_allclose(by_id.saliency, res.saliency)
    # Guided weights change the map.
    assert not np.allclose(res.saliency, patch_run[2].saliency)


def test_interest_points_errors():
    m = bumpy_sphere(3)
    with pytest.raises(MeshError) as e:
        analyse(m, MethodParams(**SMALL, interest_points=[len(m.vertices) + 5]))
    assert e.value.code == "bad_interest_points"
    with pytest.raises(MeshError):
        analyse(m, MethodParams(**SMALL, weighting="ssim"))
    with pytest.raises(ValueError):
        MethodParams(interest_points=[[0.0, 1.0]])
    with pytest.raises(ValueError):
        MethodParams(view_sets=[18])


def test_extra_view_turns_45_degrees():
    assert extra_view((0.0, 0.0), (90.0, 0.0), 45.0, "y") == (45.0, 0.0)
    assert extra_view((330.0, 30.0), (60.0, 30.0), 45.0, "y") == (15.0, 30.0)
    az, el = extra_view((60.0, 0.0), (0.0, 90.0), 45.0, "y")  # meridian set: towards the top
    assert (round(az, 6), round(el, 6)) == (60.0, 45.0)


def test_occlusion_check_adds_views_for_a_torus_not_a_sphere():
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3,
                                   major_sections=48, minor_sections=16)
    res = analyse(torus, MethodParams(**SMALL))
    assert res.crossings.shape == (4, 10)
    assert res.crossings.max() > 2
    occluded = np.flatnonzero(res.crossings.max(axis=1) > 2)
    assert len(res.extra_views) == len(occluded) >= 1
    best = res.viewpoints[res.sets[res.best_set]]
    for az, el in res.extra_views:
        gaps = [abs(((az - b[0] + 180) % 360) - 180) for b in best]
        assert min(gaps) == pytest.approx(45.0) and el == 0.0
    sphere = analyse(trimesh.creation.icosphere(subdivisions=3), MethodParams(**SMALL))
    assert np.all(sphere.crossings == 2)
    assert len(sphere.extra_views) == 0
    # No occlusion rays, no extra views.
    none = analyse(torus, MethodParams(**SMALL, occlusion_rays=0))
    assert len(none.extra_views) == 0


def test_per_object_svm_with_interest_points():
    m = bumpy_sphere(4, direction=(1.0, 0.0, 0.0))
    bump = bump_vertices(m, (1.0, 0.0, 0.0), 0.25)
    res = analyse(m, MethodParams(**SMALL, weighting="svm", svm_points=5,
                                  interest_points=np.flatnonzero(bump).tolist()))
    assert res.mode == "svm"
    assert 1 <= len(res.points.vertices) <= 5
    assert res.saliency[bump].mean() > res.saliency[~bump].mean()


def _write_dataset(root, meshes):
    (root / "meshes").mkdir(parents=True)
    (root / "fixations").mkdir()
    for name, (mesh, salient) in meshes.items():
        with gzip.open(root / "meshes" / f"{name}.obj.gz", "wb") as fh:
            fh.write(encode(mesh, "obj"))
        n = mesh.vertex_normals
        rows = np.column_stack([mesh.vertices, n, salient * 2.0 + 0.1, salient.astype(float)])
        with gzip.open(root / "fixations" / f"{name}.txt.gz", "wt") as fh:
            np.savetxt(fh, rows, fmt="%.6f")


def test_train_attention_cli_writes_a_model_the_method_uses(tmp_path, monkeypatch, capsys):
    from service.cli import main

    data = {}
    for name, d in (("a", (1.0, 0.0, 0.0)), ("b", (0.0, 1.0, 0.0))):
        m = bumpy_sphere(3, direction=d)
        data[name] = (m, bump_vertices(m, d, 0.3))
    _write_dataset(tmp_path / "data", data)
    model = tmp_path / "va.joblib"
    assert main(["train-attention", str(tmp_path / "data"), "-o", str(model),
                 "--size", "160x120", "--view-sets", "0", "-q"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [o["name"] for o in summary["objects"]] == ["a", "b"]
    assert all(o["views"] >= 1 for o in summary["objects"])
    assert model.exists()

    test = bumpy_sphere(3, direction=(0.0, 0.0, 1.0))
    plain = analyse(test, MethodParams(**SMALL))
    assert plain.mode == "equal"
    monkeypatch.setenv("SALIENCE_ATTENTION_MODEL", str(model))
    used = analyse(test, MethodParams(**SMALL))
    assert used.mode == "svm"
    assert not np.allclose(used.saliency, plain.saliency)
    monkeypatch.setenv("SALIENCE_ATTENTION_MODEL", str(tmp_path / "missing.joblib"))
    with pytest.raises(MeshError) as e:
        analyse(test, MethodParams(**SMALL))
    assert e.value.code == "attention_model"


def test_pipeline_writes_salient_points_and_preserve_keeps_them(tmp_path):
    from workers.pipeline import run_pipeline
    from workers.spec import resolve_spec

    mesh = bumpy_sphere(4)
    path = tmp_path / "bump.ply"
    path.write_bytes(encode(mesh, "ply"))
    spec = resolve_spec({
        "methods": {"visual_attention": SMALL},
        "lods": [0.2],
        "simplifier": {"name": "preserve"},
        "thumbnail": None,
    })
    result = run_pipeline(path, "ply", spec, tmp_path / "out")
    assert "salient_points.json" in result.artifacts
    body = json.loads((tmp_path / "out" / "salient_points.json").read_text())
    points = body["visual_attention"]["points"]
    assert body["visual_attention"]["count"] == len(points) >= 1
    for p in points:
        assert set(p) >= {"vertex", "input_vertex", "position", "view", "pixel", "saliency"}
    lod = trimesh.load(tmp_path / "out" / "lod1.glb", force="mesh", process=False)
    assert len(lod.faces) < 0.5 * len(mesh.faces)
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(lod.vertices).query([p["position"] for p in points])
    assert dist.max() < 1e-5


def test_pipeline_renders_the_input_colours(tmp_path):
    from workers.pipeline import run_pipeline
    from workers.spec import resolve_spec

    m, angle = red_patch_sphere()
    path = tmp_path / "patch.ply"
    path.write_bytes(encode(m, "ply"))
    spec = resolve_spec({"methods": {"visual_attention": {**SMALL, "point_scope": "set"}},
                         "thumbnail": None})
    run_pipeline(path, "ply", spec, tmp_path / "out")
    points = json.loads((tmp_path / "out" / "salient_points.json").read_text())
    positions = np.array([p["position"] for p in points["visual_attention"]["points"]])
    unit = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    assert len(unit) >= 1 and np.all(np.arccos(np.clip(unit[:, 0], -1, 1)) < PATCH)


def test_preserve_nearest_neighbours_reading():
    from workers.simplify.guided import PreserveParams, preserved_vertices

    m = trimesh.creation.icosphere(subdivisions=3)
    v = m.vertices.copy()
    v[0] *= 1.02  # make one neighbour distance unique
    m = trimesh.Trimesh(v, m.faces, process=False)
    s = np.zeros(len(v))
    points, npn, locked = preserved_vertices(m, s, PreserveParams(points=[0, 40],
                                                                  neighbours="nearest"))
    assert list(points) == [0, 40]
    assert locked.sum() == 2 + npn.sum()
    assert locked[0] and locked[40]
    rings = preserved_vertices(m, s, PreserveParams(points=[0, 40], neighbours="rings"))[2]
    assert rings.sum() > locked.sum() and np.all(rings[locked])


def test_svm_training_keeps_to_the_sample_budget():
    from workers.saliency.visual_attention.method import train_pairs
    from workers.saliency.visual_attention.params import MAP_NAMES

    rng = np.random.default_rng(1)
    gt = np.zeros((16, 16))
    gt[4:12, 4:12] = 1.0
    pairs = [({k: rng.random((16, 16)) + gt for k in MAP_NAMES}, gt) for _ in range(40)]
    p = MethodParams(svm_size=(16, 16), svm_max_samples=200)
    assert train_pairs(pairs, p).n_train == 200  # 10 of the 40 views, 10 pixels per class
    p = MethodParams(svm_size=(16, 16), svm_max_samples=1600)
    assert train_pairs(pairs, p).n_train == 1600  # every view, 20 pixels per class
