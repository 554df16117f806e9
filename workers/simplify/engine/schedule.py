"""Thread scheduling of the collapses: the serial heap, the sweeps, the partitioned pass.

:class:`Kernel` holds the working arrays and runs a level's collapses on them
in one of three ways (see :func:`workers.simplify.engine.collapse`, Notes):
from one global heap (:meth:`Kernel.serial`); in sweeps over vertex ranges in
curve order (:meth:`Kernel.sweeps`); or on several threads at once, one heap
per vertex range with the interface band locked (:meth:`Kernel.partitioned`).
:class:`Schedule` holds the thresholds that choose between them;
:func:`scheduling` changes them for the engine calls inside a ``with`` block and
says what the calls did (:class:`Trace`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field, replace

import numba as nb
import numpy as np

from workers.simplify.engine import heap, loop


@dataclass(frozen=True)
class Schedule:
    """Thresholds of the engine's schedule (measured defaults; see
    :func:`workers.simplify.engine.collapse`, Notes)."""

    #: The partitioned pass runs when it would remove at least this many faces
    #: (below, thread start-up and the interface band are not worth it); a level
    #: on one thread takes sweeps only when it removes at least this many too.
    parallel_min_faces: int = 50_000
    #: The partitioned pass compacts the refs first when fewer than this many free
    #: entries per live face are left (a run that fills its region compacts anyway).
    partition_free_refs: int = 3
    #: Each round of the partitioned pass collapses keys up to this factor above
    #: the cheapest key of all partitions.
    round_slack: float = 1.5
    #: Each sweep pass collapses, in curve order, the edges whose key is at most
    #: this quantile of the current best keys...
    sweep_quantile: float = 0.3
    #: ...until this share of a level's collapses is left to the exact greedy
    #: order (1 turns the sweeps off).
    greedy_share: float = 0.1
    #: Levels that start with fewer live faces take no sweeps: their working set
    #: is within a few times the cache, and the sweeps bought nothing there.
    sweep_min_faces: int = 500_000
    #: A pass that removes less than this share of what is left to sweep ends the
    #: sweeps.
    sweep_min_progress: float = 0.01
    #: The quantile is estimated from every this-many-th vertex.
    sweep_sample: int = 8


@dataclass
class Trace:
    """What the engine calls inside :func:`scheduling` did."""

    #: Per level that had a thread pool: whether the partitioned pass ran.
    partitioned: list[bool] = field(default_factory=list)
    #: Per sweep run (one vertex range in one pass): the faces it removed.
    swept: list[int] = field(default_factory=list)
    #: Per run of a sweep phase's first, free-collapse round (heap order up to key
    #: 0; see :meth:`Kernel.sweeps`): the faces it removed.
    freed: list[int] = field(default_factory=list)
    #: The enclosing block's trace, which records the same.
    outer: Trace | None = field(default=None, repr=False)

    def record(self, partitioned: bool | None = None, swept: list[int] | None = None,
               freed: list[int] | None = None) -> None:
        trace = self
        while trace is not None:
            if partitioned is not None:
                trace.partitioned.append(partitioned)
            trace.swept += swept or []
            trace.freed += freed or []
            trace = trace.outer


_CURRENT: ContextVar[tuple[Schedule, Trace | None]] = ContextVar(
    "engine_schedule", default=(Schedule(), None)
)


@contextmanager
def scheduling(**changes) -> Iterator[Trace]:
    """Run the engine calls inside the block with these :class:`Schedule` fields
    changed (on top of any enclosing block's), and trace what they did.

    For tests and benchmarks: e.g. ``scheduling(parallel_min_faces=1,
    sweep_min_faces=1)`` takes the partitioned pass and the sweeps on a small
    mesh, ``scheduling(greedy_share=1.0)`` turns the sweeps off. Yields the
    block's :class:`Trace`.
    """
    schedule, outer = _CURRENT.get()
    trace = Trace(outer=outer)
    token = _CURRENT.set((replace(schedule, **changes), trace))
    try:
        yield trace
    finally:
        _CURRENT.reset(token)


def current() -> tuple[Schedule, Trace]:
    """The schedule in force and the trace to record into (a fresh one outside
    :func:`scheduling`)."""
    schedule, trace = _CURRENT.get()
    return schedule, trace if trace is not None else Trace()


def ranges(n: int, parts: int) -> np.ndarray:
    """Bounds of ``parts`` near-equal vertex index ranges."""
    return np.linspace(0, n, parts + 1).astype(np.int64)


@nb.njit(cache=True)
def interface_band(faces, face_alive, bounds, n):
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


class Kernel:
    """The engine's working arrays, and the two ways of running collapses on them."""

    def __init__(self, pos, Q, sal, seam, wedge, faces, face_alive, refs, alive, blocked,
                 boundary, parent, bestkey, partner, key2, partner2, hpos, cq, cs, flip_cos,
                 has_seams, schedule, trace):  # fmt: skip
        self.schedule, self.trace = schedule, trace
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
        loop.rescore(
            vertices, self.pos, self.Q, self.sal, self.seam, self.faces, self.face_alive,
            r.start, r.count, r.face, self.alive, blocked, self.bestkey, self.partner,
            self.key2, self.partner2, self.cq, self.cs,
        )  # fmt: skip

    def heap_from_bests(self, H, vlo, vhi, blocked) -> int:
        return heap.heap_from_bests(self.alive, blocked, self.bestkey, self.partner, H, self.hpos,
                                vlo, vhi)  # fmt: skip

    def rebuild_heap(self, H, vlo, vhi, blocked=None) -> int:
        self.scored = True
        r = self.refs
        return loop.rebuild_heap(
            self.pos, self.Q, self.sal, self.seam, self.faces, self.face_alive, r.start, r.count,
            r.face, self.alive, self.blocked if blocked is None else blocked, self.bestkey,
            self.partner, self.key2, self.partner2, H, self.hpos, self.cq, self.cs, vlo, vhi,
        )  # fmt: skip

    def run(self, H, state, target, blocked=None, max_key=np.inf, mark=None, seen=None,
            sweep=None) -> int:
        """Collapses from the heap H, or with ``sweep=(vlo, vhi)`` one sweep of that
        vertex range up to ``max_key`` (see :func:`run`)."""
        vlo, vhi = sweep if sweep is not None else (0, 0)
        r = self.refs
        wv, ww = seen if seen is not None else (self.wv_seen, self.ww_seen)
        return loop.run(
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
            if code == loop.DONE:
                return
            if code == loop.REFS_FULL:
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
        """The sweep phase of a level (see :func:`workers.simplify.engine.collapse`,
        Notes), on the runs ``states`` / ``heaps`` over the vertex ranges ``bounds``
        (one thread per run from ``pool``, or None for one run). Each run's
        ``state[1]`` is its face budget. ``compacted(live_faces)`` compacts the refs and resets the
        runs' regions. Returns the live faces after it; every run's heap is then
        rebuilt from the current bests."""
        parts = len(states)
        if faces_left < self.schedule.sweep_min_faces:
            return faces_left
        sweep_stop = stop + int(self.schedule.greedy_share * (faces_left - stop))
        first = True
        while faces_left > sweep_stop:
            sample = slice(None, None, self.schedule.sweep_sample)
            live = self.alive[sample] & ~lock[sample] & (self.partner[sample] >= 0)
            keys = self.bestkey[sample][live]
            if keys.size == 0:
                break
            tau = float(np.quantile(keys, self.schedule.sweep_quantile))
            free = first and tau <= 0.0
            first = False
            share = -(-(faces_left - sweep_stop) // parts)
            for st in states:
                st[1] = share

            def one(p, tau=tau, free=free):
                if free:
                    # Free collapses abound (key 0: flat patches). The heaps take them
                    # first, one next to the other (a stack, in effect), where a sweep
                    # would meet them apart; the sweeps then start on the keys left.
                    return self.run(heaps[p], states[p], 0, lock, 0.0, marks[p], seens[p])
                return self.run(heaps[p], states[p], 0, lock, tau, marks[p], seens[p],
                                sweep=(bounds[p], bounds[p + 1]))  # fmt: skip

            codes = list(pool.map(one, range(parts))) if pool is not None else [one(0)]
            removed = [share - int(st[1]) for st in states]
            if free:
                self.trace.record(freed=removed)
            else:
                self.trace.record(swept=removed)
            done = sum(removed)
            faces_left -= done
            report(faces_left)
            if loop.REFS_FULL in codes:
                compacted(faces_left)
            elif not free and done < self.schedule.sweep_min_progress * share * parts:
                break
        for p in range(parts):
            states[p][0] = self.heap_from_bests(heaps[p], bounds[p], bounds[p + 1], lock)
        return faces_left

    def serial_sweeps(self, state, H, target: int, report) -> None:
        """The sweep phase on one thread, over all vertices, for a level that
        removes at least ``Schedule.parallel_min_faces`` faces (:meth:`sweeps` decides
        the rest); H is rebuilt after it if it ran."""
        start = int(state[1])
        if start - target < self.schedule.parallel_min_faces:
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
        """Most of the way to ``target`` on ``parts`` threads (see
        :func:`workers.simplify.engine.collapse`).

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
        if faces_left - target < self.schedule.parallel_min_faces:
            return False
        bounds = ranges(n, parts)
        band, ring, near_band = interface_band(self.faces, self.face_alive, bounds, n)
        stop = target + int(np.ceil(near_band * (1.0 - target / faces_left))) + 64
        if faces_left - stop < self.schedule.parallel_min_faces:
            return False
        lock = self.blocked | band
        ring_vertices = np.flatnonzero(ring)
        # Free refs are those after the last append (state[2]); compact if short.
        if len(self.refs.face) - int(state[2]) < self.schedule.partition_free_refs * faces_left:
            self.compact_refs(state, faces_left)
        heaps = [np.empty((bounds[p + 1] - bounds[p] + heap.H0 + 1, 2), dtype=np.int64)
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
                keybuf[0] = h[heap.H0, 0]
                tops.append(float(keybuf.view(np.float64)[0]) if st[0] > 0 else np.inf)
            lowest = min(tops)
            if not np.isfinite(lowest):
                break
            max_key = lowest * self.schedule.round_slack
            share = -(-(faces_left - stop) // parts)
            for st in states:
                st[1] = share

            def one(p, max_key=max_key):
                return self.run(heaps[p], states[p], 0, lock, max_key, marks[p], seens[p])

            codes = list(pool.map(one, range(parts)))
            faces_left -= sum(share - int(st[1]) for st in states)
            report((start - faces_left) / (start - target))
            if loop.REFS_FULL in codes:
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

