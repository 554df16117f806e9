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

from workers.geometry.measures import bounding_box_diagonal
from workers.mesh.errors import MeshError
from workers.parallel import over_ranges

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
    ValueError
        Vertices not of shape (n, 3), or a face index outside the vertex array (the
        kernels do not bounds-check).

    Notes
    -----
    Faces are already triangles: trimesh triangulates quads and polygons on
    load. Of two faces with the same vertices the first is kept, including
    back-to-back (opposite orientation) pairs, because the saliency methods
    see the surface as a set of triangles and a doubled face would double-count
    its area and break edge manifoldness.
    """
    vertices = np.ascontiguousarray(input_mesh.vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices of shape {vertices.shape}, not (n, 3)")
    faces = np.ascontiguousarray(input_mesh.faces, dtype=np.int64).reshape(-1, 3)
    n_in = len(vertices)
    diagonal = bounding_box_diagonal(vertices)
    # The zero-area test needs no weld: it runs beside it.
    small = np.empty(len(faces), dtype=np.bool_)
    out: dict[str, Any] = {}
    _concurrently(lambda: out.update(weld=weld_groups(vertices, tolerance * diagonal)),
                  lambda: out.update(valid=_small_faces(
                      vertices, faces, ZERO_AREA_FRACTION * diagonal**2, small)))
    if not out["valid"]:
        # the kernels index without bounds checks
        raise ValueError(f"face indices outside [0, {n_in})")
    group, first_of_group = out["weld"]
    n_groups = len(first_of_group)
    face_index, surface_faces, to_surface, surface_vertices, degenerate, duplicate = _clean_faces(
        vertices, faces, group, first_of_group, small, _index_type(max(n_in, 3 * len(faces))))
    if len(face_index) == 0:
        raise MeshError(
            "degenerate_mesh",
            f"all {len(faces)} faces are degenerate (zero area or repeated vertices after "
            f"welding) or duplicates; nothing usable remains",
        )
    orphans = to_surface < 0
    n_orphans = int(np.count_nonzero(orphans))
    if n_orphans:
        _, nearest = cKDTree(surface_vertices).query(vertices[orphans])
        to_surface[orphans] = nearest

    surface = trimesh.Trimesh(vertices=surface_vertices, faces=surface_faces, process=False)
    stats = {
        "input_vertices": int(n_in),
        "input_faces": int(len(faces)),
        "surface_vertices": int(len(surface_vertices)),
        "surface_faces": int(len(surface_faces)),
        "welded_vertices": int(n_in - n_groups),
        "unreferenced_vertices": n_orphans,
        "degenerate_faces": int(degenerate),
        "duplicate_faces": int(duplicate),
        "weld_tolerance": float(tolerance),
        **_topology(surface_faces, len(surface_vertices)),
    }
    return Surface(mesh=surface, to_surface=to_surface, stats=stats, face_index=face_index)


def _concurrently(*tasks) -> None:
    """Run the callables (nogil kernels) on the job's threads, one each; on one thread
    one after the other. Each writes its own outputs, so results do not depend on
    the thread count."""
    over_ranges(len(tasks), lambda lo, hi: [tasks[i]() for i in range(lo, hi)])


@nb.njit(cache=True, nogil=True)
def _small_faces(vertices, faces, min_area, out):
    """``out[f]``: face f's area (the float64 expression of
    :func:`workers.geometry.measures.face_areas`, evaluated the same way) is at most
    ``min_area``. Returns False, at the first face with a corner outside the vertex
    array, instead."""
    n = vertices.shape[0]
    for f in range(faces.shape[0]):
        p, q, r = faces[f, 0], faces[f, 1], faces[f, 2]
        if min(p, min(q, r)) < 0 or max(p, max(q, r)) >= n:
            return False
        e1x, e1y, e1z = (vertices[q, 0] - vertices[p, 0], vertices[q, 1] - vertices[p, 1],
                         vertices[q, 2] - vertices[p, 2])
        e2x, e2y, e2z = (vertices[r, 0] - vertices[p, 0], vertices[r, 1] - vertices[p, 1],
                         vertices[r, 2] - vertices[p, 2])
        cx = e1y * e2z - e1z * e2y
        cy = e1z * e2x - e1x * e2z
        cz = e1x * e2y - e1y * e2x
        out[f] = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz) <= min_area
    return True


#: Mask applied to every row hash before it picks a hash-table slot. All bits by
#: default; tests narrow it to force collisions, which the tables resolve by comparing
#: the rows themselves, so results never depend on it.
_HASH_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


def weld_groups(vertices: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Group id per row (ids in first-seen order) and each group's first row.

    Rows are equal when bit-identical (``cell`` = 0; ``-0.0`` equals ``0.0``) or
    in the same grid cell of size ``cell``; any number of columns.

    One pass over the rows with an open-addressing hash table keyed by a hash of
    each row's bits: a row whose equal is already in the table takes its group,
    any other opens the next group, so ids come out in first-seen order without a
    sort. Slots are matched by comparing the rows' bits, not the hashes."""
    n = len(vertices)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    # Adding 0.0 turns -0.0 into 0.0 so the two compare equal row-wise; then rows are
    # equal exactly when their bit patterns are (inputs are finite).
    key = (np.round(vertices / cell) if cell > 0 else vertices) + 0.0
    bits = np.ascontiguousarray(key, dtype=np.float64).reshape(n, -1).view(np.uint64)
    return _weld(bits, _HASH_MASK, _index_type(n))


def _index_type(count: int) -> np.ndarray:
    """An empty array of the narrowest integer type that indexes ``count`` items: the
    kernels keep their scratch arrays in it, which halves their memory traffic on any
    mesh below 2³¹ items."""
    return np.empty(0, dtype=np.int32 if count < 2**31 - 1 else np.int64)


@nb.njit(inline="always")
def _mix(h):
    """splitmix64's finaliser (uint64, wrapping), after adding the golden ratio."""
    h = h + np.uint64(0x9E3779B97F4A7C15)
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


@nb.njit(inline="always")
def _table_size(n):
    """Smallest power of two at least twice ``n`` (load factor at most ½)."""
    size = 16
    while size < 2 * n:
        size *= 2
    return size


@nb.njit(cache=True, nogil=True)
def _weld(bits, mask, like):
    """:func:`weld_groups` on the rows' bits (uint64, one row per vertex); the table
    holds ``like``'s integer type."""
    n, d = bits.shape
    size = _table_size(n)
    slot_mask = np.uint64(size - 1)
    table = np.full(size, -1, dtype=like.dtype)  # group id whose first row hashed here
    group = np.empty(n, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    count = 0
    for i in range(n):
        h = np.uint64(0)
        for j in range(d):
            h = _mix(h ^ bits[i, j])
        slot = (h & mask) & slot_mask
        while True:
            g = table[slot]
            if g < 0:
                table[slot] = count
                first[count] = i
                group[i] = count
                count += 1
                break
            r = first[g]
            same = True
            for j in range(d):
                if bits[r, j] != bits[i, j]:
                    same = False
                    break
            if same:
                group[i] = g
                break
            slot = (slot + np.uint64(1)) & slot_mask
    return group, first[:count].copy()


@nb.njit(cache=True, nogil=True)
def _clean_faces(vertices, faces, group, first_of_group, small, like):
    """The faces :func:`prepare_surface` keeps and the vertices they use.

    A face is degenerate when ``small`` marks it (zero area, :func:`_small_faces`)
    or two corners weld to one vertex. Of the others, a face whose welded corners,
    as a set, are those of an earlier one is a duplicate: the faces are bucketed by
    their lowest corner (a counting sort, which keeps face order within a bucket
    and, unlike a hash, the mesh's locality), and each is compared with the earlier
    faces of its bucket on its two other corners, packed into one key stored in the
    bucket (pairwise in small buckets, a stable sort in large ones, so that a fan
    around one vertex stays O(m log m)). Scratch arrays hold ``like``'s integer
    type.

    Returns the kept faces' input indices, their corners renumbered to the used
    groups (in group order, i.e. in order of first appearance in the input), each
    input vertex's surface vertex (−1 when no kept face uses its group), the surface
    vertices (each used group's first input row), and the degenerate and duplicate
    counts.
    """
    m = faces.shape[0]
    n_groups = len(first_of_group)
    cand = np.empty((m, 3), dtype=like.dtype)  # welded corners of non-degenerate faces
    cand_face = np.empty(m, dtype=like.dtype)
    start = np.zeros(n_groups + 1, dtype=like.dtype)
    n_cand = 0
    degenerate = 0
    for f in range(m):
        if small[f]:
            degenerate += 1
            continue
        a, b, c = group[faces[f, 0]], group[faces[f, 1]], group[faces[f, 2]]
        if a == b or b == c or a == c:
            degenerate += 1
            continue
        cand[n_cand, 0] = a
        cand[n_cand, 1] = b
        cand[n_cand, 2] = c
        cand_face[n_cand] = f
        start[min(a, min(b, c)) + 1] += 1
        n_cand += 1

    for g in range(n_groups):
        start[g + 1] += start[g]
    fill = start[:-1].copy()
    bucket_key = np.empty(n_cand, dtype=np.int64)  # middle · n_groups + highest corner
    bucket_face = np.empty(n_cand, dtype=like.dtype)  # candidate index
    for k in range(n_cand):
        a, b, c = np.int64(cand[k, 0]), np.int64(cand[k, 1]), np.int64(cand[k, 2])
        lo, hi = min(a, min(b, c)), max(a, max(b, c))
        i = fill[lo]
        bucket_key[i] = (a + b + c - lo - hi) * n_groups + hi
        bucket_face[i] = k
        fill[lo] += 1

    duplicate = np.zeros(n_cand, dtype=np.bool_)
    n_duplicate = 0
    for lo in range(n_groups):
        s, e = start[lo], start[lo + 1]
        if e - s <= 16:
            for i in range(s + 1, e):
                for j in range(s, i):
                    if bucket_key[j] == bucket_key[i]:
                        duplicate[bucket_face[i]] = True
                        n_duplicate += 1
                        break
        else:
            by_key = np.argsort(bucket_key[s:e], kind="mergesort")
            for i in range(1, e - s):
                if bucket_key[s + by_key[i]] == bucket_key[s + by_key[i - 1]]:
                    duplicate[bucket_face[s + by_key[i]]] = True
                    n_duplicate += 1

    n_kept = n_cand - n_duplicate
    face_index = np.empty(n_kept, dtype=np.int64)
    used = np.zeros(n_groups, dtype=np.bool_)
    j = 0
    for k in range(n_cand):
        if not duplicate[k]:
            face_index[j] = cand_face[k]
            cand[j, 0] = cand[k, 0]
            cand[j, 1] = cand[k, 1]
            cand[j, 2] = cand[k, 2]
            used[cand[k, 0]] = True
            used[cand[k, 1]] = True
            used[cand[k, 2]] = True
            j += 1
    new_index = np.full(n_groups, -1, dtype=np.int64)
    used_groups = np.empty(n_groups, dtype=np.int64)
    n_used = 0
    for g in range(n_groups):
        if used[g]:
            new_index[g] = n_used
            used_groups[n_used] = g
            n_used += 1
    surface_faces = np.empty((n_kept, 3), dtype=np.int64)
    for k in range(n_kept):
        for c in range(3):
            surface_faces[k, c] = new_index[cand[k, c]]
    to_surface = np.empty(len(group), dtype=np.int64)
    for i in range(len(group)):
        to_surface[i] = new_index[group[i]]
    surface_vertices = np.empty((n_used, vertices.shape[1]), dtype=vertices.dtype)
    for u in range(n_used):
        surface_vertices[u] = vertices[first_of_group[used_groups[u]]]
    return face_index, surface_faces, to_surface, surface_vertices, degenerate, n_duplicate


def _topology(faces: np.ndarray, n_vertices: int) -> dict[str, Any]:
    """Components and edge statistics of a triangle list: components of the vertex
    graph (a vertex no face uses is one of its own), edges of one face (boundary)
    and of three or more (non-manifold)."""
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n = int(n_vertices)
    like = _index_type(max(n, 3 * len(faces)))
    out: dict[str, Any] = {}
    _concurrently(lambda: out.update(components=_components(faces, n, like)),
                  lambda: out.update(edges=_edge_counts(faces, n, like)))
    boundary, non_manifold = out["edges"]
    return {
        "components": int(out["components"]),
        "boundary_edges": int(boundary),
        "non_manifold_edges": int(non_manifold),
        "is_watertight": bool(boundary == 0 and non_manifold == 0),
    }


@nb.njit(cache=True, nogil=True)
def _components(faces, n, like):
    """Connected components of the vertex graph: union–find with path halving over
    each face's first two edges (which join all three corners)."""
    parent = np.arange(n).astype(like.dtype)
    components = n
    for f in range(faces.shape[0]):
        for k in range(2):
            a, b = faces[f, k], faces[f, k + 1]
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            while parent[b] != b:
                parent[b] = parent[parent[b]]
                b = parent[b]
            if a != b:
                parent[max(a, b)] = min(a, b)
                components -= 1
    return components


@nb.njit(cache=True, nogil=True)
def _edge_counts(faces, n, like):
    """The number of edges used by exactly one face corner (boundary) and by three or
    more (non-manifold).

    Each corner's edge to the next corner is bucketed by its lower vertex (a
    counting sort); within a bucket the higher vertices are counted with a per-vertex
    stamp, so every edge's multiplicity comes out in linear time. Scratch arrays hold
    ``like``'s integer type."""
    m = faces.shape[0]
    start = np.zeros(n + 1, dtype=like.dtype)
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            start[min(a, b) + 1] += 1
    for v in range(n):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    other = np.empty(3 * m, dtype=like.dtype)
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            lo = min(a, b)
            other[fill[lo]] = max(a, b)
            fill[lo] += 1
    stamp = np.full(n, -1, dtype=like.dtype)
    count = np.zeros(n, dtype=like.dtype)
    boundary = 0
    non_manifold = 0
    for v in range(n):
        for i in range(start[v], start[v + 1]):
            b = other[i]
            if stamp[b] != v:
                stamp[b] = v
                count[b] = 1
            else:
                count[b] += 1
        for i in range(start[v], start[v + 1]):
            b = other[i]
            if stamp[b] == v:
                stamp[b] = -1  # tallied
                if count[b] == 1:
                    boundary += 1
                elif count[b] > 2:
                    non_manifold += 1
    return boundary, non_manifold
