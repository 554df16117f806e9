"""The engine's priority queue: an indexed 8-ary min-heap, one node per vertex.

Each vertex's node is keyed by its cheapest collapse (its "best edge"); a key
change sifts the node in place (:func:`hset`), so there are no stale entries.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# The priority queue is an indexed 8-ary min-heap with one node per vertex,
# keyed by the vertex's cheapest collapse (its "best edge"). Rows of H are
# (key bits, vertex): keys are non-negative floats, whose IEEE bit patterns
# order like the values, so comparisons are on int64 and a node is one 16-byte
# row; node i lives in row i + H0 so the eight children of a node fill one
# 128-byte row block (a pair of cache lines). hpos[v] is v's node or -1.
# 8-ary against 4-ary (fewer levels, so fewer dependent misses in a sift),
# same process, Loop-subdivided igea (1.07M faces) to 10 %: −7 % on one thread,
# −4 % on two; igea (269K) and the midpoint-subdivided 1M mesh unchanged or
# faster.
ARITY = 8
H0 = ARITY - 1


@nb.njit(cache=True, inline="always")
def put(H, hpos, i, key, v):
    """Node i holds vertex v with key bits ``key``."""
    H[i + H0, 0] = key
    H[i + H0, 1] = v
    hpos[v] = i


@nb.njit(cache=True, inline="always")
def sift_down(H, hpos, i, size):
    k0 = H[i + H0, 0]
    k1 = H[i + H0, 1]
    while True:
        c = ARITY * i + 1
        if c >= size:
            break
        best = c
        bk = H[c + H0, 0]
        end = c + ARITY if c + ARITY <= size else size
        for j in range(c + 1, end):
            kj = H[j + H0, 0]
            if kj < bk:
                bk = kj
                best = j
        if bk < k0:
            put(H, hpos, i, bk, H[best + H0, 1])
            i = best
        else:
            break
    put(H, hpos, i, k0, k1)


@nb.njit(cache=True, inline="always")
def sift_up(H, hpos, i):
    k0 = H[i + H0, 0]
    k1 = H[i + H0, 1]
    while i > 0:
        p = (i - 1) // ARITY
        if H[p + H0, 0] > k0:
            put(H, hpos, i, H[p + H0, 0], H[p + H0, 1])
            i = p
        else:
            break
    put(H, hpos, i, k0, k1)


# hset, hremove (and layout.neighbours) are inlined into the collapse loop, which calls
# them several times per collapse (benchmarks/results/engine_experiments.md).
@nb.njit(cache=True, inline="always")
def hset(H, hpos, size, v, kb):
    """Insert v with key bits kb or change its key; returns the new size."""
    i = hpos[v]
    if i < 0:
        H[size + H0, 0] = kb
        H[size + H0, 1] = v
        sift_up(H, hpos, size)
        return size + 1
    old = H[i + H0, 0]
    H[i + H0, 0] = kb
    if kb < old:
        sift_up(H, hpos, i)
    else:
        sift_down(H, hpos, i, size)
    return size


@nb.njit(cache=True, inline="always")
def hremove(H, hpos, size, v):
    i = hpos[v]
    if i < 0:
        return size
    hpos[v] = -1
    size -= 1
    if i == size:
        return size
    old = H[i + H0, 0]
    put(H, hpos, i, H[size + H0, 0], H[size + H0, 1])
    if H[i + H0, 0] < old:
        sift_up(H, hpos, i)
    else:
        sift_down(H, hpos, i, size)
    return size


@nb.njit(cache=True, nogil=True)
def heap_from_bests(alive, blocked, bestkey, partner, H, hpos, vlo, vhi):
    """Heapify the live, unblocked vertices of [vlo, vhi) that have a best edge,
    keyed by it (their bests must be current). Returns the heap size."""
    kbuf = np.empty(1)
    kbits = kbuf.view(np.int64)
    size = 0
    for v in range(vlo, vhi):
        hpos[v] = -1
        if alive[v] and not blocked[v] and partner[v] >= 0:
            kbuf[0] = bestkey[v]
            put(H, hpos, size, kbits[0], v)
            size += 1
    for i in range((size - 2) // ARITY, -1, -1):
        sift_down(H, hpos, i, size)
    return size
