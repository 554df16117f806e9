"""Connectivity and memory layout of the edge-collapse engine.

The refs: each vertex's incident faces (face id, corner) as one run in a shared
array; a collapse appends the new vertex's fan after the last run
(:func:`merge_fans`) and the array is compacted when it fills
(:meth:`Refs.compact`). The static engine also works on vertices and faces
sorted along a Morton curve (:func:`spatial_order`, :func:`gather`), so that a
collapse's neighbourhood is close in memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np


@nb.njit(cache=True)
def build_refs(faces, face_alive, n, cap):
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
def merge_fans(u, v, faces, face_alive, wedge, has_seams, vstart, vcount, ref_face, ref_corner,
               ref_used, map_from, map_to):  # fmt: skip
    """Collapse v onto u in the connectivity: the faces holding both die, v's other
    faces take u, and u's new fan (its own faces and v's) is appended to the refs
    from ``ref_used`` on (the caller has checked there is room for both fans).
    With ``has_seams`` each corner of v keeps its side's wedge, remapped through
    the collapsed edge's faces (``map_from`` / ``map_to``: two-entry scratch).
    Returns (faces removed, refs used)."""
    removed = 0
    start_new = ref_used
    nmap = 0
    for w0 in (u, v):
        for r in range(vstart[w0], vstart[w0] + vcount[w0]):
            f, c, i1, i2 = live_corner(r, faces, face_alive, ref_face, ref_corner)
            if f < 0:
                continue
            if i1 == v or i2 == v or i1 == u or i2 == u:
                face_alive[f] = False  # a face of the collapsed edge
                removed += 1
                if has_seams and nmap < 2:
                    # v's wedge on this side of the edge becomes u's wedge on it
                    cv = (c + 1) % 3 if i1 == v else (c + 2) % 3
                    map_from[nmap] = wedge[f, cv]
                    map_to[nmap] = wedge[f, c]
                    nmap += 1
                continue
            if has_seams and w0 == v and nmap > 0:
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
    vcount[v] = 0
    return removed, ref_used


@nb.njit(cache=True, inline="always")
def live_corner(r, faces, face_alive, ref_face, ref_corner):
    """Ref r's face, corner and the face's two other vertices in order (after the
    corner), or face -1 where the face is dead."""
    f = ref_face[r]
    if not face_alive[f]:
        return -1, 0, -1, -1
    c = ref_corner[r]
    return f, c, faces[f, (c + 1) % 3], faces[f, (c + 2) % 3]


@nb.njit(cache=True, inline="always")
def append(buf, n, x):
    """``buf[n] = x``, doubling ``buf`` when it is full; returns (buf, n + 1)."""
    if n == buf.shape[0]:
        grown = np.empty(2 * n, dtype=buf.dtype)
        grown[:n] = buf
        buf = grown
    buf[n] = x
    return buf, n + 1


@nb.njit(cache=True, inline="always")
def neighbours(v, faces, face_alive, vstart, vcount, ref_face, mark, tick, out):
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
                out, nn = append(out, nn, w)
    return nn, out


@dataclass
class Refs:
    """Vertex → incident faces (runs in one array that new fans are appended to;
    where the appends have reached is the run state's ``state[2]``)."""

    start: np.ndarray
    count: np.ndarray
    face: np.ndarray
    corner: np.ndarray

    def compact(self, faces, face_alive, n: int, room: int) -> int:
        """Rebuild from the live faces, with ``room`` entries in all; returns the
        entries used."""
        self.start, self.count, self.face, self.corner, used = build_refs(
            faces, face_alive, n, room
        )
        return used


def seam_flags(faces, wedge, n):
    """True at vertices whose corners reference more than one wedge."""
    lo = np.full(n, np.iinfo(np.int64).max)
    hi = np.full(n, -1)
    np.minimum.at(lo, faces.ravel(), wedge.ravel())
    np.maximum.at(hi, faces.ravel(), wedge.ravel())
    return (hi >= 0) & (lo != hi)


@nb.njit(cache=True)
def spatial_order(pos, faces, bits, lo, hi):
    """Vertex and face order along a Morton (Z-order) curve.

    Vertices are sorted by the Morton code of their cell in a 2^bits grid over
    the bounding box ``lo``–``hi`` of ``pos`` (a two-pass counting sort), faces by
    the new index of their first-ranked vertex. Returns (vertex order, inverse,
    face order).
    """
    n = pos.shape[0]
    m = faces.shape[0]
    span = 0.0
    for k in range(3):
        span = max(span, hi[k] - lo[k])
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
def gather(pos0, faces, order, inv, forder, centre, diag):
    """The working copies in curve order: per-vertex rows (position normalised
    to a unit diagonal in columns 0–2; see :func:`workers.simplify.engine.collapse`)
    and int32 faces."""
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
