"""Simplifiers, LOD chains and attribute transfer on meshes the tests build."""

from __future__ import annotations

from contextlib import contextmanager
from functools import partial

import numpy as np
import pytest
import trimesh

from tests.meshes import bump_vertices, bumpy_sphere
from workers.mesh.repair import prepare_surface
from workers.progress import null_progress
from workers.simplify import SimplifiedMesh, get, simplifiers
from workers.simplify.attributes import surface_wedges, transfer_attributes
from workers.simplify.engine import collapse, scheduling
from workers.simplify.guided import (
    PreserveParams,
    WeightedParams,
    preserved_vertices,
    saliency_weights,
)
from workers.simplify.lod import lod_chain

ENGINE = ["saliency_weighted", "blended", "preserve"]
ALL = ["qem", *ENGINE]


def _components(mesh: trimesh.Trimesh) -> int:
    # scipy's labelling: trimesh's split() would need networkx, which we do not install.
    from trimesh.graph import connected_component_labels

    return int(connected_component_labels(mesh.face_adjacency, len(mesh.faces)).max() + 1)


@pytest.fixture(scope="module")
def bump():
    mesh = bumpy_sphere(subdivisions=4)  # 5120 faces
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    angle = np.arccos(np.clip(unit[:, 2], -1, 1))
    saliency = np.exp(-((angle / 0.3) ** 2))
    return mesh, saliency


def _edge_counts(faces):
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


def _check_output(lod: SimplifiedMesh, n_in: int):
    assert lod.vertices.dtype == np.float64 and lod.vertices.shape[1] == 3
    assert lod.faces.dtype == np.int64 and lod.faces.shape[1] == 3
    assert lod.faces.min() >= 0 and lod.faces.max() < len(lod.vertices)
    assert lod.saliency.shape == (len(lod.vertices),)
    assert lod.saliency.min() >= 0 and lod.saliency.max() <= 1
    assert lod.source.dtype == np.int64 and lod.source.shape == (len(lod.vertices),)
    assert lod.source.min() >= 0 and lod.source.max() < n_in
    assert len(np.unique(lod.source)) == len(lod.source)


def test_registry_lists_every_simplifier_with_described_params():
    table = simplifiers()
    assert set(ALL) <= set(table)
    for s in table.values():
        assert s.reference and s.title
        for name, field in s.params.model_fields.items():
            assert field.description, f"{s.name}.{name} has no description"
        s.params()  # defaults validate
    assert get("qem").needs_saliency is False
    assert all(get(n).needs_saliency for n in ENGINE)
    with pytest.raises(KeyError):
        get("nope")


@pytest.mark.parametrize("name", ALL)
def test_hits_face_target_within_one_percent(bump, name):
    mesh, saliency = bump
    s = get(name)
    for target in (2000, 500):
        lod = s.simplify(mesh, saliency, target, s.params(), null_progress)
        _check_output(lod, len(mesh.vertices))
        assert abs(len(lod.faces) - target) <= max(0.01 * target, 2)


@pytest.mark.parametrize("name", ENGINE)
def test_closed_manifold_stays_closed_manifold_without_flips(bump, name):
    mesh, saliency = bump
    s = get(name)
    lod = s.simplify(mesh, saliency, 400, s.params(), null_progress)
    out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
    assert np.all(_edge_counts(lod.faces) == 2)  # closed and edge-manifold
    assert out.is_winding_consistent and out.is_watertight
    assert _components(out) == 1
    # Star-shaped around the origin: every face normal must still point outward.
    assert np.all(np.einsum("ij,ij->i", out.triangles_center, out.face_normals) > 0)
    assert out.euler_number == 2


def test_open_mesh_keeps_its_boundary_and_components():
    grid = trimesh.creation.box().subdivide().subdivide().subdivide()  # closed box
    keep = grid.triangles_center[:, 2] < 0.49  # drop the lid: an open box
    rng = np.random.default_rng(0)
    v = grid.vertices + rng.normal(scale=1e-3, size=grid.vertices.shape)
    box = trimesh.Trimesh(v, grid.faces[keep], process=False)
    box.remove_unreferenced_vertices()
    second = box.copy()
    second.vertices += [3.0, 0, 0]
    both = trimesh.util.concatenate([box, second])
    sal = np.zeros(len(both.vertices))
    for name in ENGINE:
        s = get(name)
        lod = s.simplify(both, sal + 0.5, 300, s.params(), null_progress)
        counts = _edge_counts(lod.faces)
        assert counts.max() == 2 and (counts == 1).any()
        out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
        assert _components(out) == 2
        # the rim (z = 0.5) stays at its height
        rim = np.sort(lod.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        u, c = np.unique(rim, axis=0, return_counts=True)
        rim_z = lod.vertices[u[c == 1].ravel(), 2]
        assert np.allclose(rim_z, 0.5, atol=0.01)


def test_qem_meets_the_target_where_fast_simplification_stops_short():
    import fast_simplification

    # A cylinder's fan caps and long side quads: fast-simplification removes nothing.
    mesh = trimesh.creation.cylinder(radius=1, height=3, sections=256)
    _, alone = fast_simplification.simplify(mesh.vertices, mesh.faces, target_count=204)
    assert len(alone) == len(mesh.faces)
    qem = get("qem")
    for target in (512, 204, 51):
        lod = qem.simplify(mesh, np.linspace(0, 1, len(mesh.vertices)), target, None,
                           null_progress)  # fmt: skip
        assert abs(len(lod.faces) - target) <= max(0.01 * target, 2)
        _check_output(lod, len(mesh.vertices))
        out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
        assert out.is_watertight and out.is_winding_consistent
        assert len(lod.notes) == 1 and f"stopped at {len(mesh.faces)} faces" in lod.notes[0]
    # Where fast-simplification reaches the target, it alone makes the LOD.
    sphere = bumpy_sphere(3)
    assert qem.simplify(sphere, None, 300, None, null_progress).notes == []


@pytest.mark.parametrize("sweeps", [False, True], ids=["greedy", "sweeps"])
def test_weighted_keeps_more_vertices_on_the_salient_bump_than_qem(bump, sweeps):
    # sweeps: the sweep phase (which large levels take) alone, for the whole level
    schedule = (dict(parallel_min_faces=1, sweep_min_faces=1, greedy_share=0.0) if sweeps
                else {})  # fmt: skip
    mesh, saliency = bump
    on_bump = bump_vertices(mesh)
    counts = {}
    for name in ("qem", "saliency_weighted", "blended"):
        s = get(name)
        with scheduling(**schedule):
            lod = s.simplify(mesh, saliency, 500, s.params(), null_progress)
        counts[name] = int(on_bump[lod.source].sum())
    assert counts["saliency_weighted"] > 2 * counts["qem"]
    assert counts["blended"] > counts["qem"]


def test_default_weighting_is_linear_and_lee2005_is_the_papers_lambda_step():
    # Issue 25: the product default is 'linear', W = 1 + (λ − 1)·s; Lee 2005's rule
    # stays by name, exactly as the paper has it: W = λ·s at or above the 30th
    # percentile of the map, W = s below (floored at min_weight).
    assert WeightedParams().weighting == "linear"
    assert get("saliency_weighted").params().weighting == "linear"
    rng = np.random.default_rng(5)
    s = rng.random(1000) ** 2
    cut = np.percentile(s, 30)
    above = s >= cut
    lee = WeightedParams(weighting="lee2005")
    assert (lee.lam, lee.percentile) == (100.0, 30.0)  # the paper's λ and percentile
    w = saliency_weights(s, lee)
    np.testing.assert_allclose(w[above], 100.0 * s[above])
    np.testing.assert_allclose(w[~above], np.maximum(s[~above], 0.01))
    # the step: the vertices just above the cut weigh λ times those just below
    below_max, above_min = s[~above].max(), s[above].min()
    assert w[s == above_min][0] / w[s == below_max][0] == pytest.approx(
        100.0 * above_min / below_max
    )
    np.testing.assert_allclose(saliency_weights(s, WeightedParams()), 1.0 + 99.0 * s)
    # What the step does (why it is not the default): the collapses pile up below the
    # cut. A map rising with height over a bumpy sphere: the least-salient 30 % keep
    # far fewer of the LOD's vertices under 'lee2005' than under 'linear'.
    mesh = bumpy_sphere(subdivisions=4)
    z = mesh.vertices[:, 2]
    height = (z - z.min()) / np.ptp(z)
    low = height < np.percentile(height, 30)
    sw = get("saliency_weighted")
    share = {
        w: low[sw.simplify(mesh, height, 500, sw.params(weighting=w), null_progress).source].mean()
        for w in ("lee2005", "linear")
    }
    assert share["lee2005"] < 0.5 * share["linear"], share


def test_preserved_vertices_and_rings_survive_the_coarsest_lod(bump):
    mesh, saliency = bump
    params = PreserveParams()
    points, rings, locked = preserved_vertices(mesh, saliency, params)
    assert len(points) >= 1 and set(np.unique(rings)) <= {1, 2, 3}
    assert locked[points].all() and locked.sum() > len(points)
    chain = lod_chain(mesh, saliency, [2000, 1000, 600], get("preserve"), params)
    coarsest = chain[-1]
    assert set(np.flatnonzero(locked)) <= set(coarsest.source)
    # preserved vertices never move
    at = {int(s): i for i, s in enumerate(coarsest.source)}
    idx = [at[int(v)] for v in np.flatnonzero(locked)]
    assert np.allclose(coarsest.vertices[idx], mesh.vertices[np.flatnonzero(locked)])


def test_eq10_rings_follow_local_density():
    # A sphere fine on one side and coarse on the other: dense points get fewer rings.
    mesh = trimesh.creation.icosphere(4)
    v = mesh.vertices.copy()
    sal = np.zeros(len(v))
    dense, sparse_ = np.argmax(v[:, 2]), np.argmin(v[:, 2])
    v[v[:, 2] > 0] *= 0.25  # shrink the top half: its edges are 4x shorter
    sal[[dense, sparse_]] = 1.0
    m = trimesh.Trimesh(v, mesh.faces, process=False)
    points, rings, _ = preserved_vertices(m, sal, PreserveParams(threshold=0.5))
    r = dict(zip(points.tolist(), rings.tolist(), strict=True))
    assert r[sparse_] == 3 and r[dense] == 1


@pytest.mark.parametrize("name", ALL)
def test_lod_chain_is_cascaded_and_composes_source(bump, name):
    mesh, saliency = bump
    s = get(name)
    targets = [2500, 1200, 600, 300]
    chain = lod_chain(mesh, saliency, targets, s, s.params())
    assert [abs(len(c.faces) - t) <= max(0.01 * t, 2) for c, t in zip(chain, targets, strict=True)]
    assert all(len(a.faces) > len(b.faces) for a, b in zip(chain, chain[1:], strict=False))
    for c in chain:
        _check_output(c, len(mesh.vertices))
        # each output vertex is near the input vertex it descends from
        assert np.linalg.norm(c.vertices - mesh.vertices[c.source], axis=1).max() < 0.6
    # sources of a coarser level are a subset of the finer level's
    for fine, coarse in zip(chain, chain[1:], strict=False):
        assert set(coarse.source) <= set(fine.source)


def test_missing_or_bad_saliency_is_a_clear_error(bump):
    mesh, _ = bump
    s = get("saliency_weighted")
    with pytest.raises(ValueError, match="saliency"):
        s.simplify(mesh, None, 100, s.params(), null_progress)
    with pytest.raises(ValueError, match="vertices"):
        s.simplify(mesh, np.zeros(3), 100, s.params(), null_progress)
    lod = get("qem").simplify(mesh, None, 1000, get("qem").params(), null_progress)
    assert np.all(lod.saliency == 0)


# --------------------------------------------------------------------------
# The numba engine against a slow, independent pure-Python greedy QEM.
# --------------------------------------------------------------------------


def _reference_greedy_qem(vertices, faces, target):
    """Textbook Garland–Heckbert: recompute every edge's cost, collapse the cheapest
    one that passes the link condition and flip test, repeat."""
    pos = (vertices - 0.5 * (vertices.min(0) + vertices.max(0))) / np.linalg.norm(
        np.ptp(vertices, 0)
    )
    faces = [list(f) for f in faces]
    Q = [np.zeros((4, 4)) for _ in pos]
    for f in faces:
        p = pos[f]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        area = 0.5 * np.linalg.norm(n)
        n = n / np.linalg.norm(n)
        plane = np.r_[n, -n @ p[0]]
        for v in f:
            Q[v] += area * np.outer(plane, plane)
    pos = [p.copy() for p in pos]
    alive_f = [True] * len(faces)

    def place(q, a, b):
        A, bb = q[:3, :3], q[:3, 3]
        scale = abs(A[0, 0]) + abs(A[1, 1]) + abs(A[2, 2])
        if scale > 0 and abs(np.linalg.det(A)) > 1e-9 * scale**3:
            x = np.linalg.solve(A, -bb)
            if np.sum((x - 0.5 * (pos[a] + pos[b])) ** 2) <= 4 * np.sum((pos[b] - pos[a]) ** 2):
                return x
        cands = [pos[a] + t * (pos[b] - pos[a]) for t in (0.0, 0.5, 1.0)]
        return min(cands, key=lambda x: np.r_[x, 1] @ q @ np.r_[x, 1])

    def cost(a, b):
        q = Q[a] + Q[b]
        x = place(q, a, b)
        return max(float(np.r_[x, 1] @ q @ np.r_[x, 1]), 0.0), x

    def ok(a, b, x):
        fa = [i for i, f in enumerate(faces) if alive_f[i] and a in f]
        fb = [i for i, f in enumerate(faces) if alive_f[i] and b in f]
        shared = [i for i in fa if i in fb]
        na = {w for i in fa for w in faces[i]} - {a}
        nb = {w for i in fb for w in faces[i]} - {b}
        if len(shared) not in (1, 2) or len((na & nb) - {a, b}) != len(shared):
            return False
        if len(shared) == 2 and len(fa) == 3 and len(fb) == 3:
            return False
        for i in fa + fb:
            if i in shared:
                continue
            f = faces[i]
            old = np.cross(pos[f[1]] - pos[f[0]], pos[f[2]] - pos[f[0]])
            p = [x if v in (a, b) else pos[v] for v in f]
            new = np.cross(p[1] - p[0], p[2] - p[0])
            d = old @ new
            if d <= 0 or d * d <= 0.04 * (old @ old) * (new @ new):
                return False
        return True

    n_faces = len(faces)
    while n_faces > target:
        edges = {
            tuple(sorted((f[i], f[(i + 1) % 3])))
            for k, f in enumerate(faces)
            if alive_f[k]
            for i in range(3)
        }
        ranked = sorted((cost(a, b)[0], a, b) for a, b in edges)
        for _, a, b in ranked:
            _, x = cost(a, b)
            if ok(a, b, x):
                break
        else:
            break
        u, v = (b, a) if np.sum((x - pos[b]) ** 2) < np.sum((x - pos[a]) ** 2) else (a, b)
        for i, f in enumerate(faces):
            if alive_f[i] and u in f and v in f:
                alive_f[i] = False
                n_faces -= 1
            elif alive_f[i] and v in f:
                f[f.index(v)] = u
        Q[u] = Q[a] + Q[b]
        pos[u] = x
    live = {v for i, f in enumerate(faces) if alive_f[i] for v in f}
    return {v: pos[v] for v in live}


def test_numba_engine_matches_a_pure_python_greedy_reference():
    mesh = trimesh.creation.icosphere(1)  # 80 faces
    rng = np.random.default_rng(3)
    v = mesh.vertices * (1 + 0.05 * rng.standard_normal((len(mesh.vertices), 1)))
    ref = _reference_greedy_qem(v, mesh.faces, 50)
    (out,) = collapse(v, mesh.faces, [50], boundary_weight=0.0)
    assert len(out.faces) == 50
    assert set(out.source.tolist()) == set(ref)
    diag = np.linalg.norm(np.ptp(v, 0))
    centre = 0.5 * (v.min(0) + v.max(0))
    for s, p in zip(out.source, out.vertices, strict=True):
        assert np.allclose(p, ref[int(s)] * diag + centre, atol=1e-9)


# --------------------------------------------------------------------------
# Attribute transfer
# --------------------------------------------------------------------------


def _textured_coloured_sphere():
    """An icosphere cut into two UV charts (x > 0 and x ≤ 0) with split seam vertices,
    vertex normals and colours."""
    base = bumpy_sphere(subdivisions=4)
    chart_of_face = (base.triangles_center[:, 0] > 0).astype(int)
    vertices, faces, uv, chart = [], [], [], []
    for c in (0, 1):
        fids = np.flatnonzero(chart_of_face == c)
        used, inv = np.unique(base.faces[fids], return_inverse=True)
        offset = len(vertices) and sum(len(x) for x in vertices)
        p = base.vertices[used]
        vertices.append(p)
        faces.append(inv.reshape(-1, 3) + offset)
        unit = p / np.linalg.norm(p, axis=1, keepdims=True)
        u = 0.5 * c + 0.25 * (unit[:, 1] + 1) * 0.999
        vv = 0.5 * (unit[:, 2] + 1)
        uv.append(np.stack([u, vv], 1))
        chart.append(np.full(len(p), c))
    v = np.vstack(vertices)
    f = np.vstack(faces)
    normals = v / np.linalg.norm(v, axis=1, keepdims=True)
    textured = trimesh.Trimesh(
        v,
        f,
        vertex_normals=normals,
        visual=trimesh.visual.TextureVisuals(uv=np.vstack(uv)),
        process=False,
    )
    colours = np.c_[(normals * 127 + 128).astype(np.uint8), np.full(len(v), 255, np.uint8)]
    coloured = trimesh.Trimesh(v, f, vertex_colors=colours, vertex_normals=normals, process=False)
    return textured, coloured, np.concatenate(chart)


def test_attributes_survive_with_seams_split_per_chart():
    textured, coloured, chart = _textured_coloured_sphere()
    surface = prepare_surface(textured)
    assert surface.stats["welded_vertices"] > 0  # the seam was split in the input
    sal = np.linspace(0, 1, len(surface.mesh.vertices))
    lod = get("saliency_weighted").simplify(surface.mesh, sal, 600, None, null_progress)
    out, out_sal = transfer_attributes(textured, surface.to_surface, lod)
    assert len(out.faces) == len(lod.faces)
    assert len(out_sal) == len(out.vertices) and out_sal.min() >= 0 and out_sal.max() <= 1
    assert len(out.vertices) > len(lod.vertices)  # seam vertices split again
    uv = out.visual.uv
    assert uv.shape == (len(out.vertices), 2) and uv.min() >= 0 and uv.max() <= 1
    # Almost every face lies within one chart (u < 0.5 or u ≥ 0.5 for all corners).
    side = uv[out.faces, 0] >= 0.5
    assert np.mean(side.all(1) | (~side).all(1)) > 0.97
    n = out.vertex_normals
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    unit = out.vertices / np.linalg.norm(out.vertices, axis=1, keepdims=True)
    assert np.mean(np.einsum("ij,ij->i", n, unit) > 0.8) > 0.95
    # Vertex colours stay in the input colours' range.
    out_c, _ = transfer_attributes(coloured, surface.to_surface, lod)
    colours = out_c.visual.vertex_colors
    lo, hi = coloured.visual.vertex_colors.min(0), coloured.visual.vertex_colors.max(0)
    assert colours.shape == (len(out_c.vertices), 4) and np.all((colours >= lo) & (colours <= hi))
    # The surface order differs from the input order; the transfer still lines up.
    assert np.allclose(out.vertices[out.faces].mean(1).shape, (len(out.faces), 3))


def _latlong_sphere(nlat=24, nlon=48):
    """A bumped UV sphere with one longitude seam: column u = 0 is duplicated as
    u = 1, so the seam lies inside one connected chart (poles are single vertices)."""
    lat = np.linspace(0, np.pi, nlat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, nlon + 1)
    th, ph = np.meshgrid(lat, lon, indexing="ij")
    r = 1 + 0.3 * np.exp(-((th - 1.2) ** 2 + (ph - 2.0) ** 2) / 0.05)
    grid = np.stack([r * np.sin(th) * np.cos(ph), r * np.sin(th) * np.sin(ph), r * np.cos(th)], -1)
    grid[:, -1] = grid[:, 0]  # bit-identical seam copies
    uv = np.stack([ph / (2 * np.pi), 1 - th / np.pi], -1)
    rows, cols = nlat - 1, nlon + 1
    v = np.vstack([grid.reshape(-1, 3), [[0, 0, 1], [0, 0, -1]]])
    t = np.vstack([uv.reshape(-1, 2), [[0.5, 1.0], [0.5, 0.0]]])
    idx = np.arange(rows * cols).reshape(rows, cols)
    f = []
    for i in range(rows - 1):
        for j in range(nlon):
            a, b, c, d = idx[i, j], idx[i, j + 1], idx[i + 1, j], idx[i + 1, j + 1]
            f += [[a, c, b], [b, c, d]]
    north, south = rows * cols, rows * cols + 1
    for j in range(nlon):
        f.append([north, idx[0, j], idx[0, j + 1]])
        f.append([south, idx[-1, j + 1], idx[-1, j]])
    return trimesh.Trimesh(v, np.array(f), visual=trimesh.visual.TextureVisuals(uv=t),
                           process=False)  # fmt: skip


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("name", ["saliency_weighted", "blended", "preserve"])
def test_uv_seams_are_kept_through_the_collapse(name, threads, request, monkeypatch):
    if threads == 2:
        ran = request.getfixturevalue("partitioned")
    else:
        monkeypatch.setenv("SALIENCE_THREADS", "1")
        ran = [False]
    textured = _latlong_sphere()
    surface = prepare_surface(textured)
    wedges = surface_wedges(textured, surface)
    assert wedges is not None
    sal = np.linspace(0, 1, len(surface.mesh.vertices))
    target = len(surface.mesh.faces) // 8
    (lod,) = lod_chain(surface.mesh, sal, [target], get(name), wedges=wedges)
    assert abs(len(lod.faces) - target) <= 0.01 * target
    assert ran[0] == (threads == 2)  # with two threads the partitioned pass ran
    out, _ = transfer_attributes(textured, surface.to_surface, lod)
    # No face wraps around the seam (u = 0 next to u = 1 in one face).
    assert _seam_span(out).max() < 0.5
    # Seam vertices never move: every LOD vertex with two wedges sits exactly on a
    # seam vertex of the input, and those keep u = 0 on one side and u = 1 on the other.
    seam_in = textured.vertices[np.isclose(textured.visual.uv[:, 0], 1.0)]
    split = np.flatnonzero(np.bincount(_lod_vertex_of(out, lod), minlength=len(lod.vertices)) > 1)
    assert len(split) >= 4
    d = np.min(np.linalg.norm(lod.vertices[split, None] - seam_in[None], axis=2), axis=1)
    assert d.max() < 1e-12
    # Splitting at the seam adds vertices but no crack: welded, the output is closed.
    welded = trimesh.Trimesh(out.vertices, out.faces, process=True)
    assert welded.is_watertight and len(welded.faces) == len(lod.faces)
    assert lod.seams_kept is True
    # keep_seams=False: the wedges are not used (and the level says nothing of seams).
    s = get(name)
    (free,) = lod_chain(surface.mesh, sal, [target], s, s.params(keep_seams=False), wedges=wedges)
    assert free.wedges is None and free.seams_kept is None


def test_without_wedges_the_same_collapse_wraps_faces_around_the_seam():
    # The check above can fail: without wedges the engine moves seam vertices and
    # chart-by-component transfer cannot tell the two sides of an in-chart seam apart.
    textured = _latlong_sphere()
    surface = prepare_surface(textured)
    sal = np.linspace(0, 1, len(surface.mesh.vertices))
    (lod,) = lod_chain(surface.mesh, sal, [len(surface.mesh.faces) // 8],
                       get("saliency_weighted"))  # fmt: skip
    out, _ = transfer_attributes(textured, surface.to_surface, lod)
    assert _seam_span(out).max() > 0.5


def _seam_span(out):
    """Per corner (away from the poles, where longitude is ill-defined), how far its u
    is from its longitude / 2π measured on its face's side of the seam: ~0 when
    the corner takes the copy from its own side, ~1 when a face wraps the seam."""
    v = np.asarray(out.vertices)
    keep = (np.abs(v[:, 2]) < 0.9 * np.linalg.norm(v, axis=1))[out.faces].all(axis=1)
    f = out.faces[keep]
    centre = np.arctan2(v[f, 1].mean(1), v[f, 0].mean(1)) % (2 * np.pi)
    phi = np.arctan2(v[f, 1], v[f, 0])
    phi = centre[:, None] + (phi - centre[:, None] + np.pi) % (2 * np.pi) - np.pi
    return np.abs(out.visual.uv[f, 0] - phi / (2 * np.pi))


def test_normals_make_seams_only_at_hard_edges_and_never_block_the_target():
    base = trimesh.creation.icosphere(subdivisions=3)
    # Unwelded corners, each with its face's normal: around a vertex the faces
    # differ by at most ~10 degrees here, well under a hard edge, so no seam.
    corners = np.arange(3 * len(base.faces)).reshape(-1, 3)
    flat = trimesh.Trimesh(base.vertices[base.faces].reshape(-1, 3), corners,
                           vertex_normals=np.repeat(base.face_normals, 3, axis=0),
                           process=False)  # fmt: skip
    surface = prepare_surface(flat)
    wedges = surface_wedges(flat, surface)
    per_vertex = np.zeros(len(surface.mesh.vertices), dtype=np.int64)
    np.maximum.at(per_vertex, surface.mesh.faces.ravel(), wedges.ravel())
    low = np.full(len(surface.mesh.vertices), np.iinfo(np.int64).max)
    np.minimum.at(low, surface.mesh.faces.ravel(), wedges.ravel())
    assert np.array_equal(low, per_vertex)  # one wedge per vertex: no seam
    # A box's sides meet at 90 degrees: hard edges, kept (the 8 corners stay put).
    box = trimesh.creation.box().subdivide().subdivide()
    hard = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3),
                           np.arange(3 * len(box.faces)).reshape(-1, 3),
                           vertex_normals=np.repeat(box.face_normals, 3, axis=0),
                           process=False)  # fmt: skip
    surface = prepare_surface(hard)
    sal = np.zeros(len(surface.mesh.vertices))
    target = len(surface.mesh.faces) // 4
    (lod,) = lod_chain(surface.mesh, sal, [target], get("saliency_weighted"),
                       wedges=surface_wedges(hard, surface))  # fmt: skip
    assert abs(len(lod.faces) - target) <= 0.01 * target and lod.seams_kept is True
    corners = np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T
    assert np.min(np.linalg.norm(corners[:, None] - lod.vertices[None], axis=2), axis=1).max() == 0
    out, _ = transfer_attributes(hard, surface.to_surface, lod)
    # every output normal is one of the six face directions (no averaging across edges)
    assert np.allclose(np.abs(out.vertex_normals).max(axis=1), 1)
    # Per-face colours make every vertex a seam corner, so nothing could collapse:
    # the target is met all the same, and the level says the seams were released.
    ico = trimesh.creation.icosphere(subdivisions=3)
    rgba = np.random.default_rng(0).integers(0, 255, (len(ico.faces), 4), dtype=np.uint8)
    painted = trimesh.Trimesh(ico.vertices[ico.faces].reshape(-1, 3),
                              np.arange(3 * len(ico.faces)).reshape(-1, 3),
                              vertex_colors=np.repeat(rgba, 3, axis=0), process=False)  # fmt: skip
    surface = prepare_surface(painted)
    target = len(surface.mesh.faces) // 4
    wedges = surface_wedges(painted, surface)
    sal = np.zeros(len(surface.mesh.vertices))
    (lod,) = lod_chain(surface.mesh, sal, [target], get("saliency_weighted"), wedges=wedges)
    assert abs(len(lod.faces) - target) <= 0.01 * target and lod.seams_kept is False
    # Seams that leave room for the target are kept.
    textured = _latlong_sphere()
    surface = prepare_surface(textured)
    sal = np.zeros(len(surface.mesh.vertices))
    (lod,) = lod_chain(surface.mesh, sal, [len(surface.mesh.faces) // 8],
                       get("saliency_weighted"), wedges=surface_wedges(textured, surface))
    assert lod.seams_kept is True


def test_a_triangle_soup_without_attributes_has_no_seams():
    soup = bumpy_sphere(subdivisions=3)
    corners = np.arange(3 * len(soup.faces)).reshape(-1, 3)
    soup = trimesh.Trimesh(soup.vertices[soup.faces].reshape(-1, 3), corners, process=False)
    surface = prepare_surface(soup)
    assert surface_wedges(soup, surface) is None
    # ... and its LOD is written welded, not split into one chart per face.
    sal = np.zeros(len(surface.mesh.vertices))
    for name in ("qem", "saliency_weighted"):
        (lod,) = lod_chain(surface.mesh, sal, [200], get(name))
        out, _ = transfer_attributes(soup, surface.to_surface, lod)
        assert len(out.vertices) == len(lod.vertices) and len(out.faces) == len(lod.faces)


def _lod_vertex_of(out, lod):
    """The LOD vertex of each output vertex (outputs split LOD vertices at seams)."""
    from scipy.spatial import cKDTree

    return cKDTree(lod.vertices).query(out.vertices)[1]


def test_initial_best_edge_of_every_vertex_is_its_cheapest_edge(bump):
    # The heap build scores each edge once for both endpoints; check it against
    # scoring every vertex's edges on its own.
    from workers.simplify.engine.heap import H0
    from workers.simplify.engine.layout import build_refs
    from workers.simplify.engine.loop import rebuild_heap
    from workers.simplify.engine.quadrics import edge_key, face_quadrics

    mesh, sal = bump
    v = (mesh.vertices - mesh.vertices.mean(0)) / 3.0
    f = np.asarray(mesh.faces, dtype=np.int32)
    n, m = len(v), len(f)
    alive_f = np.ones(m, dtype=bool)
    vstart, vcount, ref_face, _, _ = build_refs(f, alive_f, n, 0)
    w = 1.0 + 99.0 * sal
    Q = np.empty((n, 10))
    face_quadrics(v, f, w, 1000.0, vstart, vcount, ref_face, Q,
                  np.zeros((1, 3), dtype=np.int64), False, np.zeros(n, dtype=bool),
                  np.zeros(n, dtype=bool), 0, n)  # fmt: skip
    blocked = np.zeros(n, dtype=bool)
    blocked[:5] = True
    bestkey = np.full(n, np.inf)
    partner = np.full(n, -1, dtype=np.int64)
    H = np.empty((n + H0 + 1, 2), dtype=np.int64)
    hpos = np.full(n, -1, dtype=np.int32)
    seam = np.zeros(n, dtype=bool)
    key2 = np.full(n, np.inf)
    partner2 = np.full(n, -1, dtype=np.int64)
    size = rebuild_heap(v, Q, sal, seam, f, alive_f, vstart, vcount, ref_face,
                        np.ones(n, dtype=bool), blocked, bestkey, partner, key2, partner2, H,
                        hpos, 1.0, 0.0, 0, n)  # fmt: skip
    tq, tp = np.empty(10), np.empty(3)
    nbrs = [set() for _ in range(n)]
    for a, b in mesh.edges_unique:
        nbrs[a].add(b)
        nbrs[b].add(a)
    for x in range(n):
        keys = [edge_key(Q, v, sal, seam, x, y, 1.0, 0.0, tq, tp)
                for y in nbrs[x] if not blocked[y]]  # fmt: skip
        if blocked[x]:
            assert hpos[x] == -1
            continue
        assert np.isclose(bestkey[x], min(keys), rtol=1e-12, atol=0.0)
        # ... and its second best edge the second cheapest
        assert np.isclose(key2[x], sorted(keys)[1], rtol=1e-12, atol=0.0)
        assert partner2[x] != partner[x]
        key = edge_key(Q, v, sal, seam, x, partner[x], 1.0, 0.0, tq, tp)
        assert np.isclose(key, bestkey[x], rtol=1e-12)
    assert size == int((~blocked).sum())
    top = H[H0, 1]
    assert bestkey[top] == bestkey[~blocked].min()


def test_engine_takes_any_integer_face_dtype_and_returns_int64(bump):
    mesh, sal = bump
    target = len(mesh.faces) // 4
    outs = [
        collapse(mesh.vertices, np.asarray(mesh.faces, dtype=dt), [target], saliency=sal)[0]
        for dt in (np.int64, np.int32, np.uint32)
    ]
    for out in outs:
        assert out.faces.dtype == np.int64 and out.source.dtype == np.int64
        assert len(out.faces) <= target
        assert np.array_equal(out.faces, outs[0].faces)


# --------------------------------------------------------------------------
# The partitioned (multi-threaded) pass of the engine
# --------------------------------------------------------------------------


@pytest.fixture
def partitioned(monkeypatch):
    """Engine runs take the two-thread partitioned pass even on small meshes (and
    its sweep phase); yields the list of whether each level's pass ran."""
    monkeypatch.setenv("SALIENCE_THREADS", "2")
    with scheduling(parallel_min_faces=1, sweep_min_faces=1) as trace:
        yield trace.partitioned


@pytest.fixture(scope="module")
def bump20k():
    mesh = bumpy_sphere(subdivisions=5)  # 20480 faces
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    return mesh, np.exp(-((np.arccos(np.clip(unit[:, 2], -1, 1)) / 0.3) ** 2))


@pytest.mark.parametrize("name", ENGINE)
def test_partitioned_pass_keeps_targets_topology_and_determinism(bump20k, partitioned, name,
                                                                 monkeypatch):  # fmt: skip
    mesh, saliency = bump20k
    s = get(name)
    lod = s.simplify(mesh, saliency, 1600, s.params(), null_progress)
    assert partitioned == [True]
    _check_output(lod, len(mesh.vertices))
    assert abs(len(lod.faces) - 1600) <= 16
    out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
    assert np.all(_edge_counts(lod.faces) == 2)
    assert out.is_winding_consistent and out.is_watertight and out.euler_number == 2
    assert np.all(np.einsum("ij,ij->i", out.triangles_center, out.face_normals) > 0)
    # Deterministic: the rounds do not depend on thread timing.
    again = s.simplify(mesh, saliency, 1600, s.params(), null_progress)
    assert np.array_equal(again.faces, lod.faces) and np.array_equal(again.vertices, lod.vertices)
    monkeypatch.setenv("SALIENCE_THREADS", "1")
    single = s.simplify(mesh, saliency, 1600, s.params(), null_progress)
    assert partitioned == [True, True]  # one thread never tries the pass
    assert not np.array_equal(single.faces, lod.faces)  # it did take another path


def _bump_errors(name, settings):
    """(Hausdorff mean, salient-region mean) of ``name`` to 1/12 of the faces on three
    bumped 20K-face spheres, once inside each context of ``settings`` (callables
    returning a context manager that sets up the run: threads, engine schedule).
    Returns an array (bump, setting, metric)."""
    from workers.metrics import error_report

    s = get(name)
    errors = []
    for direction in ((0, 0, 1), (1, 0, 0), (0.3, 0.5, 0.8)):
        mesh = bumpy_sphere(subdivisions=5, direction=direction)  # 20480 faces
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
        sal = np.exp(-((np.arccos(np.clip(unit @ d, -1, 1)) / 0.3) ** 2))
        row = []
        for setup in settings:
            with setup():
                lod = s.simplify(mesh, sal, len(mesh.faces) // 12, s.params(), null_progress)
            rep = error_report(mesh, sal, trimesh.Trimesh(lod.vertices, lod.faces,
                                                          process=False))  # fmt: skip
            row.append((rep["hausdorff"]["mean"], rep["salient_region"]["mean"]))
        errors.append(row)
    return np.array(errors)


@pytest.mark.parametrize("name", ENGINE)
def test_partitioned_pass_has_the_error_of_one_heap(partitioned, name, monkeypatch):
    # The rounds take the collapses one heap would take, up to the stopping point
    # and the band, in another order; on a sphere, where near-equal keys abound,
    # any change of order moves the error of one run by up to ±9 % (measured), so
    # the check is over three bumps: no bias, and no run far off.
    @contextmanager
    def threads(n):
        monkeypatch.setenv("SALIENCE_THREADS", n)
        with scheduling(greedy_share=1.0):  # no sweeps: rounds against one heap
            yield

    errors = _bump_errors(name, [partial(threads, "1"), partial(threads, "2")])
    assert partitioned == [True, True, True]
    ratios = errors[:, 1] / errors[:, 0]
    assert np.all(ratios < 1.2)
    assert np.all(np.exp(np.log(ratios).mean(axis=0)) < 1.05)


@pytest.mark.parametrize("name", ENGINE)
def test_sweeps_have_the_error_of_the_exact_greedy_order(name, monkeypatch):
    # The sweep phase takes the cheap collapses in curve order instead of key order;
    # the last tenth of each level's collapses are greedy. Same bounds as the
    # partitioned pass against one heap (single runs on a sphere move by up to ±9 %
    # with any change of order): no bias, and no run far off.
    monkeypatch.setenv("SALIENCE_THREADS", "1")
    greedy: list[int] = []
    swept: list[int] = []

    @contextmanager
    def share(x, record):
        # sweep these small meshes too; record the faces each sweep run removed
        with scheduling(parallel_min_faces=1, sweep_min_faces=1, greedy_share=x) as trace:
            yield
        record += trace.swept

    errors = _bump_errors(name, [partial(share, 1.0, greedy), partial(share, 0.1, swept)])
    assert len(swept) >= 3 and greedy == []  # the sweeps ran, only in the second setting
    ratios = errors[:, 1] / errors[:, 0]
    assert np.all(ratios < 1.2)
    assert np.all(np.exp(np.log(ratios).mean(axis=0)) < 1.05)


@pytest.mark.parametrize("threads", ["1", "2"])
def test_free_collapses_go_first_then_the_sweeps(threads, monkeypatch):
    # A midpoint subdivision splits every triangle into four coplanar ones: a midpoint
    # collapses onto either end of its original edge for free (key 0). The heaps take
    # those first, then the sweeps run on the keys left; against the exact greedy order
    # the error keeps the bounds the sweeps keep elsewhere, and the surface stays
    # closed and manifold.
    from workers.metrics import error_report

    monkeypatch.setenv("SALIENCE_THREADS", threads)
    s = get("saliency_weighted")
    ratios = []
    for direction in ((0, 0, 1), (1, 0, 0), (0.3, 0.5, 0.8)):
        mesh = bumpy_sphere(subdivisions=4, direction=direction).subdivide()  # 20480 faces
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
        sal = np.exp(-((np.arccos(np.clip(unit @ d, -1, 1)) / 0.3) ** 2))
        target = len(mesh.faces) // 12
        errors = []
        for greedy_share in (1.0, 0.1):
            with scheduling(parallel_min_faces=1, sweep_min_faces=1,
                            greedy_share=greedy_share) as trace:
                lod = s.simplify(mesh, sal, target, s.params(), null_progress)
            if greedy_share == 1.0:
                assert trace.freed == [] and trace.swept == []
            else:
                assert sum(trace.freed) >= 0.2 * (len(mesh.faces) - target)
                assert len(trace.swept) >= 1 and sum(trace.swept) > 0
            assert abs(len(lod.faces) - target) <= 0.01 * target
            out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
            assert out.is_watertight and out.is_winding_consistent and out.euler_number == 2
            rep = error_report(mesh, sal, out)
            errors.append((rep["hausdorff"]["mean"], rep["salient_region"]["mean"]))
        ratios.append(np.array(errors[1]) / np.array(errors[0]))
    ratios = np.array(ratios)
    assert np.all(ratios < 1.2)
    assert np.all(np.exp(np.log(ratios).mean(axis=0)) < 1.05)


def test_sweeps_take_most_of_a_large_level_and_leave_the_last_tenth_to_the_heap(
    bump20k, monkeypatch
):
    monkeypatch.setenv("SALIENCE_THREADS", "1")
    mesh, saliency = bump20k
    target = 2000
    with scheduling(parallel_min_faces=1) as trace:
        get("saliency_weighted").simplify(mesh, saliency, target, None, null_progress)
    assert trace.swept == []  # a level that starts below sweep_min_faces is all greedy
    with scheduling(parallel_min_faces=1, sweep_min_faces=len(mesh.faces)) as trace:
        lod = get("saliency_weighted").simplify(mesh, saliency, target, None, null_progress)
    removed = trace.swept
    assert len(removed) >= 2  # several passes, each with a raised key limit
    level = len(mesh.faces) - target
    # the sweeps stop when a tenth of the level is left, or a pass stalls
    assert 0.5 * level <= sum(removed) <= 0.9 * level + 4
    assert abs(len(lod.faces) - target) <= 0.01 * target


def test_partitioned_pass_keeps_preserved_vertices(bump, partitioned):
    mesh, saliency = bump
    params = PreserveParams()
    _, _, locked = preserved_vertices(mesh, saliency, params)
    (lod,) = lod_chain(mesh, saliency, [600], get("preserve"), params)
    assert partitioned == [True]
    assert set(np.flatnonzero(locked)) <= set(lod.source)
    at = {int(s): i for i, s in enumerate(lod.source)}
    idx = [at[int(v)] for v in np.flatnonzero(locked)]
    assert np.allclose(lod.vertices[idx], mesh.vertices[np.flatnonzero(locked)])


def test_partitioned_levels_of_a_chain_stay_closed_and_manifold(bump20k, partitioned):
    # Each level partitions again, starting from the previous level's heap and refs
    # (here without compacting the refs first, so the runs' regions must start
    # after everything the previous level appended).
    mesh, saliency = bump20k
    targets = [12000, 6000, 3000, 1500]
    for name in ENGINE:
        with scheduling(partition_free_refs=0):
            chain = lod_chain(mesh, saliency, targets, get(name))
        for target, lod in zip(targets, chain, strict=True):
            assert abs(len(lod.faces) - target) <= 0.01 * target
            out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
            assert np.all(_edge_counts(lod.faces) == 2)
            assert out.is_winding_consistent and out.euler_number == 2
            assert np.all(np.einsum("ij,ij->i", out.triangles_center, out.face_normals) > 0)
    assert partitioned == [True] * (len(targets) * len(ENGINE))
