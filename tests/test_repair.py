"""prepare_surface and weld_groups against the pure-numpy algorithm they replaced.

The oracle below is the sort-based implementation (hash argsort with a lexsort
fallback for the weld, stable key sort for duplicate faces, a sort of edge codes for
the topology) the numba kernels replaced; every output must be bit-identical to it,
on random soups built to hit each case (welds, ``-0.0``, tolerance snapping,
repeated and zero-area faces, duplicates in any rotation or orientation, fans with
large buckets, unreferenced vertices, non-manifold edges, several components) and
with the hash tables forced into collisions.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from workers.geometry.measures import face_areas
from workers.mesh import repair
from workers.mesh.errors import MeshError
from workers.mesh.repair import ZERO_AREA_FRACTION, prepare_surface, weld_groups

# --------------------------------------------------------------------------- oracle


def _mix_ref(h):
    h = h + np.uint64(0x9E3779B97F4A7C15)
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


def weld_groups_ref(vertices, cell, mix=_mix_ref):
    n = len(vertices)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    key = (np.round(vertices / cell) if cell > 0 else vertices) + 0.0
    bits = np.ascontiguousarray(key, dtype=np.float64).reshape(n, -1).view(np.int64)
    h = np.zeros(n, dtype=np.uint64)
    for j in range(bits.shape[1]):
        h = mix(h ^ bits[:, j].view(np.uint64))
    order = np.argsort(h)
    ordered = bits[order]
    differ = np.any(ordered[1:] != ordered[:-1], axis=1)
    if np.any(differ & (h[order[1:]] == h[order[:-1]])):
        order = np.lexsort(key.reshape(n, -1).T[::-1])
        ordered = bits[order]
        differ = np.any(ordered[1:] != ordered[:-1], axis=1)
    starts = np.ones(n, dtype=bool)
    starts[1:] = differ
    run = np.cumsum(starts) - 1
    first = np.minimum.reduceat(order, np.flatnonzero(starts))
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    group = np.empty(n, dtype=np.int64)
    group[order] = rank[run]
    return group, np.sort(first)


def _duplicate_rows_ref(rows):
    if len(rows) == 0:
        return np.zeros(0, dtype=bool)
    base = int(rows.max()) + 1
    key = np.zeros(len(rows), dtype=np.int64)
    for k in range(rows.shape[1]):
        key = key * base + rows[:, k]
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    same = np.zeros(len(rows), dtype=bool)
    same[1:] = ordered[1:] == ordered[:-1]
    duplicate = np.zeros(len(rows), dtype=bool)
    duplicate[order] = same
    return duplicate


def _topology_ref(faces, n):
    pairs = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    code = np.sort(pairs.min(axis=1) * n + pairs.max(axis=1))
    starts = np.flatnonzero(np.r_[True, code[1:] != code[:-1]])
    counts = np.diff(np.r_[starts, len(code)])
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    boundary, non_manifold = int((counts == 1).sum()), int((counts > 2).sum())
    return {
        "components": int(connected_components(graph, directed=False)[0]),
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "is_watertight": bool(boundary == 0 and non_manifold == 0),
    }


def prepare_surface_ref(input_mesh, tolerance=0.0):
    vertices = np.asarray(input_mesh.vertices, dtype=np.float64)
    faces = np.asarray(input_mesh.faces, dtype=np.int64).reshape(-1, 3)
    n_in = len(vertices)
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0))) if n_in else 0.0
    group, first_of_group = weld_groups_ref(vertices, tolerance * diagonal)
    n_groups = len(first_of_group)
    welded_faces = group[faces]
    repeated = ((welded_faces[:, 0] == welded_faces[:, 1])
                | (welded_faces[:, 1] == welded_faces[:, 2])
                | (welded_faces[:, 0] == welded_faces[:, 2]))
    degenerate = repeated | (face_areas(vertices, faces) <= ZERO_AREA_FRACTION * diagonal**2)
    keep = ~degenerate
    duplicate = np.zeros(len(faces), dtype=bool)
    duplicate[keep] = _duplicate_rows_ref(np.sort(welded_faces[keep], axis=1))
    keep &= ~duplicate
    if not keep.any():
        raise MeshError("degenerate_mesh", f"all {len(faces)} faces")
    kept = welded_faces[keep]
    used = np.zeros(n_groups, dtype=bool)
    used[kept.ravel()] = True
    new_index = np.full(n_groups, -1, dtype=np.int64)
    new_index[used] = np.arange(int(used.sum()))
    surface_vertices = vertices[first_of_group[used]]
    surface_faces = new_index[kept]
    to_surface = new_index[group]
    orphans = to_surface < 0
    if orphans.any():
        _, nearest = cKDTree(surface_vertices).query(vertices[orphans])
        to_surface[orphans] = nearest
    stats = {
        "input_vertices": int(n_in),
        "input_faces": int(len(faces)),
        "surface_vertices": int(len(surface_vertices)),
        "surface_faces": int(len(surface_faces)),
        "welded_vertices": int(n_in - n_groups),
        "unreferenced_vertices": int(orphans.sum()),
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(duplicate.sum()),
        "weld_tolerance": float(tolerance),
        **_topology_ref(surface_faces, len(surface_vertices)),
    }
    return surface_vertices, surface_faces, to_surface, np.flatnonzero(keep), stats


# --------------------------------------------------------------------------- meshes


def random_soup(seed: int) -> trimesh.Trimesh:
    """Vertices with repeats (some as ``-0.0``) and near-repeats, faces with repeats in
    every rotation and orientation, repeated corners, zero-area and fan faces, and
    vertices no face uses."""
    rng = np.random.default_rng(seed)
    n_base = int(rng.integers(3, 60))
    base = rng.normal(size=(n_base, 3))
    if seed % 3 == 0:
        base = np.round(base * 4) / 4  # coarse grid: many exact repeats and zeros
    base[rng.random(n_base) < 0.2, int(rng.integers(0, 3))] = 0.0
    vertices = base[rng.integers(0, n_base, int(rng.integers(n_base, 4 * n_base)))]
    vertices = np.vstack([base, vertices])
    zero = vertices == 0.0
    vertices[zero & (rng.random(vertices.shape) < 0.5)] = -0.0
    near = rng.random(len(vertices)) < 0.1
    vertices[near] += rng.normal(scale=1e-7, size=(int(near.sum()), 3))
    n = len(vertices)
    faces = [rng.integers(0, max(1, n - 5), (int(rng.integers(0, 80)), 3))]
    if n > 3 and rng.random() < 0.7:
        # a fan around one vertex: one big bucket of faces sharing a lowest corner
        ring = rng.integers(1, n, int(rng.integers(10, 60)))
        faces.append(np.c_[np.zeros(len(ring) - 1, np.int64), ring[:-1], ring[1:]])
    f = np.vstack(faces)
    if len(f):
        pick = f[rng.integers(0, len(f), len(f) // 2 + 1)]
        for _ in range(int(rng.integers(1, 4))):  # duplicates, rotated and flipped
            perm = [(0, 1, 2), (1, 2, 0), (2, 0, 1), (0, 2, 1), (2, 1, 0), (1, 0, 2)]
            f = np.vstack([f, pick[:, list(perm[int(rng.integers(0, 6))])]])
        line = rng.integers(0, n, (3, 2))
        # a zero-area face: three copies of one vertex's position shifted along a line
        f = np.vstack([f, line[:, :1].repeat(3, axis=1), [[0, 0, 1]]])
    f = f[rng.permutation(len(f))] if rng.random() < 0.5 else f
    return trimesh.Trimesh(vertices, f.reshape(-1, 3), process=False)


def collinear_faces() -> trimesh.Trimesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -0.0]])
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 1, 3], [3, 1, 0], [1, 3, 5], [0, 3, 4]],
                           process=False)


def primitives() -> list[trimesh.Trimesh]:
    box = trimesh.creation.box()
    ico = trimesh.creation.icosphere(subdivisions=2)
    shapes = [box, ico, trimesh.creation.cylinder(radius=1, height=2, sections=24),
              trimesh.creation.capsule(), trimesh.creation.annulus(r_min=0.5, r_max=1, height=1),
              trimesh.creation.uv_sphere(count=[12, 16]), collinear_faces()]
    # STL-style soup (three private vertices per face): everything welds
    shapes.append(trimesh.Trimesh(ico.vertices[ico.faces].reshape(-1, 3),
                                  np.arange(3 * len(ico.faces)).reshape(-1, 3), process=False))
    # two components, one flipped copy, an extra non-manifold fin
    both = trimesh.util.concatenate([box, ico.copy().apply_translation([3, 0, 0])])
    fin = np.array([[0.5, 0.5, 2.0]])
    faces = np.vstack([both.faces, box.faces[:3, ::-1],
                       [[box.faces[0, 0], box.faces[0, 1], len(both.vertices)]]])
    shapes.append(trimesh.Trimesh(np.vstack([both.vertices, fin]), faces, process=False))
    return shapes


def assert_same(mesh, tolerance=0.0):
    try:
        expected = prepare_surface_ref(mesh, tolerance)
    except MeshError as error:
        with pytest.raises(MeshError) as info:
            prepare_surface(mesh, tolerance)
        assert info.value.code == error.code == "degenerate_mesh"
        return
    vertices, faces, to_surface, face_index, stats = expected
    got = prepare_surface(mesh, tolerance)
    for want, have in ((vertices, got.mesh.vertices), (faces, got.mesh.faces),
                       (to_surface, got.to_surface), (face_index, got.face_index)):
        have = np.asarray(have)
        assert have.dtype == want.dtype and np.array_equal(have, want)
    # bit-identical, -0.0 included
    assert np.array_equal(np.asarray(got.mesh.vertices).view(np.int64), vertices.view(np.int64))
    assert got.stats == stats
    assert [type(v) for v in got.stats.values()] == [type(v) for v in stats.values()]


# --------------------------------------------------------------------------- tests

MASKS = [None, np.uint64(0), np.uint64(3)]  # full hash, one slot for all, four slots


@pytest.fixture(params=MASKS, ids=["hash", "collide-all", "collide-4"])
def hash_mask(request, monkeypatch):
    if request.param is not None:
        monkeypatch.setattr(repair, "_HASH_MASK", request.param)
    return request.param


@pytest.mark.parametrize("tolerance", [0.0, 1e-9, 1e-3, 0.05])
def test_prepare_surface_matches_the_sort_based_oracle_on_random_soups(tolerance, hash_mask):
    for seed in range(120):
        assert_same(random_soup(seed), tolerance)


@pytest.mark.parametrize("tolerance", [0.0, 1e-3])
def test_prepare_surface_matches_the_oracle_on_primitives(tolerance, hash_mask):
    for mesh in primitives():
        assert_same(mesh, tolerance)


def test_large_fan_with_duplicates_uses_the_sorted_bucket_path():
    # 400 faces share their lowest corner (vertex 0): the bucket is sorted, not scanned
    rng = np.random.default_rng(7)
    ring = np.c_[np.cos(np.linspace(0, 6, 401)), np.sin(np.linspace(0, 6, 401)), np.zeros(401)]
    vertices = np.vstack([[[0, 0, 1.0]], ring])
    fan = np.c_[np.zeros(400, np.int64), np.arange(1, 401), np.arange(2, 402)]
    faces = np.vstack([fan, fan[rng.integers(0, 400, 300)][:, [0, 2, 1]],
                       fan[rng.integers(0, 400, 100)][:, [1, 2, 0]]])
    faces = faces[rng.permutation(len(faces))]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert_same(mesh)
    assert prepare_surface(mesh).stats["duplicate_faces"] == 400


def test_degenerate_and_empty_meshes_raise_like_the_oracle():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    no_faces = trimesh.Trimesh(np.eye(3), np.zeros((0, 3), np.int64), process=False)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 0, 0]],
                           [[0, 1, 2], [0, 0, 1], [1, 3, 0]], process=False)
    for mesh in (empty, no_faces, flat):
        with pytest.raises(MeshError) as info:
            prepare_surface(mesh)
        assert info.value.code == "degenerate_mesh"
        with pytest.raises(MeshError):
            prepare_surface_ref(mesh)


def test_int64_scratch_arrays_give_the_same_surfaces(monkeypatch):
    # meshes of 2^31 items and more keep scratch indices in int64; too big to build here
    monkeypatch.setattr(repair, "_index_type", lambda count: np.empty(0, dtype=np.int64))
    for seed in range(40):
        assert_same(random_soup(seed))
    for mesh in primitives():
        assert_same(mesh, 1e-3)


def test_face_indices_outside_the_vertices_are_refused():
    v = np.eye(3)
    for bad in ([[0, 1, 3]], [[0, -1, 2]]):
        mesh = trimesh.Trimesh(v, np.array(bad), process=False)
        with pytest.raises(ValueError, match="face indices"):
            prepare_surface(mesh)


def test_soups_raise_exactly_when_the_oracle_does():
    raised = 0
    for seed in range(120):
        mesh = random_soup(seed)
        try:
            prepare_surface_ref(mesh)
        except MeshError:
            raised += 1
            with pytest.raises(MeshError):
                prepare_surface(mesh)
    assert raised < 120


@pytest.mark.parametrize("columns", [1, 3, 4, 7])
@pytest.mark.parametrize("cell", [0.0, 0.25])
def test_weld_groups_matches_the_oracle(columns, cell, hash_mask):
    rng = np.random.default_rng(columns)
    base = np.round(rng.normal(size=(300, columns)) * 3) / 3
    base[rng.random(base.shape) < 0.1] = 0.0
    rows = base[rng.integers(0, len(base), 2000)]
    rows[(rows == 0.0) & (rng.random(rows.shape) < 0.5)] = -0.0
    for data in (rows, rows[:, 0] if columns == 1 else rows, rows.astype(np.float32),
                 rows[:1], rows[:0]):
        want = weld_groups_ref(data, cell)
        have = weld_groups(data, cell)
        for w, h in zip(want, have, strict=True):
            assert h.dtype == w.dtype and np.array_equal(h, w)


def test_weld_groups_oracle_collision_fallback_agrees():
    """The oracle itself is exercised on its lexsort fallback, so both of its paths
    are what the kernels are held to."""
    rng = np.random.default_rng(5)
    rows = rng.integers(0, 20, (1000, 3)).astype(np.float64)
    plain = weld_groups_ref(rows, 0.0)
    collided = weld_groups_ref(rows, 0.0, mix=lambda h: h & np.uint64(0))
    assert all(np.array_equal(a, b) for a, b in zip(plain, collided, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(plain, weld_groups(rows, 0.0), strict=True))
