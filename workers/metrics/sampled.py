"""The sampled LOD error report: the dense report's values estimated from a subset.

The dense report (:func:`workers.metrics.report.error_report` with ``exact``) measures,
in each direction, the distance from every vertex of one surface plus ``count`` area-
uniform points of its faces to the other surface, and reports their max, mean and RMS.
That is a mean over two *strata*: the ``nV`` vertices (weight ``nV / (nV + count)``)
and the area points (weight ``count / (nV + count)``). This module estimates the same
means by stratified random sampling (vertices without replacement, area points
independently), in rounds that double the measured points, until every estimated mean
and RMS has a 95 % confidence half-width within ``rel_tol`` of its value, or every
point of the dense report has been measured.

Estimators (Cochran, *Sampling Techniques*, 3rd ed., 1977: Sec. 5.3 stratified mean
and its variance with the finite-population correction; Sec. 6.4 the ratio estimate,
used for the salient region, whose size is itself estimated):

- mean: ``Σ_h w_h x̄_h``, variance ``Σ_h w_h² s_h² / m_h (1 − m_h / N_h)``;
- RMS: the square root of the stratified mean of ``d²``; half-width by the delta
  method, ``h(d²) / (2 RMS)``;
- salient region (original → LOD, the points whose interpolated saliency is at or
  above the threshold): the ratio of the stratified means of ``d·k`` and ``k``
  (``k`` the indicator), variance from the residuals ``(d − R) k``;
- max: the largest measured distance, refined at the vertices of the faces around
  the 64 farthest measured points (the maximum of a distance over a triangle mesh
  tends to sit at a vertex; a sample near a spike leads to it); a lower bound of the
  true max, as the dense report's is. Its ``confidence`` is the gap between the
  largest and the 10th largest *sampled* distance: the 10th largest of ``m`` points
  estimates the largest of ``m / 10``, so the gap says how much the sampled max grew
  with the last factor of ten in samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from workers.metrics.distance import AreaSampler, SurfaceDistance, used_vertices

#: Stop when every mean's and RMS's 95 % half-width is within this fraction of it.
REL_TOL = 0.03
#: Points measured per direction in the first round (doubled every round).
FIRST_ROUND = 16_384
#: At least this many points of a stratum (and of the salient region) before its
#: variance is trusted.
MIN_STRATUM = 64
Z95 = 1.959963984540054
#: The max's confidence: the gap between the largest and this-th largest distance.
MAX_GAP_RANK = 10
#: The max is refined around this many farthest measured points, at the vertices of
#: this many faces nearest each.
REFINE_TOP = 64
REFINE_FACES = 16


@dataclass
class Estimate:
    forward: dict
    backward: dict
    region: dict | None
    confidence: dict
    measured: list[int]
    rounds: int


class _Direction:
    """The points of one surface measured against the other, by stratum."""

    def __init__(self, src: trimesh.Trimesh, count: int, rng: np.random.Generator,
                 saliency: np.ndarray | None = None):
        faces = np.asarray(src.faces, dtype=np.int64)
        self.vertices = np.asarray(src.vertices, dtype=np.float64)
        self.used = used_vertices(faces, len(self.vertices))
        self.order = rng.permutation(len(self.used))
        self.n_v, self.count = len(self.used), int(count)
        total = self.n_v + self.count
        self.w = (self.n_v / total, self.count / total) if total else (0.0, 0.0)
        self.sampler = AreaSampler(src)
        self.faces = faces
        self.rng = rng
        self.saliency = None if saliency is None else np.asarray(saliency, dtype=np.float64)
        self.d = ([], [])
        self.s = ([], [])
        self.taken_v = 0
        self.taken_a = 0
        self.top_d = np.zeros(0)
        self.top_p = np.zeros((0, 3))

    @property
    def complete(self) -> bool:
        return self.taken_v >= self.n_v and self.taken_a >= self.count

    def draw(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """About ``m`` more points, split between the strata by weight (each stratum
        at least :data:`MIN_STRATUM` while it lasts); returns (points, stratum)."""
        m_v = min(self.n_v - self.taken_v, max(int(round(m * self.w[0])), MIN_STRATUM))
        m_a = min(self.count - self.taken_a, max(m - m_v, MIN_STRATUM))
        ids = self.used[self.order[self.taken_v:self.taken_v + m_v]]
        pts_a, face, bary = self.sampler(m_a, self.rng)
        self.taken_v += m_v
        self.taken_a += m_a
        if self.saliency is not None:
            s = self.saliency
            self.s[0].append(s[ids])
            self.s[1].append(np.einsum("ij,ij->i", bary, s[self.faces[face]]))
        return np.vstack([self.vertices[ids], pts_a]), np.repeat([0, 1], [m_v, m_a])

    def add(self, d: np.ndarray, stratum: np.ndarray, points: np.ndarray) -> None:
        self.d[0].append(d[stratum == 0])
        self.d[1].append(d[stratum == 1])
        # the farthest points so far, for refine_max
        top = np.argsort(d)[-REFINE_TOP:]
        self.top_d = np.concatenate([self.top_d, d[top]])
        self.top_p = np.vstack([self.top_p, points[top]])
        keep = np.argsort(self.top_d)[-REFINE_TOP:]
        self.top_d, self.top_p = self.top_d[keep], self.top_p[keep]

    def refine_max(self, own: SurfaceDistance, other: SurfaceDistance, scale: float) -> float:
        """The largest distance over the measured points and over the vertices of this
        surface's faces nearest to the :data:`REFINE_TOP` farthest measured points
        (their :data:`REFINE_FACES` nearest, by ``own``'s proxies): the maximum of
        a distance field over a surface tends to sit at a vertex, and a sample
        near a spike finds it."""
        if not len(self.top_p):
            return 0.0
        faces = own.faces_near(self.top_p, REFINE_FACES)
        ids = np.unique(self.faces[faces].ravel())
        d = other(self.vertices[ids]) / scale
        return float(max(self.top_d.max(), d.max()))

    def strata(self) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
        d = [np.concatenate(x) if x else np.zeros(0) for x in self.d]
        s = None if self.saliency is None else [np.concatenate(x) for x in self.s]
        return d, s

    def fpc(self) -> tuple[float, float]:
        """Finite-population corrections of the two strata (the area stratum is
        drawn with replacement: none)."""
        return (1.0 - self.taken_v / self.n_v if self.n_v else 0.0), 1.0


def _stratified(xs: list[np.ndarray], w, fpc) -> tuple[float, float]:
    """Stratified mean of the values ``xs`` (one array per stratum) and its variance."""
    mean, var = 0.0, 0.0
    for x, wh, f in zip(xs, w, fpc, strict=True):
        if wh == 0 or not len(x):
            continue
        mean += wh * float(x.mean())
        if len(x) > 1:
            var += wh * wh * float(x.var(ddof=1)) / len(x) * f
    return mean, var


def _summary(xs: list[np.ndarray], w, fpc) -> tuple[dict, dict]:
    """(values, half-widths) of max, mean, RMS."""
    allv = np.concatenate(xs)
    if not len(allv):
        return {"max": 0.0, "mean": 0.0, "rms": 0.0}, {"max": 0.0, "mean": 0.0, "rms": 0.0}
    mean, var = _stratified(xs, w, fpc)
    ms, var_ms = _stratified([x * x for x in xs], w, fpc)
    rms = float(np.sqrt(max(ms, 0.0)))
    values = {"max": float(allv.max()), "mean": mean, "rms": rms}
    half = {"max": _max_gap(allv), "mean": Z95 * float(np.sqrt(var)),
            "rms": Z95 * float(np.sqrt(var_ms)) / (2 * rms) if rms > 0 else 0.0}
    return values, half


def _max_gap(d: np.ndarray) -> float:
    if len(d) < MAX_GAP_RANK:
        return float(d.max() - d.min()) if len(d) else 0.0
    top = np.partition(d, len(d) - MAX_GAP_RANK)[len(d) - MAX_GAP_RANK:]
    return float(top.max() - top.min())


def _region(ds, ss, threshold, w, fpc) -> tuple[dict, dict, int]:
    """Ratio estimates of the salient region's mean and RMS, their half-widths, and
    the number of measured points in it."""
    keep = [s >= threshold for s in ss]
    n = int(sum(k.sum() for k in keep))
    p, _ = _stratified([k.astype(np.float64) for k in keep], w, fpc)
    inside = np.concatenate([d[k] for d, k in zip(ds, keep, strict=True)])
    if n == 0 or p <= 0:
        zero = {"max": 0.0, "mean": 0.0, "rms": 0.0}
        return zero, dict(zero), n
    values, half = {"max": float(inside.max())}, {"max": _max_gap(inside)}
    for name, xs in (("mean", ds), ("ms", [d * d for d in ds])):
        num, _ = _stratified([x * k for x, k in zip(xs, keep, strict=True)], w, fpc)
        r = num / p
        _, var = _stratified([(x - r) * k for x, k in zip(xs, keep, strict=True)], w, fpc)
        h = Z95 * float(np.sqrt(var)) / p
        if name == "mean":
            values["mean"], half["mean"] = r, h
        else:
            rms = float(np.sqrt(max(r, 0.0)))
            values["rms"], half["rms"] = rms, h / (2 * rms) if rms > 0 else 0.0
    return values, half, n


def _converged(values: dict, half: dict, rel_tol: float) -> bool:
    return all(half[k] <= rel_tol * values[k] for k in ("mean", "rms"))


def estimate_directions(original: trimesh.Trimesh, saliency: np.ndarray | None,
                        lod: trimesh.Trimesh, count: int, seed: int, scale: float,
                        salient_fraction: float, rel_tol: float = REL_TOL) -> Estimate:
    """The sampled estimate of the dense report's one-sided values and salient region
    (the points at or above the (1 − ``salient_fraction``) quantile of the map over
    the used vertices; every distance divided by ``scale``); see the module's notes."""
    rng = np.random.default_rng(seed)
    fwd = _Direction(original, count, rng, saliency)
    bwd = _Direction(lod, count, rng)
    threshold = np.inf
    if saliency is not None and fwd.n_v:
        threshold = float(np.quantile(np.asarray(saliency, float)[fwd.used],
                                      1.0 - salient_fraction))
    to_lod, to_original = SurfaceDistance(lod), SurfaceDistance(original)
    m, rounds = FIRST_ROUND, 0
    todo = [(fwd, to_lod), (bwd, to_original)]
    while todo:
        rounds += 1
        for direction, dist in todo:
            pts, stratum = direction.draw(m)
            direction.add(dist(pts) / scale, stratum, pts)
        d_f, s_f = fwd.strata()
        f_val, f_half = _summary(d_f, fwd.w, fwd.fpc())
        b_val, b_half = _summary(bwd.strata()[0], bwd.w, bwd.fpc())
        region = r_half = None
        n_region = 0
        if s_f is not None:
            region, r_half, n_region = _region(d_f, s_f, threshold, fwd.w, fwd.fpc())
        fwd_done = fwd.complete or (_converged(f_val, f_half, rel_tol) and (
            region is None or (n_region >= MIN_STRATUM and _converged(region, r_half, rel_tol))))
        bwd_done = bwd.complete or _converged(b_val, b_half, rel_tol)
        todo = [(d, s) for d, s, done in ((fwd, to_lod, fwd_done), (bwd, to_original, bwd_done))
                if not done]
        m *= 2
    f_val["max"] = max(f_val["max"], fwd.refine_max(to_original, to_lod, scale))
    b_val["max"] = max(b_val["max"], bwd.refine_max(to_lod, to_original, scale))
    confidence = {"level": 0.95, "rel_tol": rel_tol, "original_to_lod": f_half,
                  "lod_to_original": b_half}
    region_out = None
    if region is not None:
        region_out = {**region, "samples": n_region, "threshold": threshold}
        confidence["salient_region"] = r_half
    return Estimate(forward=f_val, backward=b_val, region=region_out, confidence=confidence,
                    measured=[fwd.taken_v + fwd.taken_a, bwd.taken_v + bwd.taken_a],
                    rounds=rounds)
