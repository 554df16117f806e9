"""Turn the loaded mesh into the clean surface the saliency methods run on.

Files split vertices wherever an attribute changes (UV seams, hard normals,
STL's three private vertices per triangle), which would cut the surface into
pieces for any neighbourhood-based method. :func:`prepare_surface` welds those
vertices back together by position, drops faces that carry no geometry, and
keeps a total map from the input's vertices to the surface's so results come
back in the input's vertex order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from workers.geometry.measures import face_areas
from workers.mesh.errors import MeshError

#: Faces whose area is below this fraction of the squared bounding-box diagonal
#: count as zero-area. Far below any real face (a 4M-face mesh averages ~1e-7),
#: it only catches collinear and coincident triangles.
ZERO_AREA_FRACTION = 1e-12


@dataclass
class Surface:
    """The welded, cleaned triangle surface and its map back to the input.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Welded surface (``process=False``): only vertices some face uses, in
        order of their first appearance in the input; no degenerate or
        duplicate faces.
    to_surface : numpy.ndarray of int64, shape (n_input_vertices,)
        For each input vertex, the index of its surface vertex, so that a
        per-surface-vertex array ``values`` reads ``values[to_surface]`` in the
        input's vertex order. Total: input vertices no kept face uses map to the
        nearest surface vertex.
    stats : dict
        JSON-able repair statistics (see :func:`prepare_surface`).
    face_index : numpy.ndarray of int64, shape (n_surface_faces,)
        The input face each surface face is (same corner order).
    """

    mesh: trimesh.Trimesh
    to_surface: np.ndarray
    stats: dict[str, Any]
    face_index: np.ndarray | None = None

    def to_input(self, values: np.ndarray) -> np.ndarray:
        """Per-surface-vertex ``values`` in the input's vertex order."""
        return np.asarray(values)[self.to_surface]


def prepare_surface(input_mesh: trimesh.Trimesh, tolerance: float = 0.0) -> Surface:
    """Weld, clean and describe the input mesh's surface.

    Parameters
    ----------
    input_mesh : trimesh.Trimesh
        The loaded mesh (:attr:`workers.mesh.load.LoadedMesh.input`), finite,
        triangulated, with valid face indices.
    tolerance : float, optional
        Weld distance as a fraction of the bounding-box diagonal. 0 (the
        default) welds vertices with bit-identical positions (``-0.0`` equals
        ``0.0``), which is what seams written by exporters have. A positive
        value snaps positions to a grid of that cell size before comparing, so
        vertices closer than the cell are welded when they fall in the same
        cell (two very close vertices straddling a cell border are not).

    Returns
    -------
    Surface
        ``stats`` holds ``input_vertices``, ``input_faces``,
        ``surface_vertices``, ``surface_faces``, ``welded_vertices`` (input
        vertices merged into another one), ``unreferenced_vertices`` (input
        vertices no kept face uses, mapped to their nearest surface vertex),
        ``degenerate_faces`` (repeated vertex after welding or zero area),
        ``duplicate_faces`` (same three surface vertices as an earlier face, in
        any order or orientation), ``components``, ``boundary_edges`` (edges of
        one face), ``non_manifold_edges`` (edges of three or more faces),
        ``is_watertight`` and ``weld_tolerance``.

    Raises
    ------
    MeshError
        ``degenerate_mesh`` when no face survives.

    Notes
    -----
    Faces are already triangles: trimesh triangulates quads and polygons on
    load. Of two faces with the same vertices the first is kept, including
    back-to-back (opposite orientation) pairs, because the saliency methods
    see the surface as a set of triangles and a doubled face would double-count
    its area and break edge manifoldness.
    """
    vertices = np.asarray(input_mesh.vertices, dtype=np.float64)
    faces = np.asarray(input_mesh.faces, dtype=np.int64)
    n_in = len(vertices)
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0))) if n_in else 0.0

    group, first_of_group = weld_groups(vertices, tolerance * diagonal)
    n_groups = len(first_of_group)
    welded_faces = group[faces]

    # Degenerate: a repeated index after welding, or (numerically) no area.
    repeated = (
        (welded_faces[:, 0] == welded_faces[:, 1])
        | (welded_faces[:, 1] == welded_faces[:, 2])
        | (welded_faces[:, 0] == welded_faces[:, 2])
    )
    degenerate = repeated | (face_areas(vertices, faces) <= ZERO_AREA_FRACTION * diagonal**2)

    keep = ~degenerate
    duplicate = np.zeros(len(faces), dtype=bool)
    duplicate[keep] = _duplicate_rows(np.sort(welded_faces[keep], axis=1))
    keep &= ~duplicate
    if not keep.any():
        raise MeshError(
            "degenerate_mesh",
            f"all {len(faces)} faces are degenerate (zero area or repeated vertices after "
            f"welding) or duplicates; nothing usable remains",
        )
    kept = welded_faces[keep]

    # Keep only referenced welded vertices; their order stays that of first
    # appearance in the input because group ids already are.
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

    surface = trimesh.Trimesh(vertices=surface_vertices, faces=surface_faces, process=False)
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
        **_topology(surface_faces, len(surface_vertices)),
    }
    return Surface(
        mesh=surface, to_surface=to_surface, stats=stats, face_index=np.flatnonzero(keep)
    )


def weld_groups(vertices: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Group id per row (ids in first-seen order) and each group's first row.

    Rows are equal when bit-identical (``cell`` = 0; ``-0.0`` equals ``0.0``) or
    in the same grid cell of size ``cell``; any number of columns."""
    n = len(vertices)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    # Adding 0.0 turns -0.0 into 0.0 so the two compare equal row-wise; then rows are
    # equal exactly when their bit patterns are (inputs are finite).
    key = (np.round(vertices / cell) if cell > 0 else vertices) + 0.0
    bits = np.ascontiguousarray(key, dtype=np.float64).reshape(n, -1).view(np.int64)
    # Sorted by a 64-bit hash of each row's bits instead of a lexsort of the columns
    # (several times faster on millions of rows); equal rows have equal hashes, and a
    # collision (different rows, one hash) falls back to the lexsort.
    h = np.zeros(n, dtype=np.uint64)
    for j in range(bits.shape[1]):
        h = _mix(h ^ bits[:, j].view(np.uint64))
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
    # Each run's first input index (the sort is not stable), then runs renumbered
    # by it so that ids follow input order.
    first = np.minimum.reduceat(order, np.flatnonzero(starts))
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    group = np.empty(n, dtype=np.int64)
    group[order] = rank[run]
    return group, np.sort(first)


def _mix(h: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser (uint64, wrapping), after adding the golden ratio."""
    h = h + np.uint64(0x9E3779B97F4A7C15)
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


def _duplicate_rows(rows: np.ndarray) -> np.ndarray:
    """True for each row equal to an earlier row."""
    if len(rows) == 0:
        return np.zeros(0, dtype=bool)
    rows = np.asarray(rows)
    base = int(rows.max()) + 1 if rows.size else 1
    same = np.zeros(len(rows), dtype=bool)
    if rows.dtype.kind in "iu" and rows.min() >= 0 and base ** rows.shape[1] < 2**63:
        # Non-negative integer rows that fit one int64 key: one stable sort of the
        # keys instead of a lexsort of the columns (several times faster).
        key = np.zeros(len(rows), dtype=np.int64)
        for k in range(rows.shape[1]):
            key = key * base + rows[:, k]
        order = np.argsort(key, kind="stable")
        ordered = key[order]
        same[1:] = ordered[1:] == ordered[:-1]
    else:
        order = np.lexsort(rows.T[::-1])
        ordered = rows[order]
        same[1:] = np.all(ordered[1:] == ordered[:-1], axis=1)
    duplicate = np.zeros(len(rows), dtype=bool)
    # Stable sort: within a run the first element is the earliest row, so all
    # later members of the run are the duplicates.
    duplicate[order] = same
    return duplicate


def _topology(faces: np.ndarray, n_vertices: int) -> dict[str, Any]:
    """Components and edge statistics of a triangle list: components of the vertex
    graph (a vertex no face uses is one of its own), edges of one face (boundary)
    and of three or more (non-manifold)."""
    code, n_components = _edge_codes_and_components(
        np.ascontiguousarray(faces, dtype=np.int64), int(n_vertices))
    code.sort()
    starts = np.flatnonzero(np.r_[True, code[1:] != code[:-1]])
    counts = np.diff(np.r_[starts, len(code)])
    boundary = int((counts == 1).sum())
    non_manifold = int((counts > 2).sum())
    return {
        "components": int(n_components),
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "is_watertight": bool(boundary == 0 and non_manifold == 0),
    }


@nb.njit(cache=True, nogil=True)
def _edge_codes_and_components(faces, n):
    """Each face corner's edge to the next corner as ``min · n + max``, and the number
    of connected components of the vertex graph (union–find with path halving)."""
    m = faces.shape[0]
    code = np.empty(3 * m, dtype=np.int64)
    parent = np.arange(n)
    components = n
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            code[3 * f + k] = min(a, b) * n + max(a, b)
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            while parent[b] != b:
                parent[b] = parent[parent[b]]
                b = parent[b]
            if a != b:
                parent[max(a, b)] = min(a, b)
                components -= 1
    return code, components
