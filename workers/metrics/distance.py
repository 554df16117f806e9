"""Metro-style surface distances between a mesh and its simplification.

Points are sampled on one surface (its vertices plus area-uniform random points
in its faces) and their exact distance to the other surface — to the closest
point on any triangle, not just the closest vertex — is measured, in both
directions. A k-d tree over triangle centroids proposes candidate triangles; a
candidate set is accepted only when no other triangle can be closer (centroid
distance minus the largest centroid-to-corner radius), and widened otherwise,
so the distances are exact.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from workers.config import job_threads
from workers.geometry import bounding_box_diagonal, face_areas
from workers.geometry.measures import uniform_barycentric
from workers.parallel import over_ranges


@nb.njit(cache=True, inline="always")
def _segment_sq(px, py, pz, a, b):
    """Squared distance from p to the segment ab."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    ee = abx * abx + aby * aby + abz * abz
    t = 0.0
    if ee > 0.0:
        t = min(max((apx * abx + apy * aby + apz * abz) / ee, 0.0), 1.0)
    dx, dy, dz = apx - t * abx, apy - t * aby, apz - t * abz
    return dx * dx + dy * dy + dz * dz


# Inlined into the candidate loop: as a called function each evaluation built
# three array views (~200 ns); inlined it is ~3x faster (igea 269K faces vs its
# 10 % LOD: error_report 11.7 s -> 4.4 s together with k = 16 below).
@nb.njit(cache=True, inline="always")
def _point_triangle_sq(px, py, pz, a, b, c):
    """Squared distance from p to triangle (a, b, c) (Ericson, RTCD, Sec. 5.1.5).

    Zero-area triangles (two equal corners, collinear corners) are measured as the
    segments or point they are: where Ericson's method divides by an edge's or the
    triangle's squared length, a zero one takes the limit instead of dividing.
    """
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = a[0], a[1], a[2]
    else:
        bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = b[0], b[1], b[2]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            # d1 - d3 = |ab|² (zero when a = b: a is the closest point)
            v = d1 / (d1 - d3) if d1 > d3 else 0.0
            qx, qy, qz = a[0] + v * abx, a[1] + v * aby, a[2] + v * abz
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = c[0], c[1], c[2]
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            w = d2 / (d2 - d6) if d2 > d6 else 0.0
            qx, qy, qz = a[0] + w * acx, a[1] + w * acy, a[2] + w * acz
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            e = (d4 - d3) + (d5 - d6)  # |bc|²
            w = (d4 - d3) / e if e > 0.0 else 0.0
            qx = b[0] + w * (c[0] - b[0])
            qy = b[1] + w * (c[1] - b[1])
            qz = b[2] + w * (c[2] - b[2])
        elif va + vb + vc > 0.0:
            denom = 1.0 / (va + vb + vc)
            v = vb * denom
            w = vc * denom
            qx = a[0] + abx * v + acx * w
            qy = a[1] + aby * v + acy * w
            qz = a[2] + abz * v + acz * w
        else:
            # va + vb + vc = |ab × ac|²: a zero-area triangle (collinear corners)
            # that rounding sent past the edge tests: its closest point is on an edge.
            return min(_segment_sq(px, py, pz, a, b), _segment_sq(px, py, pz, b, c),
                       _segment_sq(px, py, pz, c, a))
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz


@nb.njit(cache=True, nogil=True)
def _min_over_candidates(points, cand, tri, best, lo, hi):
    """Distance of points[lo:hi] to their nearest candidate triangle, into best."""
    k = cand.shape[1]
    for i in range(lo, hi):
        m = np.inf
        for j in range(k):
            t = cand[i, j]
            if t < 0 or t >= tri.shape[0]:
                continue
            d = _point_triangle_sq(
                points[i, 0], points[i, 1], points[i, 2], tri[t, 0], tri[t, 1], tri[t, 2]
            )
            if d < m:
                m = d
        best[i] = np.sqrt(m)


@nb.njit(cache=True, nogil=True)
def _triangles(v, f, tri, centroid, r):
    """Corners, centroid ``(a + b + c) / 3`` and radius about the centroid (the
    largest corner distance) of each face, in one pass; bit-identical to the array
    form (gather, mean, ``einsum`` of the corner offsets) it replaces."""
    for i in range(f.shape[0]):
        for k in range(3):
            for d in range(3):
                tri[i, k, d] = v[f[i, k], d]
        for d in range(3):
            centroid[i, d] = (tri[i, 0, d] + tri[i, 1, d] + tri[i, 2, d]) / 3.0
        best = 0.0
        for k in range(3):
            dx = tri[i, k, 0] - centroid[i, 0]
            dy = tri[i, k, 1] - centroid[i, 1]
            dz = tri[i, k, 2] - centroid[i, 2]
            q = (dx * dx + dz * dz) + dy * dy  # the order numpy's einsum adds them in
            if k == 0 or q > best:
                best = q
        r[i] = np.sqrt(best)


def _nearest_candidates(points, cand, tri) -> np.ndarray:
    """:func:`_min_over_candidates` over all points, in chunks on the job's threads."""
    best = np.empty(len(points))
    over_ranges(len(points), lambda lo, hi: _min_over_candidates(points, cand, tri, best, lo, hi),
                min_rows=5_000)  # fmt: skip
    return best


def _sub_centroids(level: int) -> np.ndarray:
    """(u, v) of the centroids of the level² sub-triangles of a regular split."""
    uv = []
    for i in range(level):
        for j in range(level - i):
            uv.append(((3 * i + 1) / (3 * level), (3 * j + 1) / (3 * level)))
            if i + j <= level - 2:
                uv.append(((3 * i + 2) / (3 * level), (3 * j + 2) / (3 * level)))
    return np.asarray(uv)


class SurfaceDistance:
    """Exact point-to-surface distances to one triangle mesh, reusable across queries.

    Notes
    -----
    The k-d tree holds proxy points: each triangle's centroid, or for triangles
    larger than the 90th-percentile radius the centroids of a regular L² split
    (L = ⌈r / r₉₀⌉), so that every point of every triangle lies within r₉₀ of one
    of its proxies. A query's nearest proxies give candidate triangles; the
    result is certified exact when the best candidate distance is at most the
    k-th proxy distance minus r₉₀ (no other triangle can be closer), and the
    query is retried with twice the candidates otherwise (doubling, not
    quadrupling: most queries that 16 candidates do not certify, 32 do, and a jump to
    64 would cost them twice as much).
    """

    _MAX_LEVEL = 64

    def __init__(self, mesh: trimesh.Trimesh):
        v = np.ascontiguousarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        self.tri = np.empty((len(f), 3, 3))
        centroid = np.empty((len(f), 3))
        r = np.empty(len(f))
        _triangles(v, f, self.tri, centroid, r)
        self.n = len(f)
        r0 = float(np.quantile(r, 0.9)) if self.n else 0.0
        level = np.ones(self.n, dtype=np.int64)
        if r0 > 0:
            level = np.clip(np.ceil(r / r0).astype(np.int64), 1, self._MAX_LEVEL)
        self.radius = float(np.max(r / level)) if self.n else 0.0
        proxies = [centroid[level == 1]]
        owner = [np.flatnonzero(level == 1)]
        for lv in np.unique(level[level > 1]):
            ids = np.flatnonzero(level == lv)
            uv = _sub_centroids(int(lv))
            t = self.tri[ids]
            pts = (
                t[:, None, 0, :]
                + uv[None, :, 0:1] * (t[:, None, 1, :] - t[:, None, 0, :])
                + uv[None, :, 1:2] * (t[:, None, 2, :] - t[:, None, 0, :])
            )
            proxies.append(pts.reshape(-1, 3))
            owner.append(np.repeat(ids, len(uv)))
        self.owner = np.concatenate(owner)
        # An unbalanced tree (sliding midpoint splits) builds ~2x faster and answers
        # these queries as fast.
        self.tree = cKDTree(np.vstack(proxies), balanced_tree=False, compact_nodes=False)
        self.n_proxies = len(self.owner)

    def __call__(self, points: np.ndarray, k: int = 16) -> np.ndarray:
        """Distance from each point to the surface.

        ``k`` is the first number of proxies tried (16: at 8 only ~10 % of the
        points of a 269K-face original were certified against its 10 % LOD, so
        most queries were repeated at 32).
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        out = np.empty(len(points))
        todo = np.arange(len(points))
        while len(todo):
            kk = min(k, self.n_proxies)
            cd, cand = self.tree.query(points[todo], k=kk, workers=job_threads())
            cd = cd.reshape(len(todo), kk)
            cand = self.owner[cand.reshape(len(todo), kk)]
            d = _nearest_candidates(points[todo], cand, self.tri)
            # Any triangle not among the candidates is at least this far away.
            certain = (kk == self.n_proxies) | (d <= cd[:, -1] - self.radius)
            out[todo[certain]] = d[certain]
            todo = todo[~certain]
            k *= 2
        return out


class AreaSampler:
    """Area-uniform random points on one mesh's faces, its face areas computed once."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.v = np.asarray(mesh.vertices, dtype=np.float64)
        self.f = np.asarray(mesh.faces, dtype=np.int64)
        self.cdf = np.cumsum(face_areas(self.v, self.f)) if len(self.f) else np.zeros(0)

    def __call__(self, count: int, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``count`` points: (points, face, barycentric), as :func:`sample_surface`."""
        if count <= 0 or not len(self.cdf) or self.cdf[-1] <= 0:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        face = np.searchsorted(self.cdf, rng.random(count) * self.cdf[-1], side="right")
        face = np.minimum(face, len(self.f) - 1)
        bary = uniform_barycentric(rng, count)
        points = np.einsum("ij,ijk->ik", bary, self.v[self.f[face]])
        return points, face, bary


def sample_surface(
    mesh: trimesh.Trimesh, count: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform random points on the faces.

    Returns
    -------
    points : (count, 3) float64
    face : (count,) int64
    barycentric : (count, 3) float64
    """
    return AreaSampler(mesh)(count, np.random.default_rng(seed))


def used_vertices(faces: np.ndarray, n: int) -> np.ndarray:
    """Sorted ids of the vertices some face uses (a mask: ``np.unique`` of the corners
    sorts them, several times slower at millions of faces)."""
    mask = np.zeros(n, dtype=bool)
    mask[np.asarray(faces, dtype=np.int64).ravel()] = True
    return np.flatnonzero(mask)


def _stats(d: np.ndarray) -> dict[str, float]:
    if d.size == 0:
        return {"max": 0.0, "mean": 0.0, "rms": 0.0}
    return {
        "max": float(d.max()),
        "mean": float(d.mean()),
        "rms": float(np.sqrt(np.mean(d * d))),
    }


def hausdorff(
    a: trimesh.Trimesh,
    b: trimesh.Trimesh,
    samples: int | None = None,
    seed: int = 0,
    normalise_by: float | None = None,
) -> dict[str, dict[str, float]]:
    """Symmetric Metro-style Hausdorff distance between two surfaces.

    Parameters
    ----------
    a, b : trimesh.Trimesh
    samples : int, optional
        Random face samples per direction, on top of the sampled surface's
        vertices; default one per face of the larger mesh.
    seed : int
    normalise_by : float, optional
        Divide every distance by this (default: ``a``'s bounding-box diagonal).

    Returns
    -------
    dict
        ``{"a_to_b": {max, mean, rms}, "b_to_a": {...}, "symmetric": {...}}``;
        symmetric max is the larger one-sided max (the Hausdorff distance), and
        symmetric mean and RMS are the larger one-sided values (Metro reports one
        direction at a time; taking the larger keeps a one-sided collapse from
        hiding).

    References
    ----------
    .. [1] P. Cignoni, C. Rocchini and R. Scopigno, "Metro: measuring error on
       simplified surfaces", Computer Graphics Forum 17(2), 1998.
    """
    scale = normalise_by if normalise_by is not None else bounding_box_diagonal(a.vertices)
    scale = float(scale) or 1.0
    count = samples if samples is not None else max(len(a.faces), len(b.faces))
    da = _one_sided(a, SurfaceDistance(b), count, seed) / scale
    db = _one_sided(b, SurfaceDistance(a), count, seed + 1) / scale
    fa, fb = _stats(da), _stats(db)
    sym = {k: max(fa[k], fb[k]) for k in fa}
    return {"a_to_b": fa, "b_to_a": fb, "symmetric": sym}


def _one_sided(src: trimesh.Trimesh, dist: SurfaceDistance, count: int, seed: int) -> np.ndarray:
    pts, _, _ = sample_surface(src, count, seed)
    used = used_vertices(src.faces, len(src.vertices))
    return dist(np.vstack([np.asarray(src.vertices, dtype=np.float64)[used], pts]))
