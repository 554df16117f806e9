"""The collapse loop: pop the cheapest edge, check it, collapse it, re-key around it.

Each vertex keeps its two cheapest collapsible edges (``bestkey``/``partner`` and
``key2``/``partner2``); the heap (:mod:`workers.simplify.engine.heap`) holds one
node per vertex keyed by the first. :func:`run` collapses from the heap, or in a
sweep visits a vertex range in index order without one (see
:func:`workers.simplify.engine.collapse`, Notes).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workers.simplify.engine.checks import check, is_seam
from workers.simplify.engine.heap import H0, heap_from_bests, hremove, hset
from workers.simplify.engine.layout import merge_fans, neighbours
from workers.simplify.engine.quadrics import edge_key

# Run-loop return codes.
DONE = 0
HEAP_EMPTY = 1
REFS_FULL = 2
KEY_LIMIT = 3


@nb.njit(cache=True, inline="always")
def _top_two(k, w, best, p, best2, p2):
    """The two cheapest of the edges (best, p), (best2, p2) and (k, w), in order."""
    if k < best:
        return k, w, best, p
    if k < best2:
        return best, p, k, w
    return best, p, best2, p2


@nb.njit(cache=True)
def best_two(v, pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, blocked,
             mark, tick, nbr, cq, cs, tmpq, tmpp):  # fmt: skip
    """The two cheapest collapsible edges of v: (key, partner, second key, second
    partner, nbr buffer); partners are -1 where there is no such edge."""
    nn, nbr = neighbours(v, faces, face_alive, vstart, vcount, ref_face, mark, tick, nbr)
    best, partner, best2, partner2 = np.inf, -1, np.inf, -1
    for t in range(nn):
        w = nbr[t]
        if blocked[w]:
            continue
        k = edge_key(Q, pos, sal, seam, v, w, cq, cs, tmpq, tmpp)
        best, partner, best2, partner2 = _top_two(k, w, best, partner, best2, partner2)
    return best, partner, best2, partner2, nbr


@nb.njit(cache=True, inline="always")
def _key(H, hpos, size, sweep, v, k, kbuf, kbits):
    """Key v's heap node with k (a sweep keeps no heap); returns the heap size."""
    if sweep:
        return size
    kbuf[0] = k
    return hset(H, hpos, size, v, kbits[0])


@nb.njit(cache=True, inline="always")
def _set_bests(v, p, k, p2, k2, partner, bestkey, partner2, key2, H, hpos, size, sweep, kbuf,
               kbits):  # fmt: skip
    """v's two best edges, (p, k) and (p2, k2), and its heap node; off the heap
    when p < 0. Returns the heap size."""
    if p < 0:
        partner[v] = -1
        partner2[v] = -1
        return size if sweep else hremove(H, hpos, size, v)
    partner[v] = p
    bestkey[v] = k
    partner2[v] = p2
    key2[v] = k2
    return _key(H, hpos, size, sweep, v, k, kbuf, kbits)


@nb.njit(cache=True, nogil=True)
def rebuild_heap(pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, alive, blocked,
                 bestkey, partner, key2, partner2, H, hpos, cq, cs, vlo, vhi):  # fmt: skip
    """The best edge of every live vertex in [vlo, vhi), heapified into H.
    Returns the heap size. Edges to vertices outside the range must be blocked
    (a partition's interface; see :func:`workers.simplify.engine.collapse`)."""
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
        nn, nbr = neighbours(v, faces, face_alive, vstart, vcount, ref_face, mark, v, nbr)
        for t in range(nn):
            w = nbr[t]
            if w < v or blocked[w]:
                continue
            k = edge_key(Q, pos, sal, seam, v, w, cq, cs, tmpq, tmpp)
            for x, y in ((v, w), (w, v)):
                if k < bestkey[x]:
                    key2[x] = bestkey[x]
                    partner2[x] = partner[x]
                    bestkey[x] = k
                    partner[x] = y
                elif k < key2[x]:
                    key2[x] = k
                    partner2[x] = y
    return heap_from_bests(alive, blocked, bestkey, partner, H, hpos, vlo, vhi)


@nb.njit(cache=True, nogil=True)
def run(pos, Q, sal, seam, wedge, faces, face_alive, vstart, vcount, ref_face, ref_corner,
        alive, blocked, boundary, parent, bestkey, partner, key2, partner2, H, hpos, state,
        target, cq, cs, flip_cos, has_seams, max_key, mark, wv_seen, ww_seen, sweep, vlo,
        vhi):  # fmt: skip
    """Collapse until ``state[1]`` (live faces) ≤ target, or until the cheapest
    key exceeds ``max_key``.

    With ``sweep``, the heap is neither read nor kept: the vertices of
    [vlo, vhi) are visited once in index (curve) order and each one whose best
    edge has a key ≤ ``max_key`` collapses it if it may; bests stay exact, so
    a heap can be rebuilt from them afterwards (:func:`heap_from_bests`).

    ``state`` holds [heap size, live faces, refs used, collapses, tick of
    ``mark``, end of this call's refs region]; ``mark``, ``wv_seen`` and
    ``ww_seen`` are the caller's scratch (n entries; the seen arrays only with
    seams), kept between calls. Returns a code.

    Runs without the GIL: several calls may run at once on disjoint vertex
    ranges whose interface is blocked, each with its own heap, state, scratch
    and refs region (see :func:`workers.simplify.engine.collapse`)."""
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
    code = DONE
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
                code = KEY_LIMIT
                break
        else:
            if size == 0:
                code = HEAP_EMPTY
                break
            kbits[0] = H[H0, 0]
            if kbuf[0] > max_key:
                code = KEY_LIMIT
                break
            a = H[H0, 1]
        b = np.int64(partner[a])
        ok, fa, fb, tick = check(a, b, pos, Q, seam, wedge, faces, face_alive, vstart, vcount,
                                  ref_face, ref_corner, blocked, boundary, mark, tick,
                                  flip_cos, tmpq, newp, wv_seen, ww_seen)  # fmt: skip
        if not ok:
            # a's cheapest edge is not allowed now: re-key a with its cheapest
            # allowed edge, or take it off the heap until its neighbourhood changes.
            tick += 1
            nn, nbr2 = neighbours(a, faces, face_alive, vstart, vcount, ref_face, mark,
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
                ckey[nc] = edge_key(Q, pos, sal, seam, a, w, cq, cs, tmpq2, tmpp)
                nc += 1
            order = np.argsort(ckey[:nc])
            found = -1
            for t in range(nc):
                w = cand[order[t]]
                okw, _fa, _fb, tick = check(a, w, pos, Q, seam, wedge, faces, face_alive,
                                             vstart, vcount, ref_face, ref_corner, blocked,
                                             boundary, mark, tick, flip_cos, tmpq2, tmpp,
                                             wv_seen, ww_seen)  # fmt: skip
                if okw:
                    found = order[t]
                    break
            # (with no allowed edge, a leaves the heap)
            p, k = (cand[found], ckey[found]) if found >= 0 else (-1, np.inf)
            size = _set_bests(a, p, k, -1, key2[a], partner, bestkey, partner2, key2, H, hpos,
                              size, sweep, kbuf, kbits)  # fmt: skip
            continue
        # ---- apply: the endpoint nearer the new position survives ------------
        if ref_used + fa + fb > cap_refs:
            code = REFS_FULL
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
        removed, ref_used = merge_fans(u, v, faces, face_alive, wedge, has_seams, vstart,
                                       vcount, ref_face, ref_corner, ref_used, map_from,
                                       map_to)  # fmt: skip
        nfaces -= removed
        for k in range(3):
            pos[u, k] = newp[k]
        for k in range(10):
            Q[u, k] = tmpq[k]
        boundary[u] = boundary[a] or boundary[b]
        alive[v] = False
        parent[v] = u
        ncollapse += 1
        size = _set_bests(v, -1, np.inf, -1, np.inf, partner, bestkey, partner2, key2, H, hpos,
                          size, sweep, kbuf, kbits)  # fmt: skip
        # ---- new keys: u's edges, and neighbours whose best edge changed ----
        tick += 1
        nn, nbr = neighbours(u, faces, face_alive, vstart, vcount, ref_face, mark, tick, nbr)
        if sweep:
            dirty[u - vlo] = True
            for t in range(nn):
                if vlo <= nbr[t] < vhi:
                    dirty[nbr[t] - vlo] = True
        if seam.shape[0] > 0:
            seam[u] = is_seam(u, faces, face_alive, wedge, vstart, vcount, ref_face, ref_corner)
            for t in range(nn):
                w = nbr[t]
                if blocked[w]:
                    continue  # never read (no edge of it is scored); another run's vertex
                seam[w] = is_seam(w, faces, face_alive, wedge, vstart, vcount, ref_face,
                                   ref_corner)  # fmt: skip
        # Each vertex keeps its two cheapest edges (the second exact or unknown,
        # partner2 = -1): a neighbour whose best edge went with the collapse needs
        # a full re-score only when its second best is unknown or went too.
        best, bp, best2, bp2 = np.inf, -1, np.inf, -1
        for t in range(nn):
            w = nbr[t]
            if blocked[w] or blocked[u]:
                continue
            k = edge_key(Q, pos, sal, seam, u, w, cq, cs, tmpq2, tmpp)
            best, bp, best2, bp2 = _top_two(k, w, best, bp, best2, bp2)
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
                    size = _key(H, hpos, size, sweep, w, bestkey[w], kbuf, kbits)
                    continue
                tick += 1
                kw, pw2, kw2, qw2, nbr2 = best_two(w, pos, Q, sal, seam, faces, face_alive,
                                                    vstart, vcount, ref_face, blocked, mark,
                                                    tick, nbr2, cq, cs, tmpq2, tmpp)  # fmt: skip
                size = _set_bests(w, pw2, kw, qw2, kw2, partner, bestkey, partner2, key2, H,
                                  hpos, size, sweep, kbuf, kbits)  # fmt: skip
            elif k < bestkey[w]:
                partner2[w] = pw  # the old best is now exactly the second
                key2[w] = bestkey[w]
                partner[w] = u
                bestkey[w] = k
                size = _key(H, hpos, size, sweep, w, k, kbuf, kbits)
            elif q2 == a or q2 == b:
                partner2[w] = -1
            elif q2 >= 0 and k < key2[w]:
                partner2[w] = u
                key2[w] = k
        size = _set_bests(u, bp, best, bp2, best2, partner, bestkey, partner2, key2, H, hpos,
                          size, sweep, kbuf, kbits)  # fmt: skip
    state[0] = size
    state[1] = nfaces
    state[2] = ref_used
    state[3] = ncollapse
    state[4] = tick
    return code


@nb.njit(cache=True, nogil=True)
def rescore(vertices, pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, alive,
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
        k, p, k2, p2, nbr = best_two(
            v, pos, Q, sal, seam, faces, face_alive, vstart, vcount, ref_face, blocked, mark,
            tick, nbr, cq, cs, tmpq, tmpp,
        )  # fmt: skip
        bestkey[v] = k
        partner[v] = p
        key2[v] = k2
        partner2[v] = p2

