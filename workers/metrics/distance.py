"""Metro-style surface distances between a mesh and its simplification.

Points are sampled on one surface (its vertices plus area-uniform random points
in its faces) and their exact distance to the other surface — to the closest
point on any triangle, not just the closest vertex — is measured, in both
directions. A bounding-volume hierarchy over the triangles answers each query by
branch and bound (:class:`SurfaceDistance`), so the distances are exact: the
minimum over every triangle.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import trimesh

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


# Inlined into the search loops: as a called function each evaluation would build
# three array views.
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


#: Most faces per leaf of the hierarchy (benchmarks/distance.py --leaf compares).
LEAF = 8
#: Bits of the Morton code per axis (3 x 21 = 63 bits of a uint64).
_MORTON_BITS = 21
#: A box is skipped when its squared distance times this exceeds the best squared
#: distance so far: the slack keeps a triangle whose computed distance rounds below
#: its box's computed distance from being skipped.
_SLACK = 1.0 - 1e-10


@nb.njit(cache=True, nogil=True)
def _spread(x):
    """The 21 low bits of x spread to every third bit (Morton code of one axis)."""
    x = x & np.uint64(0x1FFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


@nb.njit(cache=True, nogil=True)
def _morton(v, f):
    """Morton codes of the faces' bounding-box centres, quantised in their bounds."""
    n = f.shape[0]
    centre = np.empty((n, 3))
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(n):
        for d in range(3):
            a, b, c = v[f[i, 0], d], v[f[i, 1], d], v[f[i, 2], d]
            m = 0.5 * (min(a, b, c) + max(a, b, c))
            centre[i, d] = m
            lo[d] = min(lo[d], m)
            hi[d] = max(hi[d], m)
    top = float((1 << _MORTON_BITS) - 1)
    scale = np.empty(3)
    for d in range(3):
        scale[d] = top / (hi[d] - lo[d]) if hi[d] > lo[d] else 0.0
    code = np.empty(n, dtype=np.uint64)
    for i in range(n):
        key = np.uint64(0)
        for d in range(3):
            q = np.uint64(min(max((centre[i, d] - lo[d]) * scale[d], 0.0), top))
            key |= _spread(q) << np.uint64(d)
        code[i] = key
    return code


@nb.njit(cache=True, nogil=True)
def _split(code, lo, hi):
    """Where to split the sorted codes[lo:hi]: at the first code with the highest bit
    in which the run's first and last codes differ set (the halves are the two
    halves of the smallest Morton cell holding the run), at the middle where all
    codes are equal."""
    a, b = code[lo], code[hi - 1]
    if a == b:
        return (lo + hi) // 2
    x = a ^ b
    bit = np.uint64(1)
    while x > np.uint64(1):
        x >>= np.uint64(1)
        bit <<= np.uint64(1)
    # first index in [lo, hi) whose code has that bit set (codes are sorted, and
    # share every higher bit)
    i, j = lo, hi - 1
    while i < j:
        m = (i + j) // 2
        if code[m] & bit:
            j = m
        else:
            i = m + 1
    return i


@nb.njit(cache=True, nogil=True)
def _point_codes(points, box):
    """Morton codes of points quantised in the box ``(min xyz, max xyz)`` (points
    outside it clamped to it)."""
    top = float((1 << _MORTON_BITS) - 1)
    code = np.empty(points.shape[0], dtype=np.uint64)
    for i in range(points.shape[0]):
        key = np.uint64(0)
        for d in range(3):
            w = box[3 + d] - box[d]
            x = (points[i, d] - box[d]) * (top / w) if w > 0 else 0.0
            key |= _spread(np.uint64(min(max(x, 0.0), top))) << np.uint64(d)
        code[i] = key
    return code


@nb.njit(cache=True, nogil=True)
def _build(v, f, order, code, leaf):
    """The hierarchy over the faces in Morton order (``order``, with their sorted
    ``code``).

    Returns the faces in that order, ``(n, 3)`` int32, and per node its
    box ``(min xyz, max xyz)``, its first child (the second is the next node; -1 for
    a leaf) and its faces ``[start, end)`` in that order. A run of more than
    ``leaf`` faces splits as :func:`_split` says, breadth first, so a parent
    precedes its children.
    """
    n = order.shape[0]
    fs = np.empty((n, 3), dtype=np.int32)
    for i in range(n):
        for k in range(3):
            fs[i, k] = f[order[i], k]
    # np.empty, not np.full: the pages past the last node are never touched
    size = max(2 * n - 1, 1)
    child = np.empty(size, dtype=np.int32)
    start = np.empty(size, dtype=np.int32)
    end = np.empty(size, dtype=np.int32)
    start[0], end[0] = 0, n
    count = 1
    i = 0
    while i < count:
        lo, hi = start[i], end[i]
        child[i] = -1
        if hi - lo > leaf:
            mid = _split(code, lo, hi)
            child[i] = count
            start[count], end[count] = lo, mid
            start[count + 1], end[count + 1] = mid, hi
            count += 2
        i += 1
    box = np.empty((count, 6))
    for i in range(count - 1, -1, -1):
        c = child[i]
        if c < 0:
            x0 = y0 = z0 = np.inf
            x1 = y1 = z1 = -np.inf
            for t in range(start[i], end[i]):
                for k in range(3):
                    j = fs[t, k]  # each corner read once (the vertices are not in order)
                    x, y, z = v[j, 0], v[j, 1], v[j, 2]
                    x0, x1 = min(x0, x), max(x1, x)
                    y0, y1 = min(y0, y), max(y1, y)
                    z0, z1 = min(z0, z), max(z1, z)
            box[i, 0], box[i, 1], box[i, 2] = x0, y0, z0
            box[i, 3], box[i, 4], box[i, 5] = x1, y1, z1
        else:
            for d in range(3):
                box[i, d] = min(box[c, d], box[c + 1, d])
                box[i, 3 + d] = max(box[c, 3 + d], box[c + 1, 3 + d])
    return fs, box, child[:count], start[:count], end[:count]


@nb.njit(cache=True, inline="always")
def _box_sq(px, py, pz, box, i):
    dx = max(box[i, 0] - px, 0.0, px - box[i, 3])
    dy = max(box[i, 1] - py, 0.0, py - box[i, 4])
    dz = max(box[i, 2] - pz, 0.0, pz - box[i, 5])
    return dx * dx + dy * dy + dz * dz


@nb.njit(cache=True, nogil=True)
def _nearest(points, v, fs, box, child, start, end, out, lo, hi):
    """Distance of points[lo:hi] to the nearest face, into out: depth first, the
    nearer child first, skipping every node whose box is farther than the best face
    so far (branch and bound; every face it skips is farther, so the minimum is the
    minimum over all faces)."""
    # The stack holds at most depth + 1 nodes: 63 bit splits plus log2(n) halvings.
    stack = np.empty(128, dtype=np.int64)
    sdist = np.empty(128)
    for i in range(lo, hi):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best = np.inf
        stack[0], sdist[0] = 0, 0.0
        sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if sdist[sp] * _SLACK > best:
                continue
            c = child[node]
            if c < 0:
                for t in range(start[node], end[node]):
                    d = _point_triangle_sq(px, py, pz, v[fs[t, 0]], v[fs[t, 1]], v[fs[t, 2]])
                    if d < best:
                        best = d
                continue
            da = _box_sq(px, py, pz, box, c)
            db = _box_sq(px, py, pz, box, c + 1)
            near, far, dn, df = c, c + 1, da, db
            if db < da:
                near, far, dn, df = c + 1, c, db, da
            if df * _SLACK <= best:
                stack[sp], sdist[sp] = far, df
                sp += 1
            if dn * _SLACK <= best:
                stack[sp], sdist[sp] = near, dn
                sp += 1
        out[i] = np.sqrt(best)


@nb.njit(cache=True, nogil=True)
def _faces_within(p, r_sq, v, fs, box, child, start, end):
    """Positions (in Morton order) of the faces whose bounding box is within
    ``sqrt(r_sq)`` of p."""
    found = []
    stack = np.empty(128, dtype=np.int64)
    stack[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _box_sq(p[0], p[1], p[2], box, node) * _SLACK > r_sq:
            continue
        c = child[node]
        if c >= 0:
            stack[sp], stack[sp + 1] = c, c + 1
            sp += 2
            continue
        for t in range(start[node], end[node]):
            dd = 0.0
            for d in range(3):
                a, b, c = v[fs[t, 0], d], v[fs[t, 1], d], v[fs[t, 2], d]
                lo_, hi_ = min(a, b, c), max(a, b, c)
                x = max(lo_ - p[d], 0.0, p[d] - hi_)
                dd += x * x
            if dd * _SLACK <= r_sq:
                found.append(t)
    return np.array(found, dtype=np.int64)


@nb.njit(cache=True, nogil=True)
def _triangles(v, f, centroid, r, lo=0, hi=-1):
    """Centroid ``(a + b + c) / 3`` and radius about the centroid (the largest corner
    distance) of each face; bit-identical to the array form (gather, mean,
    ``einsum`` of the corner offsets) the proxies of
    :meth:`SurfaceDistance.faces_near` were first computed with. Faces lo … hi − 1
    (default: all)."""
    for i in range(lo, f.shape[0] if hi < 0 else hi):
        for d in range(3):
            centroid[i, d] = (v[f[i, 0], d] + v[f[i, 1], d] + v[f[i, 2], d]) / 3.0
        best = 0.0
        for k in range(3):
            dx = v[f[i, k], 0] - centroid[i, 0]
            dy = v[f[i, k], 1] - centroid[i, 1]
            dz = v[f[i, k], 2] - centroid[i, 2]
            q = (dx * dx + dz * dz) + dy * dy  # the order numpy's einsum adds them in
            if k == 0 or q > best:
                best = q
        r[i] = np.sqrt(best)


def _sub_centroids(level: int) -> np.ndarray:
    """(u, v) of the centroids of the level² sub-triangles of a regular split."""
    uv = []
    for i in range(level):
        for j in range(level - i):
            uv.append(((3 * i + 1) / (3 * level), (3 * j + 1) / (3 * level)))
            if i + j <= level - 2:
                uv.append(((3 * i + 2) / (3 * level), (3 * j + 2) / (3 * level)))
    return np.asarray(uv)


def _proxies(tri: np.ndarray, centroid: np.ndarray, level: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Proxy points of the faces ``tri`` and the index (into ``tri``) of each one's
    face: the centroid of a level-1 face, the L² sub-centroids of a level-L face."""
    proxies = [centroid[level == 1]]
    owner = [np.flatnonzero(level == 1)]
    for lv in np.unique(level[level > 1]):
        ids = np.flatnonzero(level == lv)
        uv = _sub_centroids(int(lv))
        t = tri[ids]
        pts = (
            t[:, None, 0, :]
            + uv[None, :, 0:1] * (t[:, None, 1, :] - t[:, None, 0, :])
            + uv[None, :, 1:2] * (t[:, None, 2, :] - t[:, None, 0, :])
        )
        proxies.append(pts.reshape(-1, 3))
        owner.append(np.repeat(ids, len(uv)))
    return np.vstack(proxies), np.concatenate(owner)


class SurfaceDistance:
    """Exact point-to-surface distances to one triangle mesh, reusable across queries.

    Notes
    -----
    A bounding-volume hierarchy over the faces, built as a linear BVH (Lauterbach
    et al., "Fast BVH construction on GPUs", Eurographics 2009): the faces sorted by
    the Morton code of their box centres, and each run of more than :data:`LEAF`
    faces split where the highest bit in which its first and last codes differ
    changes (Karras, "Maximizing parallelism in the construction of BVHs, octrees,
    and k-d trees", HPG 2012; built top-down here, on one thread), in halves where
    all its codes are equal. Splitting the sorted run in halves instead, tried
    first, gives overlapping boxes at the jumps of the Morton curve, and a query
    then tests many more faces. A query descends depth first, nearer
    child first, and skips every node whose box is farther than the best face found
    (branch and bound): the result is the minimum of :func:`_point_triangle_sq`
    over all faces, with no candidate count to certify or retry, and a point far
    from the surface costs a descent like any other (a uniform grid would have to
    search (D / h)³ cells at distance D, and its cell size h would be one more
    setting to tune for meshes of uneven triangle sizes). The faces are kept in
    Morton order (as vertex ids into a copy of the vertices) and the queries are
    answered in Morton order, so consecutive queries read nearby memory. Each
    point's result does not depend on the others, so the threads' split of the
    points changes nothing.
    """

    def __init__(self, mesh: trimesh.Trimesh):
        v = np.ascontiguousarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        self.n = len(f)
        #: face id of each position in Morton order
        code = _morton(v, f)
        self.order = np.argsort(code)
        if self.n:
            self.v = v.copy()  # not a view of the mesh's vertices: they may change
            self.fs, self.box, self.child, self.start, self.end = _build(
                v, f, self.order, code[self.order], LEAF)
        self._proxy = None

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the surface (ValueError without faces)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(points))
        if not len(points):
            return out
        if not self.n:
            raise ValueError("distance to a surface without faces")
        # In Morton order, consecutive queries descend to nearby nodes and faces,
        # which are then in cache.
        perm = np.argsort(_point_codes(points, self.box[0]))
        sorted_pts = points[perm]
        dist = np.empty(len(points))
        over_ranges(len(points), lambda lo, hi: _nearest(
            sorted_pts, self.v, self.fs, self.box, self.child, self.start, self.end, dist, lo, hi),
            min_rows=2_000)
        out[perm] = dist
        return out

    def faces_near(self, points: np.ndarray, k: int) -> np.ndarray:
        """Sorted ids of the faces owning the ``k`` proxy points nearest to each point.

        The proxies are each face's centroid or, for a face whose centroid radius r
        (largest corner distance) exceeds the 90th percentile r₉₀, the centroids of
        a regular L² split (L = ⌈r / r₉₀⌉, at most 64), so that every point of a face
        is within ρ = max r / L of one of its proxies: "near" by proxies weighs a
        large face by its parts. A face at distance D from p has a proxy within
        D + ρ, so the k nearest proxies are within R = D_min + ρ once k proxies are
        (R doubled until they are), and a proxy within R lies in a face whose box is
        within R: the proxies of those faces are enough.
        """
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if not self.n or not len(points) or k <= 0:
            return np.zeros(0, dtype=np.int64)
        if self._proxy is None:
            centroid, r = np.empty((self.n, 3)), np.empty(self.n)
            over_ranges(self.n, lambda lo, hi: _triangles(self.v, self.fs, centroid, r, lo, hi),
                        min_rows=50_000)
            r0 = float(np.quantile(r, 0.9))
            level = np.ones(self.n, dtype=np.int64)
            if r0 > 0:
                level = np.clip(np.ceil(r / r0).astype(np.int64), 1, 64)
            self._proxy = (centroid, level, float(np.max(r / level)))
        centroid, level, rho = self._proxy
        total = int(np.sum(level * level))  # proxies of all faces (L² each)
        k = min(int(k), total)
        faces = []
        for p, d0 in zip(points, self(points), strict=True):
            reach = d0 + rho
            while True:
                near = _faces_within(p, reach * reach, self.v, self.fs, self.box,
                                     self.child, self.start, self.end)
                pts, owner = _proxies(self.v[self.fs[near]], centroid[near], level[near])
                d = np.sqrt(np.sum((pts - p) ** 2, axis=1))
                if len(near) == self.n or np.count_nonzero(d <= reach) >= k:
                    break
                reach = 2 * reach if reach > 0 else max(float(np.ptp(self.box[0])), 1.0)
            faces.append(near[owner[np.argsort(d, kind="stable")[:k]]])
        return np.unique(self.order[np.concatenate(faces)])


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
