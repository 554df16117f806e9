"""Quadrics of the edge-collapse engine: construction, evaluation and placement.

A quadric is 10 floats, ``a00 a01 a02 a11 a12 a22 b0 b1 b2 c``, with
Q(x) = xᵀAx + 2bᵀx + c (Garland and Heckbert 1997, Sec. 4). Construction sums
area-weighted face planes plus constraint planes along boundary and attribute-seam
edges (Sec. 6.1); placement solves the 3 × 3 system A x = −b with one
singular-matrix tolerance, :data:`SINGULAR_TOL`, for the static engine and the
animated simplifier alike.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workers.simplify.engine.layout import append

#: A is taken as singular when |det A| ≤ SINGULAR_TOL · (|a00| + |a11| + |a22|)³,
#: a scale-free test (the static engine's value; the animated simplifier used 1e-10).
SINGULAR_TOL = 1e-9



@nb.njit(cache=True, inline="always")
def qeval(q, x, y, z):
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
def add_plane(Q, v, nx, ny, nz, d, w):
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
def placement(q, pos, a, b, out):
    """Optimal position of the quadric ``q`` for the edge (a, b) of ``pos``
    (Garland–Heckbert Sec. 4), or the best of the endpoints and the midpoint when
    A is singular (:data:`SINGULAR_TOL`) or the optimum lies beyond two edge
    lengths from the midpoint. Writes ``out`` and returns the quadric error there
    (clamped at 0)."""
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
    if scale > 0.0 and abs(det) > SINGULAR_TOL * scale * scale * scale:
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
            e = qeval(q, x, y, z)
            return e if e > 0.0 else 0.0
    best = np.inf
    for k in range(3):
        t = 0.5 * k
        x = pos[a, 0] + t * ex
        y = pos[a, 1] + t * ey
        z = pos[a, 2] + t * ez
        e = qeval(q, x, y, z)
        if e < best:
            best = e
            out[0] = x
            out[1] = y
            out[2] = z
    return best if best > 0.0 else 0.0


@nb.njit(cache=True, inline="always")
def at_vertex(q, pos, v, out):
    for k in range(3):
        out[k] = pos[v, k]
    e = qeval(q, pos[v, 0], pos[v, 1], pos[v, 2])
    return e if e > 0.0 else 0.0


@nb.njit(cache=True, inline="always")
def place(q, pos, seam, a, b, out):
    """Placement of the merged vertex of (a, b) under the seam rule: free when
    neither is on an attribute seam, on the seam endpoint when one is, on the
    better endpoint when both are (a collapse along the seam, checked in
    :func:`check`). Returns the quadric error there. ``seam`` is empty for a
    mesh without seams (no per-edge flag reads then)."""
    if seam.shape[0] == 0:
        return placement(q, pos, a, b, out)
    if seam[a]:
        if not seam[b]:
            return at_vertex(q, pos, a, out)
        ea = qeval(q, pos[a, 0], pos[a, 1], pos[a, 2])
        eb = qeval(q, pos[b, 0], pos[b, 1], pos[b, 2])
        return at_vertex(q, pos, a if ea <= eb else b, out)
    if seam[b]:
        return at_vertex(q, pos, b, out)
    return placement(q, pos, a, b, out)


@nb.njit(cache=True, inline="always")
def edge_key(Q, pos, sal, seam, a, b, cq, cs, tmpq, tmpp):
    """Collapse key ``cq·q + cs·max(s_a, s_b)`` at the merged vertex's placement."""
    for k in range(10):
        tmpq[k] = Q[a, k] + Q[b, k]
    err = place(tmpq, pos, seam, a, b, tmpp)
    if cs == 0.0:
        return cq * err
    s = sal[a] if sal[a] > sal[b] else sal[b]
    return cq * err + cs * s




@nb.njit(cache=True, inline="always")
def unit_plane(ax, ay, az, bx, by, bz, ox, oy, oz):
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
def face_plane(pos, faces, f):
    """Unit normal, offset and area of face f (zero normal for a degenerate face)."""
    i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
    nx, ny, nz, d, ln = unit_plane(
        pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2],
        pos[k, 0] - pos[i, 0], pos[k, 1] - pos[i, 1], pos[k, 2] - pos[i, 2],
        pos[i, 0], pos[i, 1], pos[i, 2],
    )  # fmt: skip
    return nx, ny, nz, d, 0.5 * ln


@nb.njit(cache=True, inline="always")
def edge_plane(pos, faces, f, v, w):
    """The plane through edge (v, w) perpendicular to face f, and the edge's
    squared length (Garland and Heckbert 1997, Sec. 6.1). Both endpoints build the
    same plane up to its sign, which does not enter the quadric."""
    nx, ny, nz, _d, _area = face_plane(pos, faces, f)
    ex = pos[w, 0] - pos[v, 0]
    ey = pos[w, 1] - pos[v, 1]
    ez = pos[w, 2] - pos[v, 2]
    px, py, pz, d, lp = unit_plane(ex, ey, ez, nx, ny, nz, pos[v, 0], pos[v, 1], pos[v, 2])
    return px, py, pz, d, lp > 0.0, ex * ex + ey * ey + ez * ez


@nb.njit(cache=True, inline="always")
def wedge_at(faces, wedge, f, v):
    for c in range(3):
        if faces[f, c] == v:
            return wedge[f, c]
    return -1


@nb.njit(cache=True, nogil=True)
def face_quadrics(pos, faces, weights, boundary_weight, vstart, vcount, ref_face, Q,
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
            nx, ny, nz, d, area = face_plane(pos, faces, f)
            add_plane(q, 0, nx, ny, nz, d, area)
            for c in range(3):
                w = faces[f, c]
                if w == v:
                    continue
                if mark[w] != v:
                    mark[w] = v
                    cnt[w] = 0
                    first[w] = f
                    nbrs, nn = append(nbrs, nn, w)
                cnt[w] += 1
                last[w] = f
        for t in range(nn):
            w = nbrs[t]
            if cnt[w] == 1:
                boundary[v] = True
                px, py, pz, d, ok, len2 = edge_plane(pos, faces, last[w], v, w)
                if ok:
                    add_plane(q, 0, px, py, pz, d, boundary_weight * len2)
            elif cnt[w] == 2 and has_seams:
                f0, f1 = first[w], last[w]
                if (wedge_at(faces, wedge, f0, v) != wedge_at(faces, wedge, f1, v)
                        or wedge_at(faces, wedge, f0, w) != wedge_at(faces, wedge, f1, w)):
                    # an attribute seam: constrained like a boundary, from both sides
                    for f in (f0, f1):
                        px, py, pz, d, ok, len2 = edge_plane(pos, faces, f, v, w)
                        if ok:
                            add_plane(q, 0, px, py, pz, d, boundary_weight * len2)
            elif cnt[w] > 2:
                nonmanifold[v] = True
        wv = weights[v]
        for k in range(10):
            Q[v, k] = wv * q[0, k]


