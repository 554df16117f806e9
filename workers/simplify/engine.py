"""One quadric-error edge-collapse engine shared by the saliency-guided simplifiers.

Garland and Heckbert's QEM edge collapse, written as numba kernels
(``cache=True``) driven from Python, with an indexed 8-ary min-heap holding one
entry per vertex: its cheapest collapsible edge. The simplifiers differ only in
three inputs:

- ``weights``: a per-vertex factor on the vertex's quadric (Lee et al. 2005's
  saliency weighting; 1 for plain QEM),
- ``alpha``, ``mu`` and ``saliency``: the blended key of Bulbul et al. 2010
  (Eq. 7) ``(1 − α)·q + α·μ·s``; ``α = 0`` gives the plain quadric error,
- ``locked``: vertices that never move and whose faces are never removed
  (Rouhafzay and Cretu, Sec. 3.9).

Every collapse keeps the surface's topology: the link condition, no collapse of
an interior edge between two boundary vertices, no collapse of a non-manifold
edge, no face flip (a face's normal may not turn by more than ~78°, cos < 0.2),
no tetrahedron pinch and no component vanishing. So a manifold input stays
manifold and a closed one stays closed. Boundary edges get a perpendicular
constraint plane (Garland and Heckbert 1997, Sec. 6.1) so open borders are kept.

Coordinates are centred and scaled to a unit bounding-box diagonal before the
quadrics are built, so quadric errors are in units of diagonal² (this makes
Eq. 7's constant μ mean the same thing on every mesh) and the 3 × 3 solves are
well conditioned.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass

import numba as nb
import numpy as np

from workers.config import job_threads
from workers.progress import Progress, null_progress

#: A collapse is rejected when a surviving face's unit normal would turn so that
#: its dot product with the old normal falls to this value or below (≈ 78°).
FLIP_COS = 0.2

# Run-loop return codes.
_DONE = 0
_HEAP_EMPTY = 1
_REFS_FULL = 2
_KEY_LIMIT = 3

# The partitioned pass (see collapse) runs when it would remove at least this many
# faces; below, thread start-up and the interface band are not worth it.
_PARALLEL_MIN_FACES = 50_000
# The partitioned pass compacts the refs first when fewer than this many free
# entries per live face are left (a run that fills its region compacts anyway).
_PARTITION_FREE_REFS = 3
# Each round of the partitioned pass collapses keys up to this factor above the
# cheapest key of all partitions.
_ROUND_SLACK = 1.5
# Sweeps (see collapse, Notes): each pass collapses, in curve order, the edges
# whose key is at most this quantile of the current best keys...
_SWEEP_QUANTILE = 0.3
# ...until this share of a level's collapses is left to the exact greedy order.
_GREEDY_SHARE = 0.1
# Levels that start with fewer live faces take no sweeps: their working set is
# within a few times the cache, and the sweeps bought nothing there (see Notes).
_SWEEP_MIN_FACES = 500_000
# A pass that removes less than this share of what is left to sweep ends the sweeps.
_SWEEP_MIN_PROGRESS = 0.01
# The quantile is estimated from every this-many-th vertex.
_SWEEP_SAMPLE = 8


# --------------------------------------------------------------------------
# Quadric helpers. A quadric is 10 floats: a00 a01 a02 a11 a12 a22 b0 b1 b2 c,
# Q(x) = xᵀAx + 2bᵀx + c.
# --------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def _qeval(q, x, y, z):
    return (
        q[0] * x * x
        + 2.0 * q[1] * x * y
        + 2.0 * q[2] * x * z
        + q[3] * y * y
        + 2.0 * q[4] * y * z
        + q[5] * z * z
        + 2.0 * (q[6] * x + q[7] * y + q[8] * z)
        + q[9]
    )


@nb.njit(cache=True)
def _add_plane(Q, v, nx, ny, nz, d, w):
    Q[v, 0] += w * nx * nx
    Q[v, 1] += w * nx * ny
    Q[v, 2] += w * nx * nz
    Q[v, 3] += w * ny * ny
    Q[v, 4] += w * ny * nz
    Q[v, 5] += w * nz * nz
    Q[v, 6] += w * d * nx
    Q[v, 7] += w * d * ny
    Q[v, 8] += w * d * nz
    Q[v, 9] += w * d * d


@nb.njit(cache=True, inline="always")
def _placement(q, pos, a, b, out):
    """Optimal position of the quadric ``q`` (Garland–Heckbert Sec. 4), or the best
    of the endpoints and the midpoint when A is (nearly) singular. Writes ``out``
    and returns the quadric error there (clamped at 0)."""
    a00, a01, a02, a11, a12, a22 = q[0], q[1], q[2], q[3], q[4], q[5]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    scale = abs(a00) + abs(a11) + abs(a22)
    ex = pos[b, 0] - pos[a, 0]
    ey = pos[b, 1] - pos[a, 1]
    ez = pos[b, 2] - pos[a, 2]
    elen2 = ex * ex + ey * ey + ez * ez
    if scale > 0.0 and abs(det) > 1e-9 * scale * scale * scale:
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        inv = 1.0 / det
        x = -(c00 * q[6] + c01 * q[7] + c02 * q[8]) * inv
        y = -(c01 * q[6] + c11 * q[7] + c12 * q[8]) * inv
        z = -(c02 * q[6] + c12 * q[7] + c22 * q[8]) * inv
        # An optimum far off the edge comes from a nearly flat quadric; keep the
        # vertex local (beyond ~2 edge lengths from the midpoint, fall back).
        mx = x - 0.5 * (pos[a, 0] + pos[b, 0])
        my = y - 0.5 * (pos[a, 1] + pos[b, 1])
        mz = z - 0.5 * (pos[a, 2] + pos[b, 2])
        if mx * mx + my * my + mz * mz <= 4.0 * elen2:
            out[0] = x
            out[1] = y
            out[2] = z
            e = _qeval(q, x, y, z)
            return e if e > 0.0 else 0.0
    best = np.inf
    for k in range(3):
        t = 0.5 * k
        x = pos[a, 0] + t * ex
        y = pos[a, 1] + t * ey
        z = pos[a, 2] + t * ez
        e = _qeval(q, x, y, z)
        if e < best:
            best = e
            out[0] = x
            out[1] = y
            out[2] = z
    return best if best > 0.0 else 0.0


@nb.njit(cache=True, inline="always")
def _at_vertex(q, pos, v, out):
    for k in range(3):
        out[k] = pos[v, k]
    e = _qeval(q, pos[v, 0], pos[v, 1], pos[v, 2])
    return e if e > 0.0 else 0.0


@nb.njit(cache=True, inline="always")
def _place(q, pos, seam, a, b, out):
    """Placement of the merged vertex of (a, b) under the seam rule: free when
    neither is on an attribute seam, on the seam endpoint when one is, on the
    better endpoint when both are (a collapse along the seam, checked in
    :func:`_check`). Returns the quadric error there. ``seam`` is empty for a
    mesh without seams (no per-edge flag reads then)."""
    if seam.shape[0] == 0:
        return _placement(q, pos, a, b, out)
    if seam[a]:
        if not seam[b]:
            return _at_vertex(q, pos, a, out)
        ea = _qeval(q, pos[a, 0], pos[a, 1], pos[a, 2])
        eb = _qeval(q, pos[b, 0], pos[b, 1], pos[b, 2])
        return _at_vertex(q, pos, a if ea <= eb else b, out)
    if seam[b]:
        return _at_vertex(q, pos, b, out)
    return _placement(q, pos, a, b, out)


@nb.njit(cache=True, inline="always")
def _edge_key(Q, pos, sal, seam, a, b, cq, cs, tmpq, tmpp):
    """Collapse key ``cq·q + cs·max(s_a, s_b)`` at the merged vertex's placement."""
    for k in range(10):
        tmpq[k] = Q[a, k] + Q[b, k]
    err = _place(tmpq, pos, seam, a, b, tmpp)
    if cs == 0.0:
        return cq * err
    s = sal[a] if sal[a] > sal[b] else sal[b]
    return cq * err + cs * s


# --------------------------------------------------------------------------
# Setup kernels.
# --------------------------------------------------------------------------


@nb.njit(cache=True)
def _build_refs(faces, face_alive, n, cap):
    """Vertex → incident live faces (face id, corner), as runs in one array."""
    count = np.zeros(n, dtype=np.int32)
    m = faces.shape[0]
    for f in range(m):
        if face_alive[f]:
            for c in range(3):
                count[faces[f, c]] += 1
    start = np.empty(n, dtype=np.int64)
    acc = np.int64(0)
    for v in range(n):
        start[v] = acc
        acc += count[v]
    ref_face = np.empty(max(cap, acc + 16), dtype=np.int32)
    ref_corner = np.empty(max(cap, acc + 16), dtype=np.int8)
    fill = np.zeros(n, dtype=np.int64)
    for f in range(m):
        if face_alive[f]:
            for c in range(3):
                v = faces[f, c]
                k = start[v] + fill[v]
                ref_face[k] = f
                ref_corner[k] = c
                fill[v] += 1
    return start, count, ref_face, ref_corner, acc


@nb.njit(cache=True, inline="always")
def _unit_plane(ax, ay, az, bx, by, bz, ox, oy, oz):
    """The plane with normal a × b (made unit; zero if a ∥ b) through (ox, oy, oz):
    normal, offset, and |a × b|."""
    nx = ay * bz - az * by
    ny = az * bx - ax * bz
    nz = ax * by - ay * bx
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    if ln > 0.0:
        nx /= ln
        ny /= ln
        nz /= ln
    return nx, ny, nz, -(nx * ox + ny * oy + nz * oz), ln


@nb.njit(cache=True, inline="always")
def _face_plane(pos, faces, f):
    """Unit normal, offset and area of face f (zero normal for a degenerate face)."""
    i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
    nx, ny, nz, d, ln = _unit_plane(
        pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2],
        pos[k, 0] - pos[i, 0], pos[k, 1] - pos[i, 1], pos[k, 2] - pos[i, 2],
        pos[i, 0], pos[i, 1], pos[i, 2],
    )  # fmt: skip
    return nx, ny, nz, d, 0.5 * ln


@nb.njit(cache=True, inline="always")
def _edge_plane(pos, faces, f, v, w):
    """The plane through edge (v, w) perpendicular to face f, and the edge's
    squared length (Garland and Heckbert 1997, Sec. 6.1). Both endpoints build the
    same plane up to its sign, which does not enter the quadric."""
    nx, ny, nz, _d, _area = _face_plane(pos, faces, f)
    ex = pos[w, 0] - pos[v, 0]
    ey = pos[w, 1] - pos[v, 1]
    ez = pos[w, 2] - pos[v, 2]
    px, py, pz, d, lp = _unit_plane(ex, ey, ez, nx, ny, nz, pos[v, 0], pos[v, 1], pos[v, 2])
    return px, py, pz, d, lp > 0.0, ex * ex + ey * ey + ez * ez


@nb.njit(cache=True, inline="always")
def _wedge_at(faces, wedge, f, v):
    for c in range(3):
        if faces[f, c] == v:
            return wedge[f, c]
    return -1


@nb.njit(cache=True, nogil=True)
def _face_quadrics(pos, faces, weights, boundary_weight, vstart, vcount, ref_face, Q,
                   wedge, has_seams, boundary, nonmanifold, vlo, vhi):  # fmt: skip
    """Quadrics of the vertices in [vlo, vhi) into ``Q``: area-weighted face planes
    plus constraint planes along boundary edges and (``has_seams``) attribute-seam
    edges, times the vertex weight; their boundary and non-manifold flags into
    ``boundary`` and ``nonmanifold``. Disjoint ranges may run at once.

    One pass over the vertices, each summing the planes of its own faces and of
    its own boundary edges, written straight into the caller's rows: nothing is
    scattered, so the (n, 10) and (faces, 4) temporaries of a face-scatter pass
    (77 MB at 1M faces) are not needed. Same time and bit-identical quadrics as
    that version (measured at 1M faces)."""
    n = pos.shape[0]
    mark = np.full(n, -1, dtype=np.int64)
    cnt = np.zeros(n, dtype=np.int32)
    first = np.zeros(n, dtype=np.int64)
    last = np.zeros(n, dtype=np.int64)
    nbrs = np.empty(64, dtype=np.int64)
    q = np.empty((1, 10))
    for v in range(vlo, vhi):
        boundary[v] = False
        nonmanifold[v] = False
        for k in range(10):
            q[0, k] = 0.0
        nn = 0
        for r in range(vstart[v], vstart[v] + vcount[v]):
            f = ref_face[r]
            nx, ny, nz, d, area = _face_plane(pos, faces, f)
            _add_plane(q, 0, nx, ny, nz, d, area)
            for c in range(3):
                w = faces[f, c]
                if w == v:
                    continue
                if mark[w] != v:
                    mark[w] = v
                    cnt[w] = 0
                    first[w] = f
                    if nn == nbrs.shape[0]:
                        grown = np.empty(2 * nn, dtype=np.int64)
                        grown[:nn] = nbrs
                        nbrs = grown
                    nbrs[nn] = w
                    nn += 1
                cnt[w] += 1
                last[w] = f
        for t in range(nn):
            w = nbrs[t]
            if cnt[w] == 1:
                boundary[v] = True
                px, py, pz, d, ok, len2 = _edge_plane(pos, faces, last[w], v, w)
                if ok:
                    _add_plane(q, 0, px, py, pz, d, boundary_weight * len2)
            elif cnt[w] == 2 and has_seams:
                f0, f1 = first[w], last[w]
                if (_wedge_at(faces, wedge, f0, v) != _wedge_at(faces, wedge, f1, v)
                        or _wedge_at(faces, wedge, f0, w) != _wedge_at(faces, wedge, f1, w)):
                    # an attribute seam: constrained like a boundary, from both sides
                    for f in (f0, f1):
                        px, py, pz, d, ok, len2 = _edge_plane(pos, faces, f, v, w)
                        if ok:
                            _add_plane(q, 0, px, py, pz, d, boundary_weight * len2)
            elif cnt[w] > 2:
                nonmanifold[v] = True
        wv = weights[v]
        for k in range(10):
            Q[v, k] = wv * q[0, k]


@nb.njit(cache=True)
def _spatial_order(pos, faces, bits):
    """Vertex and face order along a Morton (Z-order) curve.

    Vertices are sorted by the Morton code of their cell in a 2^bits grid over
    the bounding box (a two-pass counting sort), faces by the new index of
    their first-ranked vertex. Returns (vertex order, inverse, face order).
    """
    n = pos.shape[0]
    m = faces.shape[0]
    lo = np.empty(3)
    span = 0.0
    for k in range(3):
        lo[k] = pos[:, k].min() if n else 0.0
        ext = (pos[:, k].max() - lo[k]) if n else 0.0
        span = max(span, ext)
    scale = ((1 << bits) - 1) / span if span > 0.0 else 0.0
    code = np.zeros(n, dtype=np.int64)
    for v in range(n):
        c = 0
        for k in range(3):
            q = np.int64((pos[v, k] - lo[k]) * scale)
            for b in range(bits):
                c |= ((q >> b) & 1) << (3 * b + k)
        code[v] = c
    # LSD radix sort of the 3·bits-bit codes in two passes.
    half = (3 * bits + 1) // 2
    order = np.arange(n)
    tmp = np.empty(n, dtype=np.int64)
    for shift in (0, half):
        nb_ = 1 << half
        cnt = np.zeros(nb_ + 1, dtype=np.int64)
        for i in range(n):
            cnt[((code[order[i]] >> shift) & (nb_ - 1)) + 1] += 1
        for i in range(nb_):
            cnt[i + 1] += cnt[i]
        for i in range(n):
            d = (code[order[i]] >> shift) & (nb_ - 1)
            tmp[cnt[d]] = order[i]
            cnt[d] += 1
        order, tmp = tmp, order
    inv = np.empty(n, dtype=np.int64)
    for i in range(n):
        inv[order[i]] = i
    # faces by their smallest new vertex index (counting sort)
    cnt = np.zeros(n + 1, dtype=np.int64)
    key = np.empty(m, dtype=np.int64)
    for f in range(m):
        a = min(inv[faces[f, 0]], min(inv[faces[f, 1]], inv[faces[f, 2]]))
        key[f] = a
        cnt[a + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    forder = np.empty(m, dtype=np.int64)
    for f in range(m):
        forder[cnt[key[f]]] = f
        cnt[key[f]] += 1
    return order, inv, forder


@nb.njit(cache=True)
def _gather(pos0, faces, order, inv, forder, centre, diag):
    """The working copies in curve order: per-vertex rows (position normalised
    to a unit diagonal in columns 0–2; see :func:`collapse`) and int32 faces."""
    n = order.shape[0]
    m = forder.shape[0]
    rows = np.empty((n, 16))
    for i in range(n):
        v = order[i]
        for k in range(3):
            rows[i, k] = (pos0[v, k] - centre[k]) / diag
    out = np.empty((m, 3), dtype=np.int32)
    for f in range(m):
        g = forder[f]
        for c in range(3):
            out[f, c] = inv[faces[g, c]]
    return rows, out


# The priority queue is an indexed 8-ary min-heap with one node per vertex,
# keyed by the vertex's cheapest collapse (its "best edge"). Rows of H are
# (key bits, vertex): keys are non-negative floats, whose IEEE bit patterns
# order like the values, so comparisons are on int64 and a node is one 16-byte
# row; node i lives in row i + _H0 so the eight children of a node fill one
# 128-byte row block (a pair of cache lines). hpos[v] is v's node or -1.
# 8-ary against 4-ary (fewer levels, so fewer dependent misses in a sift),
# same process, Loop-subdivided igea (1.07M faces) to 10 %: −7 % on one thread,
# −4 % on two; igea (269K) and the midpoint-subdivided 1M mesh unchanged or
# faster.
_ARITY = 8
_H0 = _ARITY - 1


@nb.njit(cache=True, inline="always")
def _sift_down(H, hpos, i, size):
    k0 = H[i + _H0, 0]
    k1 = H[i + _H0, 1]
    while True:
        c = _ARITY * i + 1
        if c >= size:
            break
        best = c
        bk = H[c + _H0, 0]
        end = c + _ARITY if c + _ARITY <= size else size
        for j in range(c + 1, end):
            kj = H[j + _H0, 0]
            if kj < bk:
                bk = kj
                best = j
        if bk < k0:
            H[i + _H0, 0] = bk
            H[i + _H0, 1] = H[best + _H0, 1]
            hpos[H[i + _H0, 1]] = i
            i = best
        else:
            break
    H[i + _H0, 0] = k0
    H[i + _H0, 1] = k1
    hpos[k1] = i


@nb.njit(cache=True, inline="always")
def _sift_up(H, hpos, i):
    k0 = H[i + _H0, 0]
    k1 = H[i + _H0, 1]
    while i > 0:
        p = (i - 1) // _ARITY
        if H[p + _H0, 0] > k0:
            H[i + _H0, 0] = H[p + _H0, 0]
            H[i + _H0, 1] = H[p + _H0, 1]
            hpos[H[i + _H0, 1]] = i
            i = p
        else:
            break
    H[i + _H0, 0] = k0
    H[i + _H0, 1] = k1
    hpos[k1] = i


@nb.njit(cache=True)
def _hset(H, hpos, size, v, kb):
    """Insert v with key bits kb or change its key; returns the new size."""
    i = hpos[v]
    if i < 0:
        H[size + _H0, 0] = kb
        H[size + _H0, 1] = v
        _sift_up(H, hpos, size)
        return size + 1
    old = H[i + _H0, 0]
    H[i + _H0, 0] = kb
    if kb < old:
        _sift_up(H, hpos, i)
    else:
        _sift_down(H, hpos, i, size)
    return size


@nb.njit(cache=True)
def _hremove(H, hpos, size, v):
    i = hpos[v]
    if i < 0:
        return size
    hpos[v] = -1
    size -= 1
    if i == size:
        return size
    old = H[i + _H0, 0]
    H[i + _H0, 0] = H[size + _H0, 0]
    H[i + _H0, 1] = H[size + _H0, 1]
    hpos[H[i + _H0, 1]] = i
    if H[i + _H0, 0] < old:
        _sift_up(H, hpos, i)
    else:
        _sift_down(H, hpos, i, size)
    return size


@nb.njit(cache=True)
def _neighbours(v, faces, face_alive, vstart, vcount, ref_face, mark, tick, out):
    """Distinct neighbours of v over its live faces into ``out``; returns (count, out)."""
    nn = 0
    for r in range(vstart[v], vstart[v] + vcount[v]):
        f = ref_face[r]
        if not face_alive[f]:
            continue
        for c in range(3):
            w = faces[f, c]
            if w != v and mark[w] != tick:
                mark[w] = tick
                if nn == out.shape[0]:
                    grown = np.empty(2 * nn, dtype=np.int64)
                    grown[:nn] = out
                    out = grown
                out[nn] = w
                nn += 1
    return nn, out


@nb.njit(cache=True)
def _best_two(v, pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, blocked,
              mark, tick, nbr, cq, cs, tmpq, tmpp):  # fmt: skip
    """The two cheapest collapsible edges of v: (key, partner, second key, second
    partner, nbr buffer); partners are -1 where there is no such edge."""
    nn, nbr = _neighbours(v, faces, face_alive, vstart, vcount, ref_face, mark, tick, nbr)
    best = np.inf
    partner = -1
    best2 = np.inf
    partner2 = -1
    for t in range(nn):
        w = nbr[t]
        if blocked[w]:
            continue
        k = _edge_key(Q, pos, sal, seam, v, w, cq, cs, tmpq, tmpp)
        if k < best:
            best2 = best
            partner2 = partner
            best = k
            partner = w
        elif k < best2:
            best2 = k
            partner2 = w
    return best, partner, best2, partner2, nbr


@nb.njit(cache=True, inline="always")
def _differs(faces, wedge, f0, f1, a, b):
    """Whether faces f0 and f1 (both holding a and b) hold different wedges at a or b."""
    for v in (a, b):
        x0 = -1
        x1 = -1
        for c in range(3):
            if faces[f0, c] == v:
                x0 = wedge[f0, c]
            if faces[f1, c] == v:
                x1 = wedge[f1, c]
        if x0 != x1:
            return True
    return False


@nb.njit(cache=True)
def _is_seam(v, faces, face_alive, wedge, vstart, vcount, ref_face, ref_corner):
    """Whether v's live corners reference more than one wedge (attribute copy)."""
    first = -1
    for r in range(vstart[v], vstart[v] + vcount[v]):
        f = ref_face[r]
        if not face_alive[f]:
            continue
        x = wedge[f, ref_corner[r]]
        if first < 0:
            first = x
        elif x != first:
            return True
    return False


@nb.njit(cache=True)
def _seam_degree(v, faces, face_alive, wedge, vstart, vcount, ref_face, ref_corner, mark,
                 tick, wv_seen, ww_seen):  # fmt: skip
    """Number of seam edges at v (edges whose two faces hold different wedges at
    either end); returns (count, tick)."""
    tick += 1
    deg = 0
    for r in range(vstart[v], vstart[v] + vcount[v]):
        f = ref_face[r]
        if not face_alive[f]:
            continue
        c = ref_corner[r]
        wv = wedge[f, c]
        for d in (1, 2):
            cw = (c + d) % 3
            w = faces[f, cw]
            ww = wedge[f, cw]
            if mark[w] != tick:
                mark[w] = tick
                wv_seen[w] = wv
                ww_seen[w] = ww
            elif wv_seen[w] >= 0 and (wv_seen[w] != wv or ww_seen[w] != ww):
                deg += 1
                wv_seen[w] = -1  # counted
    return deg, tick


@nb.njit(cache=True)
def _check(a, b, pos, Q, seam, wedge, faces, face_alive, vstart, vcount, ref_face,
           ref_corner, blocked, boundary, mark, tick, flip_cos, tmpq, newp, wv_seen,
           ww_seen):  # fmt: skip
    """Whether collapsing edge (a, b) is allowed; fills tmpq (summed quadric) and
    newp (placement). Returns (ok, faces of a, faces of b, tick)."""
    tick += 1
    fa = 0
    for r in range(vstart[a], vstart[a] + vcount[a]):
        f = ref_face[r]
        if not face_alive[f]:
            continue
        fa += 1
        for c in range(3):
            w = faces[f, c]
            if w != a:
                mark[w] = tick
    common = 0
    shared = 0
    fb = 0
    f0 = -1
    f1 = -1
    opp_locked = False
    tick += 1
    for r in range(vstart[b], vstart[b] + vcount[b]):
        f = ref_face[r]
        if not face_alive[f]:
            continue
        fb += 1
        if faces[f, 0] == a or faces[f, 1] == a or faces[f, 2] == a:
            if shared == 0:
                f0 = f
            else:
                f1 = f
            shared += 1
            for c in range(3):
                w = faces[f, c]
                if w != a and w != b and blocked[w]:
                    opp_locked = True
        for c in range(3):
            w = faces[f, c]
            if w != b and w != a and mark[w] == tick - 1:
                mark[w] = tick
                common += 1
    # Link condition (the vertices both endpoints share are exactly the edge's
    # opposite vertices), no pinching, no doubled faces, no vanishing component;
    # faces touching a locked vertex are never removed.
    if opp_locked or shared == 0 or shared > 2 or common != shared:
        return False, fa, fb, tick
    if shared == 2 and boundary[a] and boundary[b]:
        return False, fa, fb, tick
    if shared == 2 and fa == 3 and fb == 3:
        return False, fa, fb, tick
    if fa + fb - 2 * shared <= 0:
        return False, fa, fb, tick
    for k in range(10):
        tmpq[k] = Q[a, k] + Q[b, k]
    if seam.shape[0] > 0 and seam[a] and seam[b]:
        # Both on attribute seams: only a collapse along a seam edge, onto an
        # endpoint, and never one between two seam corners (where seams meet or end).
        if shared != 2 or not _differs(faces, wedge, f0, f1, a, b):
            return False, fa, fb, tick
        deg_a, tick = _seam_degree(a, faces, face_alive, wedge, vstart, vcount, ref_face,
                                   ref_corner, mark, tick, wv_seen, ww_seen)  # fmt: skip
        deg_b, tick = _seam_degree(b, faces, face_alive, wedge, vstart, vcount, ref_face,
                                   ref_corner, mark, tick, wv_seen, ww_seen)  # fmt: skip
        if deg_a != 2 and deg_b != 2:
            return False, fa, fb, tick
        if deg_a != 2:
            _at_vertex(tmpq, pos, a, newp)
        elif deg_b != 2:
            _at_vertex(tmpq, pos, b, newp)
        else:
            _place(tmpq, pos, seam, a, b, newp)
    else:
        _place(tmpq, pos, seam, a, b, newp)
    # No face may flip or degenerate.
    for side in range(2):
        v = a if side == 0 else b
        o = b if side == 0 else a
        for r in range(vstart[v], vstart[v] + vcount[v]):
            f = ref_face[r]
            if not face_alive[f]:
                continue
            c = ref_corner[r]
            i1 = faces[f, (c + 1) % 3]
            i2 = faces[f, (c + 2) % 3]
            if i1 == o or i2 == o:
                continue
            ux = pos[i1, 0] - pos[v, 0]
            uy = pos[i1, 1] - pos[v, 1]
            uz = pos[i1, 2] - pos[v, 2]
            vx = pos[i2, 0] - pos[v, 0]
            vy = pos[i2, 1] - pos[v, 1]
            vz = pos[i2, 2] - pos[v, 2]
            ox = uy * vz - uz * vy
            oy = uz * vx - ux * vz
            oz = ux * vy - uy * vx
            ux = pos[i1, 0] - newp[0]
            uy = pos[i1, 1] - newp[1]
            uz = pos[i1, 2] - newp[2]
            vx = pos[i2, 0] - newp[0]
            vy = pos[i2, 1] - newp[1]
            vz = pos[i2, 2] - newp[2]
            nx = uy * vz - uz * vy
            ny = uz * vx - ux * vz
            nz = ux * vy - uy * vx
            dot = ox * nx + oy * ny + oz * nz
            lo = ox * ox + oy * oy + oz * oz
            ln = nx * nx + ny * ny + nz * nz
            if dot <= 0.0 or dot * dot <= flip_cos * flip_cos * lo * ln:
                return False, fa, fb, tick
    return True, fa, fb, tick


@nb.njit(cache=True, nogil=True)
def _rebuild_heap(pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, alive, blocked,
                  bestkey, partner, key2, partner2, H, hpos, cq, cs, vlo, vhi):  # fmt: skip
    """The best edge of every live vertex in [vlo, vhi), heapified into H.
    Returns the heap size. Edges to vertices outside the range must be blocked
    (a partition's interface; see :func:`collapse`)."""
    n = pos.shape[0]
    mark = np.full(n, -1, dtype=np.int64)
    nbr = np.empty(64, dtype=np.int64)
    tmpq = np.empty(10)
    tmpp = np.empty(3)
    for v in range(vlo, vhi):
        hpos[v] = -1
        partner[v] = -1
        bestkey[v] = np.inf
        partner2[v] = -1
        key2[v] = np.inf
    # Each edge is scored once (from its lower endpoint) for both endpoints.
    for v in range(vlo, vhi):
        if not alive[v] or blocked[v]:
            continue
        nn, nbr = _neighbours(v, faces, face_alive, vstart, vcount, ref_face, mark, v, nbr)
        for t in range(nn):
            w = nbr[t]
            if w < v or blocked[w]:
                continue
            k = _edge_key(Q, pos, sal, seam, v, w, cq, cs, tmpq, tmpp)
            for x, y in ((v, w), (w, v)):
                if k < bestkey[x]:
                    key2[x] = bestkey[x]
                    partner2[x] = partner[x]
                    bestkey[x] = k
                    partner[x] = y
                elif k < key2[x]:
                    key2[x] = k
                    partner2[x] = y
    return _heap_from_bests(alive, blocked, bestkey, partner, H, hpos, vlo, vhi)


# --------------------------------------------------------------------------
# The collapse loop.
# --------------------------------------------------------------------------


@nb.njit(cache=True, nogil=True)
def _run(pos, Q, sal, seam, wedge, faces, face_alive, vstart, vcount, ref_face, ref_corner,
         alive, blocked, boundary, parent, bestkey, partner, key2, partner2, H, hpos, state,
         target, cq, cs, flip_cos, has_seams, max_key, mark, wv_seen, ww_seen, sweep, vlo,
         vhi):  # fmt: skip
    """Collapse until ``state[1]`` (live faces) ≤ target, or until the cheapest
    key exceeds ``max_key``.

    With ``sweep``, the heap is neither read nor kept: the vertices of
    [vlo, vhi) are visited once in index (curve) order and each one whose best
    edge has a key ≤ ``max_key`` collapses it if it may; bests stay exact, so
    a heap can be rebuilt from them afterwards (:func:`_heap_from_bests`).

    ``state`` holds [heap size, live faces, refs used, collapses, tick of
    ``mark``, end of this call's refs region]; ``mark``, ``wv_seen`` and
    ``ww_seen`` are the caller's scratch (n entries; the seen arrays only with
    seams), kept between calls. Returns a code.

    Runs without the GIL: several calls may run at once on disjoint vertex
    ranges whose interface is blocked, each with its own heap, state, scratch
    and refs region (see :func:`collapse`)."""
    size = state[0]
    nfaces = state[1]
    ref_used = state[2]
    ncollapse = state[3]
    tick = state[4]
    cap_refs = state[5]
    kbuf = np.empty(1)
    kbits = kbuf.view(np.int64)
    nbr = np.empty(256, dtype=np.int64)
    nbr2 = np.empty(64, dtype=np.int64)
    cand = np.empty(64, dtype=np.int64)
    ckey = np.empty(64)
    tmpq = np.empty(10)
    tmpq2 = np.empty(10)
    newp = np.empty(3)
    tmpp = np.empty(3)
    map_from = np.empty(2, dtype=np.int64)
    map_to = np.empty(2, dtype=np.int64)
    code = _DONE
    cursor = vlo
    # A sweep skips vertices next to one of its collapses (fast-simplification's
    # "dirty" triangles): a survivor would otherwise collapse again as the sweep
    # reaches it and grow into a high-valence vertex.
    dirty = np.zeros(vhi - vlo if sweep else 0, dtype=np.bool_)
    while nfaces > target:
        if sweep:
            a = -1
            while cursor < vhi:
                c0 = cursor
                cursor += 1
                if (alive[c0] and not blocked[c0] and partner[c0] >= 0
                        and bestkey[c0] <= max_key and not dirty[c0 - vlo]):  # fmt: skip
                    a = c0
                    break
            if a < 0:
                code = _KEY_LIMIT
                break
        else:
            if size == 0:
                code = _HEAP_EMPTY
                break
            kbits[0] = H[_H0, 0]
            if kbuf[0] > max_key:
                code = _KEY_LIMIT
                break
            a = H[_H0, 1]
        b = np.int64(partner[a])
        ok, fa, fb, tick = _check(a, b, pos, Q, seam, wedge, faces, face_alive, vstart, vcount,
                                  ref_face, ref_corner, blocked, boundary, mark, tick,
                                  flip_cos, tmpq, newp, wv_seen, ww_seen)  # fmt: skip
        if not ok:
            # a's cheapest edge is not allowed now: re-key a with its cheapest
            # allowed edge, or take it off the heap until its neighbourhood changes.
            tick += 1
            nn, nbr2 = _neighbours(a, faces, face_alive, vstart, vcount, ref_face, mark,
                                   tick, nbr2)  # fmt: skip
            if cand.shape[0] < nn:
                cand = np.empty(2 * nn, dtype=np.int64)
                ckey = np.empty(2 * nn)
            nc = 0
            for t in range(nn):
                w = nbr2[t]
                if w == b or blocked[w]:
                    continue
                cand[nc] = w
                ckey[nc] = _edge_key(Q, pos, sal, seam, a, w, cq, cs, tmpq2, tmpp)
                nc += 1
            order = np.argsort(ckey[:nc])
            found = -1
            for t in range(nc):
                w = cand[order[t]]
                okw, _fa, _fb, tick = _check(a, w, pos, Q, seam, wedge, faces, face_alive,
                                             vstart, vcount, ref_face, ref_corner, blocked,
                                             boundary, mark, tick, flip_cos, tmpq2, tmpp,
                                             wv_seen, ww_seen)  # fmt: skip
                if okw:
                    found = order[t]
                    break
            if found < 0:
                if not sweep:
                    size = _hremove(H, hpos, size, a)
                partner[a] = -1
            else:
                partner[a] = cand[found]
                bestkey[a] = ckey[found]
                partner2[a] = -1
                kbuf[0] = ckey[found]
                if not sweep:
                    size = _hset(H, hpos, size, a, kbits[0])
            continue
        # ---- apply: the endpoint nearer the new position survives ------------
        if ref_used + fa + fb > cap_refs:
            code = _REFS_FULL
            break
        da = 0.0
        db = 0.0
        for k in range(3):
            da += (newp[k] - pos[a, k]) ** 2
            db += (newp[k] - pos[b, k]) ** 2
        if db < da:
            u = b
            v = a
        else:
            u = a
            v = b
        # saliency of the new vertex: interpolated by distance along the edge
        la = np.sqrt(da)
        lb = np.sqrt(db)
        if la + lb > 0.0:
            sal[u] = (lb * sal[a] + la * sal[b]) / (la + lb)
        start_new = ref_used
        nmap = 0
        for side in range(2):
            w0 = u if side == 0 else v
            for r in range(vstart[w0], vstart[w0] + vcount[w0]):
                f = ref_face[r]
                if not face_alive[f]:
                    continue
                c = ref_corner[r]
                i1 = faces[f, (c + 1) % 3]
                i2 = faces[f, (c + 2) % 3]
                if i1 == v or i2 == v or i1 == u or i2 == u:
                    face_alive[f] = False  # a face of the collapsed edge
                    nfaces -= 1
                    if has_seams and nmap < 2:
                        # v's wedge on this side of the edge becomes u's wedge on it
                        cv = (c + 1) % 3 if i1 == v else (c + 2) % 3
                        map_from[nmap] = wedge[f, cv]
                        map_to[nmap] = wedge[f, c]
                        nmap += 1
                    continue
                if has_seams and side == 1 and nmap > 0:
                    x = wedge[f, c]
                    wedge[f, c] = map_to[0]
                    for t in range(nmap):
                        if map_from[t] == x:
                            wedge[f, c] = map_to[t]
                faces[f, c] = u
                ref_face[ref_used] = f
                ref_corner[ref_used] = c
                ref_used += 1
        vstart[u] = start_new
        vcount[u] = ref_used - start_new
        for k in range(3):
            pos[u, k] = newp[k]
        for k in range(10):
            Q[u, k] = tmpq[k]
        boundary[u] = boundary[a] or boundary[b]
        alive[v] = False
        vcount[v] = 0
        parent[v] = u
        ncollapse += 1
        if not sweep:
            size = _hremove(H, hpos, size, v)
        partner[v] = -1
        partner2[v] = -1
        # ---- new keys: u's edges, and neighbours whose best edge changed ----
        tick += 1
        nn, nbr = _neighbours(u, faces, face_alive, vstart, vcount, ref_face, mark, tick, nbr)
        if sweep:
            dirty[u - vlo] = True
            for t in range(nn):
                if vlo <= nbr[t] < vhi:
                    dirty[nbr[t] - vlo] = True
        if seam.shape[0] > 0:
            seam[u] = _is_seam(u, faces, face_alive, wedge, vstart, vcount, ref_face, ref_corner)
            for t in range(nn):
                w = nbr[t]
                if blocked[w]:
                    continue  # never read (no edge of it is scored); another run's vertex
                seam[w] = _is_seam(w, faces, face_alive, wedge, vstart, vcount, ref_face,
                                   ref_corner)  # fmt: skip
        # Each vertex keeps its two cheapest edges (the second exact or unknown,
        # partner2 = -1): a neighbour whose best edge went with the collapse needs
        # a full re-score only when its second best is unknown or went too.
        best = np.inf
        bp = -1
        best2 = np.inf
        bp2 = -1
        for t in range(nn):
            w = nbr[t]
            if blocked[w] or blocked[u]:
                continue
            k = _edge_key(Q, pos, sal, seam, u, w, cq, cs, tmpq2, tmpp)
            if k < best:
                best2 = best
                bp2 = bp
                best = k
                bp = w
            elif k < best2:
                best2 = k
                bp2 = w
            pw = partner[w]
            q2 = partner2[w]
            if pw == a or pw == b or pw < 0:
                if pw >= 0 and q2 >= 0 and q2 != a and q2 != b:
                    if k < key2[w]:
                        partner[w] = u  # the second best stays exact
                        bestkey[w] = k
                    else:
                        partner[w] = q2
                        bestkey[w] = key2[w]
                        partner2[w] = -1
                    kbuf[0] = bestkey[w]
                    if not sweep:
                        size = _hset(H, hpos, size, w, kbits[0])
                    continue
                tick += 1
                kw, pw2, kw2, qw2, nbr2 = _best_two(w, pos, Q, sal, seam, faces, face_alive,
                                                    vstart, vcount, ref_face, blocked, mark,
                                                    tick, nbr2, cq, cs, tmpq2, tmpp)  # fmt: skip
                if pw2 < 0:
                    if not sweep:
                        size = _hremove(H, hpos, size, w)
                    partner[w] = -1
                    partner2[w] = -1
                else:
                    partner[w] = pw2
                    bestkey[w] = kw
                    partner2[w] = qw2
                    key2[w] = kw2
                    kbuf[0] = kw
                    if not sweep:
                        size = _hset(H, hpos, size, w, kbits[0])
            elif k < bestkey[w]:
                partner2[w] = pw  # the old best is now exactly the second
                key2[w] = bestkey[w]
                partner[w] = u
                bestkey[w] = k
                kbuf[0] = k
                if not sweep:
                    size = _hset(H, hpos, size, w, kbits[0])
            elif q2 == a or q2 == b:
                partner2[w] = -1
            elif q2 >= 0 and k < key2[w]:
                partner2[w] = u
                key2[w] = k
        if bp < 0:
            if not sweep:
                size = _hremove(H, hpos, size, u)
            partner[u] = -1
            partner2[u] = -1
        else:
            partner[u] = bp
            bestkey[u] = best
            partner2[u] = bp2
            key2[u] = best2
            kbuf[0] = best
            if not sweep:
                size = _hset(H, hpos, size, u, kbits[0])
    state[0] = size
    state[1] = nfaces
    state[2] = ref_used
    state[3] = ncollapse
    state[4] = tick
    return code


# --------------------------------------------------------------------------
# Python driver.
# --------------------------------------------------------------------------


@dataclass
class EngineResult:
    """One snapshot of the engine: compacted mesh and its map to input vertices."""

    vertices: np.ndarray
    faces: np.ndarray
    saliency: np.ndarray
    source: np.ndarray
    #: Each output corner's wedge, when wedges were given.
    wedges: np.ndarray | None = None
    #: With wedges: whether every seam was kept down to this level.
    seams_kept: bool | None = None


def collapse(
    vertices: np.ndarray,
    faces: np.ndarray,
    targets: list[int],
    *,
    weights: np.ndarray | None = None,
    saliency: np.ndarray | None = None,
    locked: np.ndarray | None = None,
    alpha: float = 0.0,
    mu: float = 0.0,
    boundary_weight: float = 1000.0,
    flip_cos: float = FLIP_COS,
    wedges: np.ndarray | None = None,
    threads: int | None = None,
    progress: Progress = null_progress,
) -> list[EngineResult]:
    """Run the QEM edge-collapse engine down to each face-count target in turn.

    Parameters
    ----------
    vertices : (n, 3) float array
    faces : (m, 3) int array
    targets : list of int
        Face-count targets, reached in decreasing order; one snapshot each. The
        collapse sequence is one continuous run, so each level continues from
        the previous one with its accumulated quadrics (a cascaded LOD chain).
    weights : (n,) float array, optional
        Factor on each vertex's quadric (default 1).
    saliency : (n,) float array in [0, 1], optional
        Carried to the output (interpolated by distance along each collapsed
        edge) and used in the blended key when ``alpha > 0``.
    locked : (n,) bool array, optional
        Vertices that never move; faces touching them are never removed.
    alpha, mu : float
        Blended key ``(1 − α)·q/Ā + α·μ·max(s_a, s_b)`` (Bulbul et al. 2010,
        Eq. 7), with q the area-weighted quadric error on the mesh scaled to a
        unit bounding-box diagonal and Ā the mean face area there, so q/Ā is a
        sum of squared distances in diagonal units.
    boundary_weight : float
        Weight of the boundary constraint planes, times the edge length².
    flip_cos : float
        Minimum cosine between a face's normal before and after a collapse.
    threads : int, optional
        Threads for the partitioned pass (default: ``SALIENCE_THREADS``,
        else the CPU cores available); 1 runs everything on one heap.
    wedges : (m, 3) int array, optional
        Attribute copy (wedge) of each face corner: equal ids where the input
        shares one set of UV / normal / colour across faces, different ids on
        either side of a seam. Seams are then kept: a vertex on a seam never
        moves, a vertex off it may merge onto it, and seam vertices merge only
        along a seam edge onto an endpoint, never between two seam corners;
        seam edges get constraint planes like boundaries. Output corners keep
        their wedges (``EngineResult.wedges``). Where seams alone would stop the
        run short of a target, they are released and the target is met
        (``EngineResult.seams_kept`` says so).
    progress : callable

    Returns
    -------
    list of EngineResult
        One per target, in the order of ``targets`` sorted decreasingly.

    References
    ----------
    .. [1] M. Garland and P. S. Heckbert, "Surface simplification using quadric
       error metrics", SIGGRAPH 1997, Sec. 4 (quadrics, optimal placement) and
       Sec. 6.1 (boundary constraint planes).

    Notes
    -----
    Attribute seams (``wedges``): a welded vertex whose input copies carry
    different UVs, normals or colours is a seam vertex. Collapses keep seams in
    the manner of Hoppe's wedges (Hoppe 1996, "Progressive meshes", Sec. 3) and
    meshoptimizer's seam rules: the placement is forced onto the seam endpoint
    (a half-edge collapse) so a seam never drifts into a chart; two seam vertices
    merge only along a seam edge, and not when both are seam corners (a seam
    vertex with other than two seam edges: where seams meet, end, or reach a
    boundary); every corner carries its wedge, remapped through the collapsed
    edge's two faces, so each output corner reads its own side's attributes.
    The heap key of a seam-to-seam edge assumes the better endpoint; the check
    may force the other (a corner) and collapses with that placement.

    Partitioned pass (``threads`` > 1, when a level removes at least 50,000
    faces): the vertices, already in Morton order, are cut into ``threads``
    index ranges, and every vertex of a face spanning two ranges (the interface
    band) is locked. Each range then has its own heap and refs region and runs
    without the GIL on its own thread; no run reads what another writes. The
    runs advance in rounds, each up to a key limit of 1.5× the cheapest key of
    all ranges, so they take the collapses one global heap would take, in
    another interleaving, and they stop a reserve short of the target: the
    faces touching the band times the level's reduction, what the band would
    lose at the target's density. The band is then unlocked and one global heap
    finishes the level; the next level partitions again from the current best
    edges (only the band's ring is re-scored). ``benchmarks/simplify.py`` on
    the 2-core machine, Lee weights, 1.07M faces → 10 %: one thread 2.63 s, two
    1.70 s on midpoint-subdivided igea (64 rounds, 95 % of the rounds' time on
    both cores; Hausdorff mean and salient-region error equal to the
    one-thread run's within 1 %); 4.60 s → 2.54 s on Loop-subdivided igea.

    Sweep phase (a level that starts with at least 500,000 faces and removes at
    least 50,000, on the partitioned pass's ranges or on one thread): before
    the heap, passes over the vertices in curve order collapse each vertex's
    best edge whose key is at most the 30th percentile of the current best keys
    (estimated from every 8th vertex), under all the validity tests above,
    keeping the bests exact but no heap. A pass skips the vertices next to one
    of its own collapses (as fast-simplification skips "dirty" triangles):
    otherwise a survivor collapses again when the sweep reaches it and grows
    into a high-valence vertex. Each pass raises the key limit to the new
    percentile; when a tenth of the level's collapses is left (or a pass
    removes under 1 % of what is left to sweep) the heaps are rebuilt from the
    bests and finish the level in exact key order. A level where free
    collapses abound (its 30th percentile key is 0, as on the flat patches of
    a midpoint subdivision) takes no sweeps: the heap takes free collapses one
    next to the other (in effect a stack, the neighbourhood still in cache),
    where a sweep meets them apart. Why sweep at all: on a smooth mesh the heap
    pops collapses all over the surface, so nearly every collapse starts with
    cold memory; a sweep walks the surface. This is fast-simplification's own
    schedule (threshold passes over the mesh) for the cheap early collapses,
    whose order matters least; the costly last ones stay greedy. Measured on
    the 2-core machine (shared and noisy: runs drift by ±20 % over minutes, so
    variants were interleaved), saliency-weighted, 2 threads, → 10 %:

    - Loop-subdivided igea, 1.07M faces, median of 3: greedy 5.03 s, sweeps
      3.76 s (−25 %), fast-simplification 2.10 s; Hausdorff mean +4.7 %,
      salient-region error −0.3 %. Percentiles 0.5 / 0.7, or a greedy
      twentieth, were no faster (3.59–3.80 s) and had up to +12 % error.
    - Midpoint-subdivided igea, before free-collapse levels were left to the
      heap (heap rounds of free collapses first, then sweeps): 1.07M faces,
      5 alternations, 2.86–3.44 s against 3.14–3.82 s greedy (−9 %); 4.3M
      faces 1.2× slower in three single runs, although no sweep pass ran there
      (the free collapses reached the last tenth first). Both now take no
      sweeps, so default and greedy are one code path there, and the
      benchmark's single 4.3M runs still differ by 1.23× (18.9 s against
      15.3 s): at that size the order of the runs in one process (fresh
      memory after fast-simplification's run) weighs more than the schedule,
      and the 1.2× was most likely that too.
    - Below 500K faces (horse, nefertiti, igea 269K) the sweeps changed the
      time by −18 % to +9 %, within the noise, and raised the Hausdorff mean
      of saliency-weighted LODs at 5 % and 1 % by 2–6 % (e.g. igea 1 %: 1.11 →
      1.15 of ``qem``'s; blended and preserve ±2 %). So levels that start below
      500K faces are all greedy.

    Tests check the sweeps against the exact order on three bumped spheres
    and that the sweeps alone keep the salient bump (57 of its vertices at 500
    faces, against 17 with no key limit, i.e. curve order alone, and 9 for
    ``qem``).

    Face quadrics are weighted by face area (Garland and Heckbert 1997 leave the
    weighting open; area weighting makes the error independent of tessellation
    density).

    The queue deviates from the usual "heap of all edges with lazy deletion":
    each vertex has one entry, its cheapest collapsible edge, in an indexed
    8-ary heap that is updated in place. After a collapse only the new vertex and
    those neighbours whose best edge touched the collapsed pair are re-scored
    (a neighbour whose best edge lies elsewhere only compares it with its new
    edge). Measured on igea (269K faces → 10 %), stale pops of the lazy heap
    (≈ 9 per collapse, each a full sift through ~1.2M entries) were most of the
    run time; the per-vertex heap pops the global cheapest edge all the same.
    Each vertex also keeps its second-cheapest edge, exact or marked unknown
    (its key can only be trusted while neither its own edges nor that partner's
    quadric changed, and the update rules keep it exact or drop it): a neighbour
    whose best edge went with the collapse takes the better of its second best
    and the new edge instead of re-scoring all its edges. Per collapse on igea
    (269K faces → 10 %): 7.1 edges re-scored around the new vertex plus 2.3 full
    re-scores of a neighbour (~6.5 edges each) before; most of the full re-scores
    now go. Measured in one process on the quiet machine, saliency-weighted at
    1.07M faces → 10 %: 3.78 s → 3.41 s of CPU (fast-simplification 1.44 s).
    When a vertex's best edge fails a validity test, the vertex is re-keyed with
    its cheapest edge that passes, or leaves the heap until a collapse next to
    it; if the heap runs dry before the target, it is rebuilt from all live
    vertices, once per run of progress, so targets are met unless no valid
    collapse exists at all.

    Memory layout (measured on igea subdivided to 1.07M faces → 10 %, shared
    2-core machine; each change against the previous in one process): the
    initial heap scores each edge once for both endpoints (heap build 0.49 →
    0.31 s); position, quadric, both best keys and both partners (int32) of a
    vertex share one 128-byte row (−5 to −10 %; saliency, read only by the
    blended key, lives apart); faces and refs are int32 (−7 %); vertices
    and faces are worked on in Morton order and mapped back (−8 %). Together the
    engine went from ~3.8 s to ~3.1 s of CPU there (fast-simplification: ~1.5 s).
    The per-collapse cost is memory latency: ~3 µs on a cache-sized mesh,
    ~11 µs at 330K faces, with the same number of heap pops per collapse. Two
    ideas were measured and dropped: lazy re-keying of neighbours whose best edge
    vanished (re-scored at their next pop instead of at once) was ~5 % slower —
    the eager re-score reads a neighbourhood that the collapse just brought into
    cache — and a two-tier queue (small heap below a threshold plus an unordered
    pool) did not help, as heap sifts are not the bottleneck. Two more, measured
    and dropped (quiet machine, 1.07M and 269K faces): a lazy increase-key
    (leave a raised key's node in place as a lower bound, re-sift it when it
    surfaces: 2.7 stale pops per collapse) was ~3 % slower; taking collapses in
    batches of heap entries within a factor 1.25 of the cheapest key, sorted by
    memory address for locality, gained ≤ 5 % at 269K with equal error, and
    only wider windows (unbounded factor) gained more (−27 to −36 %) at up to
    +15 % error at 1 % of the faces. The one-pass quadric build below saves
    77 MB of temporaries at 1M faces but no time.
    """
    workers = max(1, int(threads if threads is not None else job_threads()))
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        return _collapse(
            vertices, faces, targets, weights, saliency, locked, alpha, mu, boundary_weight,
            flip_cos, wedges, workers, pool, progress,
        )  # fmt: skip


def _collapse(vertices, faces, targets, weights, saliency, locked, alpha, mu, boundary_weight,
              flip_cos, wedges, workers, pool, progress) -> list[EngineResult]:  # fmt: skip
    """:func:`collapse` with its thread pool (None for one thread)."""
    pos0 = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    n = len(pos0)
    faces_in = np.ascontiguousarray(faces).reshape(-1, 3)
    if faces_in.dtype.kind not in "iu":
        faces_in = faces_in.astype(np.int64)
    m = len(faces_in)
    if m and (int(faces_in.min()) < 0 or int(faces_in.max()) >= n):
        raise ValueError("face indices out of range of the vertices")
    lo = pos0.min(axis=0) if n else np.zeros(3)
    hi = pos0.max(axis=0) if n else np.zeros(3)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    centre = 0.5 * (lo + hi)
    # Work on vertices and faces sorted along a space-filling curve, so that a
    # collapse's neighbourhood is close in memory (~8 % faster at 1M faces);
    # snapshots map back. int32 indices halve the traffic of faces and refs
    # (~7 %). Setup passes are fused: on the shared machine every extra pass
    # over a fresh 1M-face array cost tens of milliseconds.
    order, inv, forder = _spatial_order(pos0, faces_in, 10)
    rows, faces_w = _gather(pos0, faces_in, order, inv, forder, centre, diag)
    pos = rows[:, 0:3]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)[order]
    sal = np.zeros(n) if saliency is None else np.asarray(saliency, dtype=np.float64)[order]
    blocked = np.zeros(n, dtype=bool) if locked is None else np.asarray(locked, dtype=bool)[order]
    face_alive = np.ones(m, dtype=bool)
    alive = np.zeros(n, dtype=bool)
    alive[faces_w.ravel()] = True

    progress(0.0, "quadrics")
    # refs grow by appending each new vertex's fan: give them room.
    vstart, vcount, ref_face, ref_corner, used = _build_refs(faces_w, face_alive, n, 2 * 3 * m)
    if wedges is not None:
        wedge_w = np.asarray(wedges, dtype=np.int64).reshape(-1, 3)
        if wedge_w.shape != faces_in.shape:
            raise ValueError("wedges must have one id per face corner")
        wedge_w = np.ascontiguousarray(wedge_w[forder])
        seam = _seam_flags(faces_w, wedge_w, n)
    else:
        wedge_w = np.zeros((1, 3), dtype=np.int64)
        seam = np.zeros(n, dtype=bool)
    has_seams = bool(seam.any())
    if not has_seams:
        seam = np.zeros(0, dtype=bool)
    Q = rows[:, 3:13]
    boundary = np.zeros(n, dtype=bool)
    nonmanifold = np.zeros(n, dtype=bool)
    bounds = _ranges(n, workers)

    def quadrics(p):
        _face_quadrics(
            pos, faces_w, w, float(boundary_weight), vstart, vcount, ref_face, Q, wedge_w,
            has_seams, boundary, nonmanifold, bounds[p], bounds[p + 1],
        )  # fmt: skip

    if pool is None:
        quadrics(0)
    else:
        list(pool.map(quadrics, range(workers)))
    blocked |= nonmanifold
    parent = np.arange(n, dtype=np.int64)

    # Key = cq·q + cs·s (Eq. 7 rearranged, see workers.simplify.guided.simplify_blended).
    # Quadrics are area-weighted, so q ≈ mean face area × Σ squared distances;
    # dividing by the mean face area puts q back in squared distances (in units
    # of the diagonal², like Garland and Heckbert's unweighted quadrics) before
    # it is blended with saliency. With α = 0 the key is q itself.
    if alpha > 0.0:
        area = 0.5 * np.linalg.norm(
            np.cross(
                pos[faces_w[:, 1]] - pos[faces_w[:, 0]], pos[faces_w[:, 2]] - pos[faces_w[:, 0]]
            ),
            axis=1,
        )
        mean_area = float(area.mean()) if m else 1.0
        cq = (1.0 - float(alpha)) / (mean_area or 1.0)
        cs = float(alpha) * float(mu)
    else:
        cq, cs = 1.0, 0.0
    # Per-vertex data read together when an edge is scored (position, quadric,
    # saliency, best key, partner) share one 128-byte row, so scoring an edge
    # touches two cache lines per endpoint instead of one or two per array
    # (measured ~10 % faster on a 328K-face sphere). The kernels see strided views.
    pos, Q, key2, bestkey = rows[:, 0:3], rows[:, 3:13], rows[:, 13], rows[:, 14]
    partner, partner2 = rows.view(np.int32)[:, 30], rows.view(np.int32)[:, 31]
    sal = np.ascontiguousarray(sal)
    bestkey[:] = np.inf
    partner[:] = -1
    hpos = np.full(n, -1, dtype=np.int32)
    refs = _Refs(vstart, vcount, ref_face, ref_corner)
    kernel = _Kernel(
        pos, Q, sal, seam, wedge_w, faces_w, face_alive, refs, alive, blocked, boundary,
        parent, bestkey, partner, key2, partner2, hpos, cq, cs, float(flip_cos), has_seams,
    )  # fmt: skip
    # [heap size, live faces, refs used, collapses, mark tick, refs end]
    state = np.array([0, m, used, 0, n + 1, len(ref_face)], dtype=np.int64)
    H = np.empty((n + _H0 + 1, 2), dtype=np.int64)

    results: list[EngineResult] = []
    ordered = sorted((int(t) for t in targets), reverse=True)
    for i, target in enumerate(ordered):
        target = max(int(target), 0)
        def report(x, i=i):
            progress((i + x) / len(ordered), f"level {i + 1}/{len(ordered)}")

        split = pool is not None and kernel.partitioned(state, H, target, workers, pool,
                                                        report)  # fmt: skip
        if i == 0 and not split:
            progress(0.1, "edge heap")
            state[0] = kernel.rebuild_heap(H, 0, n)
        if not split:
            kernel.serial_sweeps(state, H, target, report)
        kernel.serial(state, H, target)
        snap = _snapshot(pos * diag + centre, faces_w, face_alive, sal)
        snap.source = order[snap.source]
        if wedges is not None:
            snap.wedges = wedge_w[face_alive].copy()
            snap.seams_kept = not kernel.seams_relaxed
        results.append(snap)
        progress((i + 1) / len(ordered), f"level {i + 1}/{len(ordered)}")
    return results


def _ranges(n: int, parts: int) -> np.ndarray:
    """Bounds of ``parts`` near-equal vertex index ranges."""
    return np.linspace(0, n, parts + 1).astype(np.int64)


@nb.njit(cache=True)
def _interface_band(faces, face_alive, bounds, n):
    """Vertices of live faces whose corners lie in different ranges of ``bounds``
    (the band); the vertices of live faces touching the band (the band and its
    ring); and the number of those faces."""
    band = np.zeros(n, dtype=np.bool_)
    last = bounds.shape[0] - 2
    for f in range(faces.shape[0]):
        if not face_alive[f]:
            continue
        p0 = -1
        spans = False
        for c in range(3):
            v = faces[f, c]
            p = 0
            while p < last and v >= bounds[p + 1]:
                p += 1
            if p0 < 0:
                p0 = p
            elif p != p0:
                spans = True
        if spans:
            for c in range(3):
                band[faces[f, c]] = True
    ring = np.zeros(n, dtype=np.bool_)
    near = 0
    for f in range(faces.shape[0]):
        if face_alive[f] and (band[faces[f, 0]] or band[faces[f, 1]] or band[faces[f, 2]]):
            near += 1
            for c in range(3):
                ring[faces[f, c]] = True
    return band, ring, near


@nb.njit(cache=True, nogil=True)
def _rescore(vertices, pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, alive,
             blocked, bestkey, partner, key2, partner2, cq, cs):  # fmt: skip
    """Recompute the two best edges of the given vertices (none for dead or
    blocked ones) under the current ``blocked``."""
    mark = np.full(pos.shape[0], -1, dtype=np.int64)
    nbr = np.empty(64, dtype=np.int64)
    tmpq = np.empty(10)
    tmpp = np.empty(3)
    tick = 0
    for v in vertices:
        if not alive[v] or blocked[v]:
            partner[v] = -1
            partner2[v] = -1
            continue
        tick += 1
        k, p, k2, p2, nbr = _best_two(
            v, pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, blocked, mark,
            tick, nbr, cq, cs, tmpq, tmpp,
        )  # fmt: skip
        bestkey[v] = k
        partner[v] = p
        key2[v] = k2
        partner2[v] = p2


@nb.njit(cache=True, nogil=True)
def _heap_from_bests(alive, blocked, bestkey, partner, H, hpos, vlo, vhi):
    """Heapify the live, unblocked vertices of [vlo, vhi) that have a best edge,
    keyed by it (their bests must be current). Returns the heap size."""
    kbuf = np.empty(1)
    kbits = kbuf.view(np.int64)
    size = 0
    for v in range(vlo, vhi):
        hpos[v] = -1
        if alive[v] and not blocked[v] and partner[v] >= 0:
            kbuf[0] = bestkey[v]
            H[size + _H0, 0] = kbits[0]
            H[size + _H0, 1] = v
            hpos[v] = size
            size += 1
    for i in range((size - 2) // _ARITY, -1, -1):
        _sift_down(H, hpos, i, size)
    return size


@dataclass
class _Refs:
    """Vertex → incident faces (runs in one array that new fans are appended to;
    where the appends have reached is the run state's ``state[2]``)."""

    start: np.ndarray
    count: np.ndarray
    face: np.ndarray
    corner: np.ndarray

    def compact(self, faces, face_alive, n: int, room: int) -> int:
        """Rebuild from the live faces, with ``room`` entries in all; returns the
        entries used."""
        self.start, self.count, self.face, self.corner, used = _build_refs(
            faces, face_alive, n, room
        )
        return used


class _Kernel:
    """The engine's working arrays, and the two ways of running collapses on them."""

    def __init__(self, pos, Q, sal, seam, wedge, faces, face_alive, refs, alive, blocked,
                 boundary, parent, bestkey, partner, key2, partner2, hpos, cq, cs, flip_cos,
                 has_seams):  # fmt: skip
        self.pos, self.Q, self.sal, self.seam, self.wedge = pos, Q, sal, seam, wedge
        self.faces, self.face_alive, self.refs = faces, face_alive, refs
        self.alive, self.blocked, self.boundary, self.parent = alive, blocked, boundary, parent
        self.bestkey, self.partner, self.key2, self.partner2 = bestkey, partner, key2, partner2
        self.hpos, self.cq, self.cs, self.flip_cos = hpos, cq, cs, flip_cos
        self.has_seams = has_seams
        n = len(pos)
        self.n = n
        self.mark = np.full(n, -1, dtype=np.int64)
        seen = n if has_seams else 1
        self.wv_seen = np.empty(seen, dtype=np.int64)
        self.ww_seen = np.empty(seen, dtype=np.int64)
        self.seams_relaxed = False
        # Whether every vertex's best edges are current (after the first heap build).
        self.scored = False

    def rescore(self, vertices, blocked) -> None:
        r = self.refs
        _rescore(
            vertices, self.pos, self.Q, self.sal, self.seam, self.faces, self.face_alive,
            r.start, r.count, r.face, self.alive, blocked, self.bestkey, self.partner,
            self.key2, self.partner2, self.cq, self.cs,
        )  # fmt: skip

    def heap_from_bests(self, H, vlo, vhi, blocked) -> int:
        return _heap_from_bests(self.alive, blocked, self.bestkey, self.partner, H, self.hpos,
                                vlo, vhi)  # fmt: skip

    def rebuild_heap(self, H, vlo, vhi, blocked=None) -> int:
        self.scored = True
        r = self.refs
        return _rebuild_heap(
            self.pos, self.Q, self.sal, self.seam, self.faces, self.face_alive, r.start, r.count,
            r.face, self.alive, self.blocked if blocked is None else blocked, self.bestkey,
            self.partner, self.key2, self.partner2, H, self.hpos, self.cq, self.cs, vlo, vhi,
        )  # fmt: skip

    def run(self, H, state, target, blocked=None, max_key=np.inf, mark=None, seen=None,
            sweep=None) -> int:
        """Collapses from the heap H, or with ``sweep=(vlo, vhi)`` one sweep of that
        vertex range up to ``max_key`` (see :func:`_run`)."""
        vlo, vhi = sweep if sweep is not None else (0, 0)
        r = self.refs
        wv, ww = seen if seen is not None else (self.wv_seen, self.ww_seen)
        return _run(
            self.pos, self.Q, self.sal, self.seam, self.wedge, self.faces, self.face_alive,
            r.start, r.count, r.face, r.corner, self.alive,
            self.blocked if blocked is None else blocked, self.boundary, self.parent,
            self.bestkey, self.partner, self.key2, self.partner2, H, self.hpos, state, target,
            self.cq, self.cs, self.flip_cos, self.has_seams, max_key,
            self.mark if mark is None else mark, wv, ww, sweep is not None, vlo, vhi,
        )  # fmt: skip

    def compact_refs(self, state, live_faces: int) -> None:
        state[2] = self.refs.compact(self.faces, self.face_alive, self.n,
                                     2 * 3 * live_faces + 1024)  # fmt: skip
        state[5] = len(self.refs.face)

    def serial(self, state, H, target: int) -> None:
        """Collapse down to ``target`` faces from the global heap in H."""
        last_rebuild_collapses = -1
        while True:
            code = self.run(H, state, target)
            if code == _DONE:
                return
            if code == _REFS_FULL:
                self.compact_refs(state, int(state[1]))
                continue
            # heap empty: every remaining vertex was parked by a rejection;
            # rebuild once per run of progress.
            if state[3] == last_rebuild_collapses:
                if self.seam.shape[0] == 0:
                    return
                # Nothing collapses while seams are protected (e.g. per-face colours
                # make every vertex a seam corner): the target wins, seams are no
                # longer protected (wedges are still carried). Where no collapse is
                # valid at all, the rebuild below finds none either and the run ends.
                self.seam = np.zeros(0, dtype=bool)
                self.seams_relaxed = True
            last_rebuild_collapses = int(state[3])
            state[0] = self.rebuild_heap(H, 0, self.n)

    def sweeps(self, states, heaps, bounds, lock, marks, seens, faces_left: int, stop: int,
               pool, compacted, report) -> int:
        """The sweep phase of a level (see :func:`collapse`, Notes), on the runs
        ``states`` / ``heaps`` over the vertex ranges ``bounds`` (one thread per
        run from ``pool``, or None for one run). Each run's ``state[1]`` is its
        face budget. ``compacted(live_faces)`` compacts the refs and resets the
        runs' regions. Returns the live faces after it; every run's heap is then
        rebuilt from the current bests."""
        parts = len(states)
        if faces_left < _SWEEP_MIN_FACES:
            return faces_left
        sweep_stop = stop + int(_GREEDY_SHARE * (faces_left - stop))
        first = True
        while faces_left > sweep_stop:
            sample = slice(None, None, _SWEEP_SAMPLE)
            live = self.alive[sample] & ~lock[sample] & (self.partner[sample] >= 0)
            keys = self.bestkey[sample][live]
            if keys.size == 0:
                break
            tau = float(np.quantile(keys, _SWEEP_QUANTILE))
            if first and tau <= 0.0:
                # Free collapses abound (key 0: flat patches). The heap takes them
                # one next to the other (a stack, in effect) while a sweep meets
                # them apart, so such a level stays with the heap.
                return faces_left
            first = False
            share = -(-(faces_left - sweep_stop) // parts)
            for st in states:
                st[1] = share

            def one(p, tau=tau):
                return self.run(heaps[p], states[p], 0, lock, tau, marks[p], seens[p],
                                sweep=(bounds[p], bounds[p + 1]))  # fmt: skip

            codes = list(pool.map(one, range(parts))) if pool is not None else [one(0)]
            done = sum(share - int(st[1]) for st in states)
            faces_left -= done
            report(faces_left)
            if _REFS_FULL in codes:
                compacted(faces_left)
            elif done < _SWEEP_MIN_PROGRESS * share * parts:
                break
        for p in range(parts):
            states[p][0] = self.heap_from_bests(heaps[p], bounds[p], bounds[p + 1], lock)
        return faces_left

    def serial_sweeps(self, state, H, target: int, report) -> None:
        """The sweep phase on one thread, over all vertices, for a level that
        removes at least ``_PARALLEL_MIN_FACES`` faces (:meth:`sweeps` decides
        the rest); H is rebuilt after it if it ran."""
        start = int(state[1])
        if start - target < _PARALLEL_MIN_FACES:
            return
        run = np.array([state[0], 0, state[2], 0, state[4], state[5]], dtype=np.int64)

        def compacted(live_faces):
            self.compact_refs(state, live_faces)
            run[2], run[5] = state[2], state[5]

        left = self.sweeps([run], [H], np.array([0, self.n]), self.blocked, [self.mark],
                           [(self.wv_seen, self.ww_seen)], start, target, None, compacted,
                           lambda x: report((start - x) / max(start - target, 1)))  # fmt: skip
        state[0], state[1], state[2] = run[0], left, run[2]
        state[3] += run[3]
        state[4] = run[4]

    def partitioned(self, state, H, target: int, parts: int, pool, report) -> bool:
        """Most of the way to ``target`` on ``parts`` threads (see :func:`collapse`).

        The vertices (in curve order) are cut into ``parts`` index ranges; every
        vertex of a face that spans two ranges is locked, so the runs touch
        disjoint vertices, faces, heap nodes and refs regions and never meet.
        They advance in rounds up to a common key limit, so together they take
        the collapses one global heap would take, in another interleaving. They
        stop ``reserve`` faces short of the target, the faces the interface
        band would lose at the target's density, which the serial pass then
        removes with the band unlocked. ``report(x)`` gets the fraction of the
        level's faces removed after each round.

        Returns whether the pass ran; if it did, H holds the global heap of the
        current best edges (band unlocked) and ``state`` is up to date.
        """
        n, faces_left = self.n, int(state[1])
        start = faces_left
        if faces_left - target < _PARALLEL_MIN_FACES:
            return False
        bounds = _ranges(n, parts)
        band, ring, near_band = _interface_band(self.faces, self.face_alive, bounds, n)
        stop = target + int(np.ceil(near_band * (1.0 - target / faces_left))) + 64
        if faces_left - stop < _PARALLEL_MIN_FACES:
            return False
        lock = self.blocked | band
        ring_vertices = np.flatnonzero(ring)
        # Free refs are those after the last append (state[2]); compact if short.
        if len(self.refs.face) - int(state[2]) < _PARTITION_FREE_REFS * faces_left:
            self.compact_refs(state, faces_left)
        heaps = [np.empty((bounds[p + 1] - bounds[p] + _H0 + 1, 2), dtype=np.int64)
                 for p in range(parts)]  # fmt: skip
        marks = [self.mark] + [np.full(n, -1, dtype=np.int64) for _ in range(parts - 1)]
        seens = [(self.wv_seen, self.ww_seen)] + [
            (np.empty_like(self.wv_seen), np.empty_like(self.ww_seen)) for _ in range(parts - 1)
        ]
        states = [np.array([0, 0, 0, 0, state[4] if p == 0 else n + 1, 0], dtype=np.int64)
                  for p in range(parts)]  # fmt: skip

        def regions():  # the free refs, state[2] on, split between the runs
            edges = np.linspace(int(state[2]), len(self.refs.face), parts + 1).astype(np.int64)
            for p, st in enumerate(states):
                st[2], st[5] = edges[p], edges[p + 1]

        regions()
        if self.scored:
            # Bests are current except next to the band, whose edges are now blocked.
            self.rescore(ring_vertices, lock)
            build = lambda p: self.heap_from_bests(heaps[p], bounds[p], bounds[p + 1], lock)  # noqa: E731
        else:
            build = lambda p: self.rebuild_heap(heaps[p], bounds[p], bounds[p + 1], lock)  # noqa: E731
        for st, size in zip(states, pool.map(build, range(parts)), strict=True):
            st[0] = size

        def compacted(live_faces):
            self.compact_refs(state, live_faces)
            regions()

        def swept(left):
            report((start - left) / (start - target))

        faces_left = self.sweeps(states, heaps, bounds, lock, marks, seens, faces_left, stop,
                                 pool, compacted, swept)  # fmt: skip
        keybuf = np.empty(1, dtype=np.int64)
        while faces_left > stop:
            tops = []
            for h, st in zip(heaps, states, strict=True):
                keybuf[0] = h[_H0, 0]
                tops.append(float(keybuf.view(np.float64)[0]) if st[0] > 0 else np.inf)
            lowest = min(tops)
            if not np.isfinite(lowest):
                break
            max_key = lowest * _ROUND_SLACK
            share = -(-(faces_left - stop) // parts)
            for st in states:
                st[1] = share

            def one(p, max_key=max_key):
                return self.run(heaps[p], states[p], 0, lock, max_key, marks[p], seens[p])

            codes = list(pool.map(one, range(parts)))
            faces_left -= sum(share - int(st[1]) for st in states)
            report((start - faces_left) / (start - target))
            if _REFS_FULL in codes:
                self.compact_refs(state, faces_left)
                regions()
        state[1] = faces_left
        state[3] += sum(int(st[3]) for st in states)
        state[4] = states[0][4]
        # The serial pass appends fans after the last region's (earlier regions'
        # slack is left unused until the next compaction).
        state[2], state[5] = states[-1][2], len(self.refs.face)
        # Unlock the band: its vertices and their ring get their bests back.
        self.rescore(ring_vertices, self.blocked)
        state[0] = self.heap_from_bests(H, 0, n, self.blocked)
        return True


def _seam_flags(faces, wedge, n):
    """True at vertices whose corners reference more than one wedge."""
    lo = np.full(n, np.iinfo(np.int64).max)
    hi = np.full(n, -1)
    np.minimum.at(lo, faces.ravel(), wedge.ravel())
    np.maximum.at(hi, faces.ravel(), wedge.ravel())
    return (hi >= 0) & (lo != hi)


def _snapshot(pos, faces, face_alive, sal) -> EngineResult:
    live = faces[face_alive]
    n = len(pos)
    used = np.zeros(n, dtype=bool)
    used[live.ravel()] = True
    ids = np.flatnonzero(used)
    remap = np.full(n, -1, dtype=np.int64)
    remap[ids] = np.arange(len(ids))
    return EngineResult(
        vertices=pos[ids].copy(),
        faces=remap[live],
        saliency=np.clip(sal[ids], 0.0, 1.0),
        source=ids.astype(np.int64),
    )
