"""The simplified proxy and the map back to the full mesh (Song et al. 2014, Sec. 3.3)."""

import os

import numpy as np
import trimesh

from workers.geometry.connectivity import vertex_adjacency
from workers.geometry.proxy import build_proxy, laplacian_smooth, map_to_full


def _sphere():
    return trimesh.creation.icosphere(subdivisions=5)  # 10,242 vertices


def test_small_mesh_is_its_own_proxy_and_maps_back_unchanged():
    m = trimesh.creation.icosphere(subdivisions=2)
    p = build_proxy(m.vertices, m.faces, max_vertices=len(m.vertices))
    assert p.identity and len(p.vertices) == len(m.vertices)
    values = np.random.default_rng(0).random(len(m.vertices))
    np.testing.assert_array_equal(map_to_full(p, values, m.faces, smoothing_iterations=5), values)


def test_proxy_has_about_the_requested_vertices_and_stays_on_the_surface():
    m = _sphere()
    p = build_proxy(m.vertices, m.faces, max_vertices=1000)
    assert not p.identity
    assert 800 <= len(p.vertices) <= 1200
    assert p.faces.max() == len(p.vertices) - 1  # every proxy vertex is referenced
    radius = np.linalg.norm(p.vertices, axis=1)
    assert np.abs(radius - 1.0).max() < 0.02
    # nearest really is the nearest proxy vertex
    d = np.linalg.norm(m.vertices[:, None, :] - p.vertices[None, :, :], axis=2)
    np.testing.assert_array_equal(p.nearest, d.argmin(axis=1))


def test_map_back_reproduces_a_smooth_field_and_smoothing_removes_patches():
    m = _sphere()
    p = build_proxy(m.vertices, m.faces, max_vertices=800)
    field = lambda v: v[:, 2] ** 2  # noqa: E731
    raw = map_to_full(p, field(p.vertices), m.faces, smoothing_iterations=0)
    smooth = map_to_full(p, field(p.vertices), m.faces, smoothing_iterations=5)
    truth = field(m.vertices)
    assert np.corrcoef(raw, truth)[0, 1] > 0.98
    # nearest-point transfer is piecewise constant; smoothing brings it closer to the truth
    assert np.abs(smooth - truth).mean() < np.abs(raw - truth).mean()
    adjacency = vertex_adjacency(m.faces, len(m.vertices))
    jumps = lambda x: np.abs(x[adjacency.tocoo().row] - x[adjacency.tocoo().col]).sum()  # noqa: E731
    # the patch edges (jumps of the error field) flatten out
    assert jumps(smooth - truth) < 0.5 * jumps(raw - truth)


def test_laplacian_smoothing_preserves_constants_and_shrinks_a_spike():
    m = trimesh.creation.icosphere(subdivisions=3)
    adjacency = vertex_adjacency(m.faces, len(m.vertices))
    const = np.full(len(m.vertices), 0.7)
    np.testing.assert_allclose(laplacian_smooth(const, adjacency, 10), const)
    spike = np.zeros(len(m.vertices))
    spike[0] = 1.0
    out = laplacian_smooth(spike, adjacency, 3)
    assert out[0] < 0.5 and out[adjacency[0].indices].min() > 0
    # mass moves to neighbours but is not created
    assert 0.5 < out.sum() < 1.5


def test_laplacian_smoothing_splits_rows_between_threads_and_survives_fork(monkeypatch):
    # Job runners fork a child per job; the smoothing must work in a child forked
    # after the parent ran it (numba's OpenMP parallel loops would kill the child).
    m = trimesh.creation.icosphere(subdivisions=5)  # 10,242 vertices: 1 thread
    big = trimesh.creation.icosphere(subdivisions=6)  # 40,962 vertices: 2 threads
    x = np.random.default_rng(0).random(len(big.vertices))
    adjacency = vertex_adjacency(big.faces, len(big.vertices))
    monkeypatch.setenv("SALIENCE_THREADS", "1")
    one = laplacian_smooth(x, adjacency, 20)
    monkeypatch.setenv("SALIENCE_THREADS", "2")
    two = laplacian_smooth(x, adjacency, 20)
    np.testing.assert_array_equal(one, two)  # rows are independent within a step
    small = laplacian_smooth(np.ones(len(m.vertices)), vertex_adjacency(m.faces), 3)
    np.testing.assert_allclose(small, 1.0)
    pid = os.fork()
    if pid == 0:  # the child: exit 0 only if it smooths to the same values
        again = laplacian_smooth(x, adjacency, 20)
        os._exit(0 if np.array_equal(again, two) else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
