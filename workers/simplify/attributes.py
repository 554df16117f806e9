"""Carry the input's UVs, normals and vertex colours onto a simplified surface."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from workers.mesh.repair import weld_groups
from workers.simplify import SimplifiedMesh


def _carried(input_mesh: trimesh.Trimesh) -> dict[str, np.ndarray]:
    """The per-vertex attributes an LOD carries: vertex normals when the file had
    them, UVs of a textured mesh, vertex colours."""
    n_in = len(input_mesh.vertices)
    out: dict[str, np.ndarray] = {}
    cache = getattr(input_mesh, "_cache", None)
    normals = cache.cache.get("vertex_normals") if cache is not None else None
    if normals is not None and len(normals) == n_in:
        out["normals"] = np.asarray(normals, dtype=np.float64)
    kind = getattr(input_mesh.visual, "kind", None)
    if kind == "texture" and getattr(input_mesh.visual, "uv", None) is not None:
        uv = np.asarray(input_mesh.visual.uv, dtype=np.float64)
        if len(uv) == n_in:
            out["uv"] = uv
    elif kind == "vertex":
        colors = np.asarray(input_mesh.visual.vertex_colors)
        if len(colors) == n_in:
            out["colors"] = colors.astype(np.float64)
    return out


#: Input copies of one surface vertex whose normals differ by more than this form a
#: hard (normal) seam; smaller differences (smoothing, exporter round-off) do not.
HARD_NORMAL_DEGREES = 30.0


def surface_wedges(input_mesh: trimesh.Trimesh, surface) -> np.ndarray | None:
    """Wedge id of every surface face corner, or None when the input carries no
    attributes (then it has no seams).

    A wedge is one set of carried attributes at one surface vertex: the input copies
    of a welded vertex with the same UV and colour and normals within
    ``HARD_NORMAL_DEGREES`` are one wedge (so a triangle soup without attributes, or
    a smooth mesh whose copies differ by round-off, has no seams); copies across a UV
    or colour seam or a hard edge are different wedges. Ids are representative input
    vertex indices, so the input's attributes read ``values[wedge]``.

    Parameters
    ----------
    input_mesh : trimesh.Trimesh
        The mesh as loaded.
    surface : workers.mesh.repair.Surface
        Its welded surface (``to_surface``, ``face_index``).
    """
    attrs = _carried(input_mesh)
    n_in = len(input_mesh.vertices)
    if not attrs or not n_in:
        return None
    exact = [a.reshape(n_in, -1) + 0.0 for k, a in attrs.items() if k != "normals"]
    group = _first_of_equal_rows(
        np.hstack([np.asarray(surface.to_surface, dtype=np.float64)[:, None], *exact])
    )
    wedge = group
    if "normals" in attrs:
        unit = attrs["normals"] / np.maximum(
            np.linalg.norm(attrs["normals"], axis=1, keepdims=True), 1e-300
        )
        hard = np.einsum("ij,ij->i", unit, unit[group]) < np.cos(np.radians(HARD_NORMAL_DEGREES))
        if hard.any():
            # copies off their group's first normal: grouped by normal direction
            # (cells of ~15°), each subgroup its own wedge
            cells = np.round(unit * 4.0)
            sub = _first_of_equal_rows(np.hstack([group[:, None].astype(np.float64), cells]))
            wedge = np.where(hard, sub, group)
    faces = np.asarray(input_mesh.faces, dtype=np.int64)[np.asarray(surface.face_index)]
    return wedge[faces]


def _first_of_equal_rows(key: np.ndarray) -> np.ndarray:
    """For each row, the index of the first row equal to it."""
    group, first = weld_groups(key, 0.0)
    return first[group]


def transfer_attributes(
    input_mesh: trimesh.Trimesh, to_surface: np.ndarray, lod: SimplifiedMesh
) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Build the output mesh of one LOD with the input's per-vertex attributes.

    Parameters
    ----------
    input_mesh : trimesh.Trimesh
        The mesh as loaded (vertices split at UV seams and hard normals).
    to_surface : (n_input,) int64
        Each input vertex's welded surface vertex (:class:`workers.mesh.repair.Surface`).
    lod : SimplifiedMesh
        Simplified from that surface (``lod.source`` indexes surface vertices).

    Returns
    -------
    mesh : trimesh.Trimesh
        ``process=False``; vertices split again where the LOD crosses UV charts;
        UVs (with the input's material), vertex normals and vertex colours where
        the input has them.
    saliency : (n_out,) float64
        ``lod.saliency`` in the output's vertex order.

    Notes
    -----
    Charts are the connected components of the input's own (unwelded) faces: a
    seam splits vertices, so each side of it is a different component. Each LOD
    face takes the chart of the input face whose centroid is nearest to its own,
    and each of its corners takes the input copy of its source vertex that lies
    in that chart; an LOD vertex whose faces fall in several charts is therefore
    split into one output vertex per chart, each with that chart's UV, normal
    and colour. Where a vertex's source has no copy in the face's chart (the
    LOD face crosses where the seam was, after collapses moved it), its
    attributes are interpolated at the closest point of that chart's input
    faces, so every face samples a single chart. Otherwise attributes are those
    of the source vertex (the survivor of the collapses,
    the endpoint nearest each new position), not re-interpolated at the moved
    position: the displacement is bounded by the simplification error and the
    values stay exactly on the input's set (colours stay in gamut, UVs inside
    their chart). Normals are renormalised copies of the input's normals when
    the file had normals; otherwise trimesh computes them from the faces.
    """
    if lod.wedges is not None:
        return _transfer_by_wedge(input_mesh, lod)
    if not _carried(input_mesh):
        # Nothing to carry: the level as it is (charts would only split vertices,
        # e.g. every face of an STL triangle soup is its own chart).
        mesh = trimesh.Trimesh(np.asarray(lod.vertices, dtype=np.float64),
                               np.asarray(lod.faces, dtype=np.int64), process=False)  # fmt: skip
        return mesh, np.asarray(lod.saliency, dtype=np.float64)
    v_in = np.asarray(input_mesh.vertices, dtype=np.float64)
    f_in = np.asarray(input_mesh.faces, dtype=np.int64)
    to_surface = np.asarray(to_surface, dtype=np.int64)
    n_in = len(v_in)
    faces = np.asarray(lod.faces, dtype=np.int64)
    source = np.asarray(lod.source, dtype=np.int64)

    # Charts of the unwelded input.
    if len(f_in):
        e = f_in[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_in, n_in))
        n_charts, chart = connected_components(graph, directed=False)
    else:
        n_charts, chart = 1, np.zeros(n_in, dtype=np.int64)
    chart = chart.astype(np.int64)

    corner_src = source[faces]  # surface vertex of each corner
    if n_charts > 1 and len(faces):
        tri = np.asarray(lod.vertices)[faces].mean(axis=1)
        _, nearest = cKDTree(v_in[f_in].mean(axis=1)).query(tri)
        face_chart = chart[f_in[nearest, 0]]
    else:
        face_chart = np.zeros(len(faces), dtype=np.int64)
    # Input copy of (surface vertex, chart), by sorted key lookup.
    key_in = to_surface * n_charts + chart
    order = np.argsort(key_in, kind="stable")
    sorted_keys = key_in[order]
    want = corner_src * n_charts + face_chart[:, None]
    pos = np.clip(np.searchsorted(sorted_keys, want), 0, max(len(order) - 1, 0))
    found = sorted_keys[pos] == want
    copy = np.where(found, order[pos], -1)

    # One output vertex per (LOD vertex, chart).
    corner_chart = np.broadcast_to(face_chart[:, None], faces.shape)
    flat = (faces.astype(np.int64) * n_charts + corner_chart).ravel()
    srt = np.argsort(flat, kind="stable")
    s_flat = flat[srt]
    starts = np.r_[True, s_flat[1:] != s_flat[:-1]] if len(s_flat) else np.zeros(0, bool)
    uid = np.cumsum(starts) - 1
    out_index = np.empty(len(flat), dtype=np.int64)
    out_index[srt] = uid
    rep = srt[starts]
    lod_vertex = faces.ravel()[rep]
    out_chart = corner_chart.ravel()[rep]
    in_vertex = copy.ravel()[rep]
    out_faces = out_index.reshape(-1, 3)
    vertices = np.asarray(lod.vertices, dtype=np.float64)[lod_vertex]
    saliency = np.asarray(lod.saliency, dtype=np.float64)[lod_vertex]

    # Vertices whose source has no copy in the chart: interpolate at the closest
    # point of that chart's input faces.
    missing = np.flatnonzero(in_vertex < 0)
    interp_face = np.zeros(len(missing), dtype=np.int64)
    interp_bary = np.zeros((len(missing), 3))
    if len(missing):
        face_chart_in = chart[f_in[:, 0]]
        for c in np.unique(out_chart[missing]):
            rows = missing[out_chart[missing] == c]
            ids = np.flatnonzero(face_chart_in == c)
            k = min(4, len(ids))
            _, near = cKDTree(v_in[f_in[ids]].mean(axis=1)).query(vertices[rows], k=k)
            near = ids[np.asarray(near).reshape(len(rows), -1)]
            best_f, best_b = _closest_barycentric(vertices[rows], v_in, f_in, near)
            sel = np.searchsorted(missing, rows)
            interp_face[sel] = best_f
            interp_bary[sel] = best_b

    def carry(values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        out = np.empty((len(lod_vertex),) + values.shape[1:])
        have = in_vertex >= 0
        out[have] = values[in_vertex[have]]
        if len(missing):
            out[missing] = np.einsum("ij,ij...->i...", interp_bary, values[f_in[interp_face]])
        return out

    return _build(input_mesh, vertices, out_faces, carry), saliency


def _build(input_mesh, vertices, faces, carry) -> trimesh.Trimesh:
    """The output mesh with each carried attribute resampled by ``carry(values)``."""
    attrs = _carried(input_mesh)
    kwargs = {}
    if "normals" in attrs:
        nrm = carry(attrs["normals"])
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        kwargs["vertex_normals"] = nrm / np.where(length > 0, length, 1.0)
    visual = None
    if "uv" in attrs:
        material = getattr(input_mesh.visual, "material", None)
        visual = trimesh.visual.TextureVisuals(uv=carry(attrs["uv"]), material=material)
    elif "colors" in attrs:
        rgba = np.clip(np.rint(carry(attrs["colors"])), 0, 255).astype(np.uint8)
        visual = trimesh.visual.ColorVisuals(vertex_colors=rgba)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False, visual=visual, **kwargs)


def _transfer_by_wedge(input_mesh, lod: SimplifiedMesh) -> tuple[trimesh.Trimesh, np.ndarray]:
    """One output vertex per (LOD vertex, wedge) of its corners; each takes its
    wedge's attributes (the input copy on that side of every seam)."""
    faces = np.asarray(lod.faces, dtype=np.int64)
    wedges = np.asarray(lod.wedges, dtype=np.int64)
    n_w = int(wedges.max()) + 1 if wedges.size else 1
    flat = (faces * n_w + wedges).ravel()
    uniq, inverse = np.unique(flat, return_inverse=True)
    lod_vertex, wedge = uniq // n_w, uniq % n_w
    vertices = np.asarray(lod.vertices, dtype=np.float64)[lod_vertex]
    saliency = np.asarray(lod.saliency, dtype=np.float64)[lod_vertex]
    mesh = _build(input_mesh, vertices, inverse.reshape(-1, 3), lambda values: values[wedge])
    return mesh, saliency


def _closest_barycentric(points, v, f, candidates):
    """Closest point of each point over its candidate faces, as (face, barycentric)."""
    best_d = np.full(len(points), np.inf)
    best_f = np.zeros(len(points), dtype=np.int64)
    best_b = np.zeros((len(points), 3))
    for j in range(candidates.shape[1]):
        fid = candidates[:, j]
        a, b, c = (v[f[fid, k]] for k in range(3))
        bary = _project_barycentric(points, a, b, c)
        q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
        d = np.linalg.norm(points - q, axis=1)
        better = d < best_d
        best_d[better] = d[better]
        best_f[better] = fid[better]
        best_b[better] = bary[better]
    return best_f, best_b


def _project_barycentric(p, a, b, c):
    """Barycentric coordinates of p projected on the triangle plane, clamped inside."""
    e0, e1, d = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", e0, e0)
    d01 = np.einsum("ij,ij->i", e0, e1)
    d11 = np.einsum("ij,ij->i", e1, e1)
    d20 = np.einsum("ij,ij->i", d, e0)
    d21 = np.einsum("ij,ij->i", d, e1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    y = (d11 * d20 - d01 * d21) / den
    z = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1.0 - y - z, y, z], axis=1), 0.0, None)
    return bary / np.maximum(bary.sum(axis=1, keepdims=True), 1e-300)
