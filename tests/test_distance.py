"""SurfaceDistance against brute force: the minimum over every triangle."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest
import trimesh

from workers.metrics.distance import SurfaceDistance, _point_triangle_sq, sample_surface


@nb.njit  # not cached: a cache would keep an old inlined _point_triangle_sq
def _brute(points, tri):
    out = np.empty(len(points))
    for i in range(len(points)):
        m = np.inf
        for t in range(len(tri)):
            d = _point_triangle_sq(points[i, 0], points[i, 1], points[i, 2],
                                   tri[t, 0], tri[t, 1], tri[t, 2])
            if d < m:
                m = d
        out[i] = np.sqrt(m)
    return out


def brute(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces, dtype=np.int64)]
    return _brute(np.ascontiguousarray(points, dtype=np.float64), tri)


def check(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    d = SurfaceDistance(mesh)(points)
    assert d.dtype == np.float64 and d.shape == (len(points),)
    np.testing.assert_allclose(d, brute(mesh, points), rtol=1e-12, atol=0)
    return d


def query_points(mesh: trimesh.Trimesh, seed: int) -> np.ndarray:
    """Points near, on and far from the mesh: box-uniform, surface samples, the
    vertices, surface samples pushed off along random directions, and points up to
    1e6 box diagonals away."""
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    size = float(np.linalg.norm(hi - lo))
    box = lo + (hi - lo) * rng.random((300, 3)) * 1.4 - 0.2 * (hi - lo)
    on, _, _ = sample_surface(mesh, 300, seed=seed)
    off = on + rng.normal(size=on.shape) * 0.05 * size
    far = []
    for scale in (3.0, 30.0, 1e3, 1e6):
        u = rng.normal(size=(20, 3))
        far.append((lo + hi) / 2 + u / np.linalg.norm(u, axis=1, keepdims=True) * scale * size)
    return np.vstack([box, on, np.asarray(mesh.vertices)[np.unique(mesh.faces)], off, *far])


def test_icosphere():
    mesh = trimesh.creation.icosphere(3)
    check(mesh, query_points(mesh, 0))


def test_noisy_sphere():
    mesh = trimesh.creation.icosphere(3)
    rng = np.random.default_rng(1)
    v = mesh.vertices + rng.normal(size=mesh.vertices.shape) * 0.04
    noisy = trimesh.Trimesh(v, mesh.faces, process=False)
    check(noisy, query_points(noisy, 1))


def test_triangle_soup_of_mixed_sizes():
    # Random triangles from 1e-4 to 1 across, overlapping, in no useful order.
    rng = np.random.default_rng(2)
    n = 3000
    centre = rng.random((n, 1, 3)) * 4
    size = 10.0 ** rng.uniform(-4, 0, size=(n, 1, 1))
    tri = centre + rng.normal(size=(n, 3, 3)) * size
    soup = trimesh.Trimesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3), process=False)
    check(soup, query_points(soup, 2))


def slivers_and_degenerates() -> trimesh.Trimesh:
    """A plane's triangles plus long thin slivers, zero-area triangles (collinear
    corners, two equal corners, three equal corners), duplicated triangles and
    vertices no face uses."""
    n = 12
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = [np.stack([x.ravel(), y.ravel(), 0.1 * np.sin(5 * x.ravel())], 1)]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    f = [np.stack([a, b, d], 1), np.stack([a, d, c], 1)]
    extra = np.array([
        [0, 0, 0.5], [10, 0, 0.5], [10, 1e-5, 0.5],    # sliver, 10 long, 1e-5 wide
        [-3, 2, 0], [3, 2.001, 0.3], [0, 2, 1e-9],     # sliver across the plane's side
        [0, 0, -1], [1, 1, -1], [2, 2, -1],            # collinear
        [0.5, 0.5, 2], [0.5, 0.5, 2], [1.5, 0.2, 2],   # two equal corners
        [0.3, 0.7, -0.5], [0.3, 0.7, -0.5], [0.3, 0.7, -0.5],  # a point
        [5, 5, 5], [-5, -5, 5], [7, 7, 7],             # unused by any face
    ])
    base = n * n
    v.append(extra)
    f.append(base + np.arange(15).reshape(5, 3))
    f.append(f[0][:7])  # duplicates of faces the plane has
    f.append(base + np.array([[0, 1, 2], [0, 1, 2]]))  # the sliver three times
    return trimesh.Trimesh(np.vstack(v), np.vstack(f), process=False)


def test_slivers_degenerate_and_duplicate_triangles():
    mesh = slivers_and_degenerates()
    pts = query_points(mesh, 3)
    # and points at the degenerate triangles and along the sliver
    extra = np.asarray(mesh.vertices)[-18:]
    rng = np.random.default_rng(3)
    along = np.array([[0, 0, 0.5]]) + rng.random((200, 1)) * [[10, 0, 0]] + \
        rng.normal(size=(200, 3)) * 1e-3
    check(mesh, np.vstack([pts, extra, along]))


def test_unused_vertices_do_not_count():
    mesh = trimesh.creation.icosphere(2)
    far = np.array([[5.0, 0, 0], [0, 7, 0], [0.1, 0.2, 0.3]])
    v = np.vstack([far, mesh.vertices])  # vertices 0..2 are not in any face
    padded = trimesh.Trimesh(v, mesh.faces + 3, process=False)
    d = check(padded, np.vstack([far, query_points(mesh, 4)]))
    assert d[0] > 3.9 and d[1] > 5.9


def test_single_triangle_and_no_points():
    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    p = np.array([[0.2, 0.2, 1.0], [2.0, 0, 0], [-1.0, -1.0, 0], [0.25, 0.25, 0.0]])
    d = check(tri, p)
    np.testing.assert_allclose(d, [1.0, 1.0, np.sqrt(2), 0.0], rtol=1e-15)
    assert SurfaceDistance(tri)(np.zeros((0, 3))).shape == (0,)


def test_empty_mesh():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    dist = SurfaceDistance(empty)
    assert dist(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ValueError):
        dist(np.ones((2, 3)))


def test_the_same_on_one_thread_or_several(monkeypatch):
    mesh = trimesh.creation.icosphere(4)
    rng = np.random.default_rng(5)
    v = mesh.vertices + rng.normal(size=mesh.vertices.shape) * 0.01
    noisy = trimesh.Trimesh(v, mesh.faces, process=False)
    pts = np.vstack([query_points(noisy, 5), rng.normal(size=(30_000, 3)) * 1.5])
    out = {}
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("SALIENCE_THREADS", threads)
        out[threads] = SurfaceDistance(noisy)(pts)
    assert np.array_equal(out["1"], out["2"]) and np.array_equal(out["1"], out["3"])
    np.testing.assert_allclose(out["1"][:2000], brute(noisy, pts[:2000]), rtol=1e-12, atol=0)


def test_faces_near_are_the_owners_of_the_nearest_proxies():
    # faces_near's proxies (centroids, sub-centroids of large faces) in one k-d tree:
    # the owners of each point's k nearest must be the faces it returns (without
    # the duplicated faces, whose equal proxies would tie).
    from scipy.spatial import cKDTree

    from workers.metrics.distance import _proxies, _triangles

    mesh = slivers_and_degenerates()
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[:-9], process=False)
    dist = SurfaceDistance(mesh)
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    centroid, r = np.empty((len(tri), 3)), np.empty(len(tri))
    _triangles(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), centroid, r)
    level = np.clip(np.ceil(r / np.quantile(r, 0.9)).astype(np.int64), 1, 64)
    assert level.max() > 1  # some faces are split
    proxies, owner = _proxies(tri, centroid, level)
    tree = cKDTree(proxies)
    pts = query_points(mesh, 6)[::7]
    for k in (1, 16, 100):
        for p in pts:
            _, near = tree.query(p, k=k)
            expected = np.unique(owner[np.atleast_1d(near)])
            assert np.array_equal(dist.faces_near(p[None], k), expected)
    assert np.array_equal(dist.faces_near(pts[:1], 10**6), np.arange(len(tri)))
