"""Validity tests of a collapse: the link condition, attribute seams, face flips.

Every collapse keeps the surface's topology: the link condition, no collapse of
an interior edge between two boundary vertices, no collapse next to a blocked
(locked or non-manifold) vertex, no tetrahedron pinch and no component
vanishing (:func:`link`); no face flip (a face's normal may not turn by more
than ~78°, cos < 0.2; :func:`no_flip`). So a manifold input stays manifold and
a closed one stays closed. :func:`check` adds the seam rules of the static
engine (see :func:`workers.simplify.engine.collapse`, Notes).
"""

from __future__ import annotations

import numba as nb

from workers.simplify.engine.layout import live_corner
from workers.simplify.engine.quadrics import at_vertex, place

#: A collapse is rejected when a surviving face's unit normal would turn so that
#: its dot product with the old normal falls to this value or below (≈ 78°).
FLIP_COS = 0.2


@nb.njit(cache=True, inline="always")
def differs(faces, wedge, f0, f1, a, b):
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
def is_seam(v, faces, face_alive, wedge, vstart, vcount, ref_face, ref_corner):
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
def seam_degree(v, faces, face_alive, wedge, vstart, vcount, ref_face, ref_corner, mark,
                tick, wv_seen, ww_seen):  # fmt: skip
    """Number of seam edges at v (edges whose two faces hold different wedges at
    either end); returns (count, tick)."""
    tick += 1
    deg = 0
    for r in range(vstart[v], vstart[v] + vcount[v]):
        f, c, i1, i2 = live_corner(r, faces, face_alive, ref_face, ref_corner)
        if f < 0:
            continue
        wv = wedge[f, c]
        for d, w in ((1, i1), (2, i2)):
            ww = wedge[f, (c + d) % 3]
            if mark[w] != tick:
                mark[w] = tick
                wv_seen[w] = wv
                ww_seen[w] = ww
            elif wv_seen[w] >= 0 and (wv_seen[w] != wv or ww_seen[w] != ww):
                deg += 1
                wv_seen[w] = -1  # counted
    return deg, tick


@nb.njit(cache=True, inline="always")
def link(a, b, faces, face_alive, vstart, vcount, ref_face, blocked, boundary, mark, tick):
    """The topological tests of collapsing edge (a, b): the link condition, no
    collapse of an interior edge between two boundary vertices, no tetrahedron
    pinch, no vanishing component, no face with a ``blocked`` vertex removed.
    Returns (ok, faces of a, faces of b, faces of the edge, the first and second
    of those, tick)."""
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
        return False, fa, fb, shared, f0, f1, tick
    if shared == 2 and boundary[a] and boundary[b]:
        return False, fa, fb, shared, f0, f1, tick
    if shared == 2 and fa == 3 and fb == 3:
        return False, fa, fb, shared, f0, f1, tick
    if fa + fb - 2 * shared <= 0:
        return False, fa, fb, shared, f0, f1, tick
    return True, fa, fb, shared, f0, f1, tick


@nb.njit(cache=True, inline="always")
def no_flip(a, b, pos, newp, faces, face_alive, vstart, vcount, ref_face, ref_corner, flip_cos):
    """Whether moving a and b to ``newp`` keeps every surviving face of theirs
    from flipping or degenerating: its normal may turn only while the cosine stays
    above ``flip_cos`` (:data:`FLIP_COS`)."""
    for v, o in ((a, b), (b, a)):
        for r in range(vstart[v], vstart[v] + vcount[v]):
            f, _c, i1, i2 = live_corner(r, faces, face_alive, ref_face, ref_corner)
            if f < 0:
                continue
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
                return False
    return True


@nb.njit(cache=True)
def check(a, b, pos, Q, seam, wedge, faces, face_alive, vstart, vcount, ref_face,
          ref_corner, blocked, boundary, mark, tick, flip_cos, tmpq, newp, wv_seen,
          ww_seen):  # fmt: skip
    """Whether collapsing edge (a, b) is allowed (:func:`link`, the seam rules,
    :func:`no_flip`); fills tmpq (summed quadric) and newp (placement). Returns
    (ok, faces of a, faces of b, tick)."""
    ok, fa, fb, shared, f0, f1, tick = link(a, b, faces, face_alive, vstart, vcount, ref_face,
                                            blocked, boundary, mark, tick)  # fmt: skip
    if not ok:
        return False, fa, fb, tick
    for k in range(10):
        tmpq[k] = Q[a, k] + Q[b, k]
    if seam.shape[0] > 0 and seam[a] and seam[b]:
        # Both on attribute seams: only a collapse along a seam edge, onto an
        # endpoint, and never one between two seam corners (where seams meet or end).
        if shared != 2 or not differs(faces, wedge, f0, f1, a, b):
            return False, fa, fb, tick
        deg_a, tick = seam_degree(a, faces, face_alive, wedge, vstart, vcount, ref_face,
                                  ref_corner, mark, tick, wv_seen, ww_seen)  # fmt: skip
        deg_b, tick = seam_degree(b, faces, face_alive, wedge, vstart, vcount, ref_face,
                                  ref_corner, mark, tick, wv_seen, ww_seen)  # fmt: skip
        if deg_a != 2 and deg_b != 2:
            return False, fa, fb, tick
        if deg_a != 2:
            at_vertex(tmpq, pos, a, newp)
        elif deg_b != 2:
            at_vertex(tmpq, pos, b, newp)
        else:
            place(tmpq, pos, seam, a, b, newp)
    else:
        place(tmpq, pos, seam, a, b, newp)
    ok = no_flip(a, b, pos, newp, faces, face_alive, vstart, vcount, ref_face, ref_corner,
                 flip_cos)  # fmt: skip
    return ok, fa, fb, tick
