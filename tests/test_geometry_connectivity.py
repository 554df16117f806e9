"""Connectivity kernels on meshes the tests build."""

import numpy as np
import trimesh

from workers.geometry import (
    boundary_edges,
    boundary_vertices,
    one_ring,
    referenced_vertices,
    unique_edges,
    vertex_adjacency,
)


def grid(nx: int = 6, ny: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """A flat, open (nx × ny)-vertex grid triangulated into 2 (nx−1)(ny−1) triangles."""
    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    f = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return v, f


def test_unique_edges_of_closed_mesh_satisfy_euler():
    m = trimesh.creation.icosphere(subdivisions=3)
    edges, counts = unique_edges(m.faces, return_counts=True)
    assert len(edges) == 3 * len(m.faces) // 2
    assert np.all(counts == 2)
    assert np.all(edges[:, 0] < edges[:, 1])
    assert len(m.vertices) - len(edges) + len(m.faces) == 2
    ref = np.sort(m.edges_unique, axis=1)
    assert {tuple(e) for e in ref} == {tuple(e) for e in edges}


def test_adjacency_is_symmetric_and_one_ring_matches_valence():
    m = trimesh.creation.icosphere(subdivisions=2)
    a = vertex_adjacency(m.faces, len(m.vertices))
    assert (a != a.T).nnz == 0
    assert a.diagonal().sum() == 0
    valence = np.diff(a.indptr)
    # An icosphere has 12 valence-5 vertices (the icosahedron's), all others 6.
    assert np.sum(valence == 5) == 12 and np.all((valence == 5) | (valence == 6))
    for vertex in (0, 17, len(m.vertices) - 1):
        expected = sorted(set(m.vertex_neighbors[vertex]))
        assert list(one_ring(a, vertex)) == expected


def test_boundary_of_open_grid():
    v, f = grid(6, 5)
    edges = boundary_edges(f)
    assert len(edges) == 2 * (5 + 4)
    mask = boundary_vertices(f, len(v))
    x, y = v[:, 0], v[:, 1]
    assert np.array_equal(mask, (x == 0) | (x == 5) | (y == 0) | (y == 4))


def test_closed_mesh_has_no_boundary_and_unreferenced_vertex_has_no_ring():
    m = trimesh.creation.box()
    assert len(boundary_edges(m.faces)) == 0
    assert not boundary_vertices(m.faces, len(m.vertices)).any()
    a = vertex_adjacency(m.faces, len(m.vertices) + 1)
    assert a.shape == (9, 9) and len(one_ring(a, 8)) == 0
    assert referenced_vertices(m.faces, 9).tolist() == [True] * 8 + [False]


def test_non_manifold_edge_is_counted_per_face():
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    edges, counts = unique_edges(f, return_counts=True)
    assert counts[(edges[:, 0] == 0) & (edges[:, 1] == 1)][0] == 3
    assert len(boundary_edges(f)) == 6


def test_empty_faces():
    assert unique_edges(np.zeros((0, 3), int)).shape == (0, 2)
    assert vertex_adjacency(np.zeros((0, 3), int), 3).nnz == 0
