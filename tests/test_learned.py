"""Method ``learned``: a model trained on fixations learns the rule behind them, the
features are invariant to translation, scale and to rotation with up/front rotated
too, training is deterministic, and a bad model file is a coded job error."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from tests.meshes import bumpy_sphere
from workers.mesh.errors import MeshError


def _bumps(seed: int, subdivisions: int = 4) -> trimesh.Trimesh:
    """A sphere with five Gaussian bumps in random directions (seeded)."""
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = m.vertices.copy()
    unit = v / np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(5):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        angle = np.arccos(np.clip(unit @ d, -1, 1))
        v += unit * (0.3 * np.exp(-(angle / 0.25) ** 2))[:, None]
    return trimesh.Trimesh(v, m.faces, process=False)


def _top_rule(mesh: trimesh.Trimesh) -> np.ndarray:
    """'Fixation time': high on bumps whose normal faces up, low elsewhere."""
    from workers.geometry.curvature import vertex_normals

    n = vertex_normals(mesh.vertices, mesh.faces)
    radius = np.linalg.norm(mesh.vertices, axis=1)
    return np.where((n[:, 1] > 0.5) & (radius > 1.08), 1.0, 0.02)


def _write_dataset(root, seeds=(1, 2, 3, 4)):
    (root / "meshes").mkdir(parents=True)
    (root / "fixations").mkdir()
    for s in seeds:
        mesh = _bumps(s)
        mesh.export(root / "meshes" / f"b{s}.obj")
        t = _top_rule(mesh)
        rows = np.column_stack([mesh.vertices, mesh.vertex_normals, t, (t > 0.5).astype(float)])
        # Rows in another order than the vertices, as in the real data.
        rows = rows[np.random.default_rng(s).permutation(len(rows))]
        np.savetxt(root / "fixations" / f"b{s}.txt", rows)


def _auc(scores, positive):
    from scipy.stats import rankdata

    r = rankdata(scores)
    n_pos = positive.sum()
    return (r[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * (len(r) - n_pos))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from service.cli import main

    root = tmp_path_factory.mktemp("learned")
    _write_dataset(root / "data")
    model = root / "model.npz"
    assert main(["train-saliency", str(root / "data"), "-o", str(model), "-q"]) == 0
    return root, model


def test_model_learns_the_rule_of_its_training_data(trained, monkeypatch):
    from workers.saliency.learned import Params, compute

    _, model = trained
    monkeypatch.setenv("SALIENCE_SALIENCY_MODEL", str(model))
    test = _bumps(99)  # a mesh no training set had
    s = compute(test, Params()).values
    assert s.shape == (len(test.vertices),) and s.min() == 0.0 and s.max() == 1.0
    assert _auc(s, _top_rule(test) > 0.5) > 0.9


def test_training_is_deterministic(trained, tmp_path, capsys):
    from service.cli import main

    root, model = trained
    again = tmp_path / "again.npz"
    capsys.readouterr()
    assert main(["train-saliency", str(root / "data"), "-o", str(again), "-q"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["meshes"] == ["b1", "b2", "b3", "b4"]
    assert again.read_bytes() == model.read_bytes()


def test_model_predicts_time_back_from_the_standardised_sqrt_target(trained, tmp_path):
    from workers.saliency.learned_model import load_model
    from workers.saliency.learned_training import sqrt_zero, target

    time = np.array([0.0, 0.0, 1.0, 4.0, 9.0])
    z = target(time)
    assert abs(z.mean()) < 1e-12 and abs(z.std() - 1.0) < 1e-12
    c = sqrt_zero([time])
    # Where time 0 lies on the standardised scale, and back: (z + c)² ∝ time.
    np.testing.assert_allclose(z[0], -c)
    back = (z + c) ** 2
    np.testing.assert_allclose(back / back[-1], time / time[-1], atol=1e-12)
    assert sqrt_zero([time, 4 * time, np.ones(3)]) == pytest.approx(c)  # constant: skipped

    _, model = trained
    m = load_model(model)
    assert m.sqrt_zero is not None and m.sqrt_zero > 0
    x = np.random.default_rng(0).normal(size=(50, len(m.features)))
    raw = m.predict(x)
    m.save(tmp_path / "copy.npz")
    np.testing.assert_array_equal(load_model(tmp_path / "copy.npz").predict(x), raw)
    m.sqrt_zero, shift = None, m.sqrt_zero
    np.testing.assert_allclose(raw, np.maximum(m.predict(x) + shift, 0.0) ** 2)


def test_invariant_to_translation_and_scale():
    from workers.saliency.learned import Params, compute

    mesh = _bumps(7)
    moved = trimesh.Trimesh(mesh.vertices * 3.7 + [10.0, -4.0, 2.5], mesh.faces, process=False)
    a, b = compute(mesh, Params()).values, compute(moved, Params()).values
    assert np.corrcoef(a, b)[0, 1] >= 0.99


def test_invariant_to_rotation_with_up_and_front_rotated():
    from scipy.spatial.transform import Rotation

    from workers.saliency.learned import Params, compute

    mesh = _bumps(8)
    r = Rotation.from_euler("xyz", [35, -70, 20], degrees=True).as_matrix()
    turned = trimesh.Trimesh(mesh.vertices @ r.T, mesh.faces, process=False)
    a = compute(mesh, Params()).values
    b = compute(turned, Params(up=tuple(r @ [0, 1.0, 0]), front=tuple(r @ [0, 0, 1.0]))).values
    assert np.corrcoef(a, b)[0, 1] >= 0.95
    # With the default axes the rotated mesh is read as another object.
    c = compute(turned, Params()).values
    assert np.corrcoef(a, c)[0, 1] < np.corrcoef(a, b)[0, 1]


def test_up_and_front_must_not_be_parallel():
    from pydantic import ValidationError

    from workers.saliency.learned import Params

    with pytest.raises(ValidationError):
        Params(up=(0, 1, 0), front=(0, 2, 0))
    with pytest.raises(ValidationError):
        Params(up=(0, 0, 0))


@pytest.mark.parametrize("content", [None, b"", b"not a zip at all", "truncated", "other"])
def test_bad_model_file_is_a_coded_error(trained, tmp_path, monkeypatch, content):
    from workers.saliency.learned import Params, compute
    from workers.saliency.learned_model import load_model

    _, model = trained
    path = tmp_path / "bad.npz"
    if content == "truncated":
        path.write_bytes(model.read_bytes()[: len(model.read_bytes()) // 2])
    elif content == "other":  # a valid npz that is not a model
        np.savez(path, x=np.arange(3))
    elif content is not None:
        path.write_bytes(content)
    monkeypatch.setenv("SALIENCE_SALIENCY_MODEL", str(path))
    with pytest.raises(MeshError) as e:
        compute(bumpy_sphere(3), Params())
    assert e.value.code == "saliency_model"
    assert str(path) in e.value.message
    assert load_model(model).predict(np.zeros((2, len(load_model(model).features)))).shape == (2,)


@pytest.mark.parametrize("field", ["sqrt_zero", "baseline", "value"])
def test_model_with_values_that_are_not_finite_is_refused(trained, tmp_path, field):
    from workers.saliency.learned_model import ModelError, load_model

    _, model = trained
    m = load_model(model)
    if field == "value":
        m.value = m.value.copy()
        m.value[3] = np.nan
    else:
        setattr(m, field, float("inf"))
    m.save(tmp_path / "bad.npz")
    with pytest.raises(ModelError, match="not finite"):
        load_model(tmp_path / "bad.npz")


def test_bad_model_fails_the_job_not_the_worker(trained, tmp_path, monkeypatch):
    from workers.pipeline import run_pipeline
    from workers.spec import resolve_spec

    monkeypatch.setenv("SALIENCE_SALIENCY_MODEL", str(tmp_path / "missing.npz"))
    mesh = tmp_path / "m.obj"
    bumpy_sphere(3).export(mesh)
    with pytest.raises(MeshError) as e:
        run_pipeline(mesh, "obj", resolve_spec({"methods": ["learned"]}), tmp_path / "out")
    assert e.value.code == "saliency_model"


def test_shipped_model_loads_and_matches_the_features():
    from workers.saliency.learned import SHIPPED_MODEL
    from workers.saliency.learned_features import FEATURE_NAMES
    from workers.saliency.learned_model import load_model

    model = load_model(SHIPPED_MODEL, FEATURE_NAMES)
    assert model.training["meshes"] and len(model.tree_start) > 10
    assert SHIPPED_MODEL.stat().st_size <= 20 * 1024 * 1024


def test_point_rows_compute_the_point_columns_as_a_mesh_does():
    """A point set with the mesh's vertices and normals gets the mesh's position,
    normal and neighbourhood features (ranks aside: a point has no area) and NaN
    where a surface is needed."""
    from workers.geometry.curvature import vertex_normals
    from workers.saliency.learned_features import (
        FEATURE_NAMES,
        NEIGHBOUR_COUNTS,
        POINT_COLUMNS,
        canonical_frame,
        point_rows,
        vertex_features,
    )

    mesh = _bumps(5)
    normals = vertex_normals(mesh.vertices, mesh.faces)
    on_mesh = vertex_features(mesh.vertices, mesh.faces)
    # Normals of any length, as in the data's files.
    on_points = point_rows(mesh.vertices * 2.0 + 1.0, normals * 6.0)
    cols = [c for c in POINT_COLUMNS if not FEATURE_NAMES[c].startswith("rank_")]
    np.testing.assert_allclose(on_points[:, cols], on_mesh[:, cols], atol=1e-4)
    ranks = [FEATURE_NAMES.index(n) for n in ("rank_y", "rank_z", "rank_abs_x")]
    assert all(np.corrcoef(on_points[:, c], on_mesh[:, c])[0, 1] > 0.99 for c in ranks)
    others = [c for c in range(len(FEATURE_NAMES)) if c not in POINT_COLUMNS]
    assert others and np.isnan(on_points[:, others]).all()
    assert not np.isnan(on_points[:, list(POINT_COLUMNS)]).any()
    # The neighbourhood displacement sees the bumps: positive where they stand out.
    disp = on_mesh[:, FEATURE_NAMES.index("knn_disp_64")]
    v = canonical_frame(mesh.vertices, (0, 1, 0), (0, 0, 1))
    assert np.corrcoef(disp, np.linalg.norm(v, axis=1))[0, 1] > 0.3
    # It is (p − mean of its k nearest others) · n, rows past the first chunk included.
    from scipy.spatial import cKDTree

    from workers.saliency.learned_features import neighbour_counts

    k = neighbour_counts(len(v))[NEIGHBOUR_COUNTS.index(64)]
    unit = vertex_normals(v, mesh.faces)
    for i in (0, len(v) // 2, len(v) - 1):
        nb = cKDTree(v).query(v[i], k=k + 1)[1][1:]
        assert disp[i] == pytest.approx((v[i] - v[nb].mean(axis=0)) @ unit[i], abs=1e-5)


def test_point_only_fixation_sets_train_the_model(tmp_path, capsys):
    """A fixation file without a mesh is a training set of points with normals."""
    from service.cli import main
    from workers.saliency.learned_model import load_model
    from workers.saliency.learned_training import ROWS_PER_MESH

    _write_dataset(tmp_path / "data", seeds=(1, 2))
    mesh = _bumps(3)
    t = _top_rule(mesh)
    rows = np.column_stack([mesh.vertices, mesh.vertex_normals, t, (t > 0.5).astype(float)])
    np.savetxt(tmp_path / "data" / "fixations" / "p3.txt", rows)
    capsys.readouterr()
    assert main(["train-saliency", str(tmp_path / "data"), "-o", str(tmp_path / "m.npz"),
                 "-q"]) == 0
    assert json.loads(capsys.readouterr().out)["meshes"] == ["b1", "b2", "p3"]
    used = {m["name"]: m for m in load_model(tmp_path / "m.npz").training["meshes"]}
    assert used["p3"]["rows"] == min(ROWS_PER_MESH, len(mesh.vertices))
    assert used["b1"]["weight"] == 1.0


def test_splat_visibility_sees_the_outside_and_agrees_with_ray_casting():
    """On a convex sphere every point faces about half the views and is seen by them;
    the points of a small sphere inside a larger one are never seen; on spheres that
    hide each other the point-splat visibility follows the ray-cast one (the mesh-only
    columns)."""
    from workers.geometry.curvature import vertex_normals
    from workers.saliency.learned_features import (
        FEATURE_NAMES,
        canonical_frame,
        splat_visibility,
        vertex_features,
    )

    sphere = trimesh.creation.icosphere(subdivisions=5)
    v = np.asarray(sphere.vertices)
    seen = splat_visibility(v, v.copy())[0]
    assert np.median(seen) == pytest.approx(0.5, abs=0.05) and seen.min() > 0.3
    inner = trimesh.creation.icosphere(subdivisions=4)
    both = np.concatenate([v, 0.3 * np.asarray(inner.vertices)])
    nrm = np.concatenate([v, np.asarray(inner.vertices)])
    seen = splat_visibility(both, nrm)[0]
    assert seen[len(v):].max() == 0.0 and np.median(seen[:len(v)]) > 0.4

    # Four overlapping spheres hide parts of each other.
    parts = [trimesh.creation.icosphere(subdivisions=4, radius=0.6) for _ in range(4)]
    for part, c in zip(parts, [(0, 0, 0), (0.9, 0, 0), (0, 0.9, 0), (0, 0, 0.9)], strict=True):
        part.apply_translation(c)
    mesh = trimesh.util.concatenate(parts)
    x = vertex_features(mesh.vertices, mesh.faces)
    for name, r in (("vis_all", 0.85), ("vis_front", 0.85), ("vis_top", 0.85),
                    ("frontalness", 0.7)):
        a, b = x[:, FEATURE_NAMES.index(name)], x[:, FEATURE_NAMES.index("p" + name)]
        assert np.corrcoef(a, b)[0, 1] > r, name
    # The same columns from the points alone (point_rows calls the same function).
    c = canonical_frame(mesh.vertices, (0, 1, 0), (0, 0, 1))
    alone = splat_visibility(c, vertex_normals(c, mesh.faces))[0]
    np.testing.assert_allclose(alone, x[:, FEATURE_NAMES.index("pvis_all")], atol=1e-6)


def test_point_thickness_measures_a_thin_plate():
    """Points sampled on both faces of a plate 2 × 2 × 0.06 (normals ±z): the point
    thickness of the faces' inner points is the plate's thickness."""
    from workers.saliency.learned_features import FEATURE_NAMES, point_rows

    rng = np.random.default_rng(0)
    xy = rng.uniform(-1.0, 1.0, size=(20_000, 2))
    top = np.arange(len(xy)) % 2 == 0
    pts = np.column_stack([xy, np.where(top, 0.03, -0.03)])
    nrm = np.column_stack([np.zeros((len(xy), 2)), np.where(top, 1.0, -1.0)])
    rows = point_rows(pts, nrm)
    inner = np.abs(xy).max(axis=1) < 0.8
    thick = rows[inner, FEATURE_NAMES.index("knn_thickness")]
    assert np.median(thick) == pytest.approx(0.06, rel=0.05)
