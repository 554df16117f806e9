"""One quadric-error edge-collapse engine shared by the saliency-guided simplifiers.

Garland and Heckbert's QEM edge collapse, written as numba kernels
(``cache=True``) driven from Python, with an indexed 8-ary min-heap holding one
entry per vertex: its cheapest collapsible edge. The simplifiers differ only in
three inputs:

- ``weights``: a per-vertex factor on the vertex's quadric (Lee et al. 2005's
  saliency weighting; 1 for plain QEM),
- ``alpha``, ``mu`` and ``saliency``: the blended key of Bulbul et al. 2010
  (001 Eq. 7) ``(1 − α)·q + α·μ·s``; ``α = 0`` gives the plain quadric error,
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
001 Eq. 7's constant μ mean the same thing on every mesh) and the 3 × 3 solves are
well conditioned.

Modules: :mod:`.quadrics` (construction, keys, placement with the one
singular-matrix tolerance), :mod:`.heap` (the indexed heap), :mod:`.checks`
(link, seam and flip tests), :mod:`.layout` (refs, fan merging, curve order),
:mod:`.loop` (the collapse loop), :mod:`.schedule` (serial heap, sweeps,
partitioned pass on threads, and the :func:`scheduling` switch); this module
sets them up and takes the snapshots. :mod:`workers.simplify.animated` builds
on the same quadrics, checks and refs.

numba caches each kernel by its own file's time stamp only: after editing a
helper module (say :mod:`.quadrics`), the cached kernels of the other modules
that inlined it are stale until their files change too or the package's
``__pycache__`` is cleared (:func:`_drop_stale_caches` does that at import).
"""

from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from workers.config import job_threads
from workers.geometry.measures import bounding_box
from workers.progress import Progress, null_progress
from workers.simplify import SimplifiedMesh
from workers.simplify.engine.checks import FLIP_COS
from workers.simplify.engine.heap import H0
from workers.simplify.engine.layout import Refs, build_refs, gather, seam_flags, spatial_order
from workers.simplify.engine.quadrics import SINGULAR_TOL, face_quadrics
from workers.simplify.engine.schedule import Kernel, Schedule, Trace, current, ranges, scheduling


def _drop_stale_caches() -> None:
    """Drop numba's cached kernels of this package and of ``animated.py`` when one
    of the modules whose kernels others inline (:data:`_INLINED`) changed.

    numba checks only a kernel's own file against its cache, but the kernels of
    :mod:`.loop`, :mod:`.schedule` and ``animated.py`` inline helpers from those
    modules: after a change to a helper module alone, the callers' cached
    machine code would keep the old helper. A digest of the helper modules,
    stored beside the cache, decides. Where the cache lives elsewhere
    (``NUMBA_CACHE_DIR``, a read-only tree) this does nothing.
    """
    here = Path(__file__).resolve().parent
    try:
        digest = hashlib.sha256(
            b"".join((here / f"{name}.py").read_bytes() for name in _INLINED)
        ).hexdigest()
        cache = here / "__pycache__"
        stamp = cache / "numba-helpers.sha256"
        if stamp.is_file() and stamp.read_text() == digest:
            return
        stale = [*cache.glob("*.nb[ic]"), *(here.parent / "__pycache__").glob("animated.*.nb[ic]")]
        for f in stale:
            f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass


#: The modules whose numba helpers other files' kernels inline.
_INLINED = ("quadrics", "heap", "checks", "layout")

# At import: numba loads or compiles a kernel on its first call, after this.
_drop_stale_caches()

#: One snapshot of the engine (compacted mesh and its map to the input vertices)
#: is the simplifiers' own record; ``wedges`` and ``seams_kept`` are set when
#: wedges were given.
EngineResult = SimplifiedMesh

__all__ = [
    "FLIP_COS",
    "SINGULAR_TOL",
    "EngineResult",
    "Schedule",
    "Trace",
    "collapse",
    "scheduling",
]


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
        001 Eq. 7), with q the area-weighted quadric error on the mesh scaled to a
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
    edges (only the band's ring is re-scored). Its speed-up, and its error
    against the one-thread run's, are in ``benchmarks/results/engine_experiments.md``.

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
    bests and finish the level in exact key order. Where free collapses abound
    (the 30th percentile key is 0 at the first pass, as on the flat patches of a
    midpoint subdivision), the heaps first take every collapse of key 0, one
    next to the other (in effect a stack, the neighbourhood still in cache,
    where a sweep would meet them apart), and the sweeps then start on the keys
    left. Why sweep at all: on a smooth mesh the heap
    pops collapses all over the surface, so nearly every collapse starts with
    cold memory; a sweep walks the surface. This is fast-simplification's own
    schedule (threshold passes over the mesh) for the cheap early collapses,
    whose order matters least; the costly last ones stay greedy. Levels that
    start below 500K faces are all greedy: there the sweeps saved no time and
    raised the error of saliency-weighted LODs (``benchmarks/results/
    engine_experiments.md`` has the measurements behind both thresholds).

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
    edge). Stale pops of the lazy heap were most of its run time; the per-vertex
    heap pops the global cheapest edge all the same.
    Each vertex also keeps its second-cheapest edge, exact or marked unknown
    (its key can only be trusted while neither its own edges nor that partner's
    quadric changed, and the update rules keep it exact or drop it): a neighbour
    whose best edge went with the collapse takes the better of its second best
    and the new edge instead of re-scoring all its edges. This
    avoids most full re-scores of a neighbour (counts and times in the log).
    When a vertex's best edge fails a validity test, the vertex is re-keyed with
    its cheapest edge that passes, or leaves the heap until a collapse next to
    it; if the heap runs dry before the target, it is rebuilt from all live
    vertices, once per run of progress, so targets are met unless no valid
    collapse exists at all.

    Memory layout: the initial heap scores each edge once for both endpoints;
    position, quadric, both best keys and both partners (int32) of a vertex share
    one 128-byte row (saliency, read only by the blended key, lives apart); faces
    and refs are int32; vertices and faces are worked on in Morton order and mapped
    back. The per-collapse cost is memory latency, not heap sifts. The variants
    measured and dropped (lazy re-keying, a two-tier queue, a lazy increase-key,
    address-sorted batches) are in ``benchmarks/results/engine_experiments.md``.
    """
    workers = max(1, int(threads if threads is not None else job_threads()))
    schedule, trace = current()
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        return _collapse(
            vertices, faces, targets, weights, saliency, locked, alpha, mu, boundary_weight,
            flip_cos, wedges, workers, pool, progress, schedule, trace,
        )  # fmt: skip


def _collapse(vertices, faces, targets, weights, saliency, locked, alpha, mu, boundary_weight,
              flip_cos, wedges, workers, pool, progress, schedule,
              trace) -> list[EngineResult]:  # fmt: skip
    """:func:`collapse` with its thread pool (None for one thread)."""
    pos0 = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    n = len(pos0)
    faces_in = np.ascontiguousarray(faces).reshape(-1, 3)
    if faces_in.dtype.kind not in "iu":
        faces_in = faces_in.astype(np.int64)
    m = len(faces_in)
    if m and (int(faces_in.min()) < 0 or int(faces_in.max()) >= n):
        raise ValueError("face indices out of range of the vertices")
    lo, hi = bounding_box(pos0) if n else (np.zeros(3), np.zeros(3))
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    centre = 0.5 * (lo + hi)
    # Work on vertices and faces sorted along a space-filling curve, so that a
    # collapse's neighbourhood is close in memory; snapshots map back. int32
    # indices halve the traffic of faces and refs. Setup passes are fused: every
    # extra pass over a fresh large array costs memory bandwidth.
    order, inv, forder = spatial_order(pos0, faces_in, 10, lo, hi)
    rows, faces_w = gather(pos0, faces_in, order, inv, forder, centre, diag)
    pos = rows[:, 0:3]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)[order]
    sal = np.zeros(n) if saliency is None else np.asarray(saliency, dtype=np.float64)[order]
    blocked = np.zeros(n, dtype=bool) if locked is None else np.asarray(locked, dtype=bool)[order]
    face_alive = np.ones(m, dtype=bool)

    progress(0.0, "quadrics")
    # refs grow by appending each new vertex's fan: give them room.
    vstart, vcount, ref_face, ref_corner, used = build_refs(faces_w, face_alive, n, 2 * 3 * m)
    alive = vcount > 0  # the vertices some face uses
    if wedges is not None:
        wedge_w = np.asarray(wedges, dtype=np.int64).reshape(-1, 3)
        if wedge_w.shape != faces_in.shape:
            raise ValueError("wedges must have one id per face corner")
        wedge_w = np.ascontiguousarray(wedge_w[forder])
        seam = seam_flags(faces_w, wedge_w, n)
    else:
        wedge_w = np.zeros((1, 3), dtype=np.int64)
        seam = np.zeros(n, dtype=bool)
    has_seams = bool(seam.any())
    if not has_seams:
        seam = np.zeros(0, dtype=bool)
    Q = rows[:, 3:13]
    boundary = np.zeros(n, dtype=bool)
    nonmanifold = np.zeros(n, dtype=bool)
    bounds = ranges(n, workers)

    def quadrics(p):
        face_quadrics(
            pos, faces_w, w, float(boundary_weight), vstart, vcount, ref_face, Q, wedge_w,
            has_seams, boundary, nonmanifold, bounds[p], bounds[p + 1],
        )  # fmt: skip

    if pool is None:
        quadrics(0)
    else:
        list(pool.map(quadrics, range(workers)))
    blocked |= nonmanifold
    parent = np.arange(n, dtype=np.int64)

    # Key = cq·q + cs·s (001 Eq. 7 rearranged, see workers.simplify.guided.simplify_blended).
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
    refs = Refs(vstart, vcount, ref_face, ref_corner)
    kernel = Kernel(
        pos, Q, sal, seam, wedge_w, faces_w, face_alive, refs, alive, blocked, boundary,
        parent, bestkey, partner, key2, partner2, hpos, cq, cs, float(flip_cos), has_seams,
        schedule, trace,
    )  # fmt: skip
    # [heap size, live faces, refs used, collapses, mark tick, refs end]
    state = np.array([0, m, used, 0, n + 1, len(ref_face)], dtype=np.int64)
    H = np.empty((n + H0 + 1, 2), dtype=np.int64)

    results: list[EngineResult] = []
    ordered = sorted((int(t) for t in targets), reverse=True)
    for i, target in enumerate(ordered):
        target = max(int(target), 0)
        def report(x, i=i):
            progress((i + x) / len(ordered), f"level {i + 1}/{len(ordered)}")

        split = pool is not None and kernel.partitioned(state, H, target, workers, pool,
                                                        report)  # fmt: skip
        if pool is not None:
            trace.record(partitioned=split)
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
