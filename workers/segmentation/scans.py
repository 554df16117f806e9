"""Saliency-guided integration of registered range scans (002 Sec. 5.3).

Two registered scans P₁, P₂ (triangle meshes, each with a salient mask from the MRF
segmentation of :mod:`workers.segmentation.mrf`) are merged into one point set:

- **Overlap** (5.3.1): a point is in the overlap when its closest point in the other
  scan is nearer than ``Params.overlap`` · R, R the scans' mean edge length.
- **Non-salient overlap** (5.3.1): every overlap point P is shifted along its normal N
  towards its closest point P* by half the distance; around each shifted point of P₂
  a sphere of radius r = 1.5 R collects the shifted points (of both scans) inside it,
  and the mean of their *unshifted* positions is one integrated point.
- **Salient overlap** (5.3.2): point-to-point ICP moves P₂'s salient overlap points onto
  P₁ (starting from the given registration), then each moved point is averaged with its
  closest point of P₁.
- Everything outside the overlap is kept as it is; ``P_integrated = P_non-salient ∪
  P_salient``; further scans are folded in one at a time.

Readings and deviations:

- Normals are the scans' area-weighted vertex normals (the scans are meshes; the
  paper estimates point normals as Zhou et al. 2009 do).
- "Shifted along its normal towards P* by half of its distance" is read as half the
  offset's component along N (P + ½((P* − P)·N) N): moving half the full distance
  along N would overshoot whenever the offset is partly tangential.
- The sphere mean weighs the two scans equally (each scan's members are averaged,
  then the two means): a plain mean of the members leans towards the denser scan,
  which, misregistered, pulls the result off the surface
  (``benchmarks/results/scan_integration.md``).
- The paper gives no overlap threshold: ``Params.overlap`` = 3 R (registration errors
  of the order of the sampling resolution, plus noise, stay inside it).
- ICP: rigid point-to-point (Besl & McKay 1992), closest points by scipy's k-d tree,
  Kabsch/Umeyama SVD for each step, pairs farther than the overlap threshold dropped,
  at most ``icp_iterations`` steps or until the mean pair distance changes by less
  than 10⁻⁶ R. The transform is estimated on the salient overlap only and applied only
  to those points (local registration, as 5.3.2 says).
- The paper's ICP "repositions some points from P₁"; here the scan being added (P₂)
  is moved onto the integration so far (P₁), so that the first scan is the
  reference frame of the result (Fig. 24 takes one input scan as the ground truth)
  and folding in more scans never moves what is already integrated.
- The salient overlap is the overlap points that are salient in their own scan. The
  paper aligns the salient overlaps of both scans; here P₂'s salient overlap is
  aligned to the whole of P₁ (the two segmentations need not cover the same patch),
  and P₁'s salient overlap points that are nobody's closest point are kept as they
  are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from workers.geometry.curvature import vertex_normals
from workers.geometry.measures import mean_edge_length
from workers.mesh.export import export_points_ply, xyz_columns
from workers.segmentation.options import IntegrateSpec as Params


class IntegrationError(ValueError):
    """Scans that cannot be integrated (fewer than two, no overlap); says why."""


@dataclass(frozen=True)
class Scan:
    """One registered range scan: a triangle mesh, its salient mask and a per-vertex
    value carried into the result (the saliency)."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    salient: NDArray[np.bool_]
    saliency: NDArray[np.float64]


@dataclass(frozen=True)
class PointSet:
    """Integrated points with unit normals, saliency and salient flags."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    saliency: NDArray[np.float64]
    salient: NDArray[np.bool_]

    @staticmethod
    def of_scan(scan: Scan) -> PointSet:
        v = np.asarray(scan.vertices, dtype=np.float64)
        return PointSet(v, vertex_normals(v, np.asarray(scan.faces, dtype=np.int64)),
                        np.asarray(scan.saliency, dtype=np.float64),
                        np.asarray(scan.salient, dtype=bool))

    def take(self, idx) -> PointSet:
        return PointSet(self.points[idx], self.normals[idx], self.saliency[idx],
                        self.salient[idx])


def _unit(n: NDArray[np.float64]) -> NDArray[np.float64]:
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _concat(*sets: PointSet) -> PointSet:
    return PointSet(*(np.concatenate([getattr(s, k) for s in sets])
                      for k in ("points", "normals", "saliency", "salient")))


def rigid_fit(src: NDArray[np.float64], dst: NDArray[np.float64]):
    """Rotation R and translation t minimising Σ‖R src + t − dst‖² (Kabsch)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, cd - rot @ cs


def icp(src: NDArray[np.float64], dst: NDArray[np.float64], max_distance: float,
        iterations: int, tol: float = 0.0):
    """Rigid point-to-point ICP of ``src`` onto ``dst``: (R, t, moved src)."""
    tree = cKDTree(dst)
    rot, t = np.eye(3), np.zeros(3)
    moved = src.copy()
    previous = np.inf
    for _ in range(iterations):
        dist, idx = tree.query(moved, distance_upper_bound=max_distance, workers=-1)
        keep = np.isfinite(dist)
        if keep.sum() < 3:
            break
        step_r, step_t = rigid_fit(moved[keep], dst[idx[keep]])
        moved = moved @ step_r.T + step_t
        rot, t = step_r @ rot, step_r @ t + step_t
        err = float(dist[keep].mean())
        if abs(previous - err) <= tol:
            break
        previous = err
    return rot, t, moved


def integrate_pair(a: PointSet, b: PointSet, resolution: float,
                   params: Params | None = None, stats: dict | None = None) -> PointSet:
    """Integrate point set ``a`` (P₁) with ``b`` (P₂); see the module docstring.
    ``stats``, where given, receives the overlap's size on each side (``overlap``) and
    of its salient part (``salient_overlap``).

    Raises
    ------
    IntegrationError
        When no point of either set lies within the overlap threshold of the other.
    """
    p = params or Params()
    threshold = p.overlap * resolution
    tree_a, tree_b = cKDTree(a.points), cKDTree(b.points)
    da, ia = tree_b.query(a.points, workers=-1)  # a's closest points in b
    db, ib = tree_a.query(b.points, workers=-1)
    over_a, over_b = da < threshold, db < threshold
    if not over_a.any() or not over_b.any():
        raise IntegrationError(
            f"the scans do not overlap: no point lies within {threshold:.4g} "
            f"({p.overlap} mean edge lengths) of the other scan")
    parts = [a.take(~over_a), b.take(~over_b)]  # S₁, S₂: kept as they are
    if stats is not None:
        stats["overlap"] = [int(over_a.sum()), int(over_b.sum())]
        stats["salient_overlap"] = [int((over_a & a.salient).sum()),
                                    int((over_b & b.salient).sum())]

    # 5.3.1, non-salient overlap: shift along normals, sphere averaging.
    na, nb = over_a & ~a.salient, over_b & ~b.salient
    if na.any() and nb.any():
        def shifted(s: PointSet, mask, partner: PointSet, idx):
            off = partner.points[idx[mask]] - s.points[mask]
            along = np.einsum("ij,ij->i", off, s.normals[mask])
            return s.points[mask] + 0.5 * along[:, None] * s.normals[mask]

        moved = np.concatenate([shifted(a, na, b, ia), shifted(b, nb, a, ib)])
        group = _concat(a.take(na), b.take(nb))
        centres = moved[np.count_nonzero(na):]  # the shifted points of P₂
        members = cKDTree(moved).query_ball_point(centres, p.sphere * resolution,
                                                  workers=-1)
        lengths = np.array([len(m) for m in members])
        rows = np.repeat(np.arange(len(centres)), lengths)
        cols = np.concatenate(members).astype(np.int64)
        from_b = cols >= np.count_nonzero(na)

        def mean_of(values):
            # Each scan's members are averaged on their own and the two means then
            # weigh equally, so that the denser scan does not pull the point to itself.
            shape = (len(centres),) + values.shape[1:]
            means = []
            for side in (~from_b, from_b):
                total, count = np.zeros(shape), np.bincount(rows[side], minlength=len(centres))
                np.add.at(total, rows[side], values[cols[side]])
                means.append((total, count))
            (ta, ca), (tb, cb) = means
            wa = np.where(ca > 0, 0.5 / np.maximum(ca, 1), 0.0) * np.where(cb > 0, 1.0, 2.0)
            wb = np.where(cb > 0, 0.5 / np.maximum(cb, 1), 0.0) * np.where(ca > 0, 1.0, 2.0)
            expand = (-1,) + (1,) * (values.ndim - 1)
            return ta * wa.reshape(expand) + tb * wb.reshape(expand)

        parts.append(PointSet(mean_of(group.points), _unit(mean_of(group.normals)),
                              mean_of(group.saliency), np.zeros(len(centres), dtype=bool)))
    else:  # non-salient points with no non-salient partner stay as they are
        parts += [a.take(na), b.take(nb)]

    # 5.3.2, salient overlap: local ICP, then pairwise averaging.
    sa, sb = over_a & a.salient, over_b & b.salient
    if sa.any() and sb.any():
        # The salient points of P₂ are registered to all of P₁: the two scans'
        # salient regions need not coincide, and ICP between two patches of different
        # extents drifts along their boundaries.
        target = a
        _, _, moved = icp(b.points[sb], target.points, threshold, p.icp_iterations,
                          1e-6 * resolution)
        _, pair = cKDTree(target.points).query(moved, workers=-1)
        parts.append(PointSet(0.5 * (moved + target.points[pair]),
                              _unit(b.normals[sb] + target.normals[pair]),
                              0.5 * (b.saliency[sb] + target.saliency[pair]),
                              np.ones(len(moved), dtype=bool)))
        unpaired = np.zeros(len(a.points), dtype=bool)
        unpaired[np.flatnonzero(sa)] = True
        unpaired[pair] = False
        parts.append(a.take(unpaired))
    else:  # salient points with no salient partner stay as they are
        parts += [a.take(sa), b.take(sb)]
    return _concat(*parts)


def integrate(scans: list[Scan], params: Params | None = None,
              stats: list[dict] | None = None) -> PointSet:
    """Integrate two or more registered scans in order (002 Sec. 5.3). ``stats``, where
    given, receives one entry per scan folded in (:func:`integrate_pair`'s).

    Raises
    ------
    IntegrationError
        Fewer than two scans, or a scan that overlaps none of the points so far.
    """
    if len(scans) < 2:
        raise IntegrationError(f"scan integration needs two or more scans, got {len(scans)}")
    resolution = float(np.mean([mean_edge_length(s.vertices, s.faces) for s in scans]))
    merged = PointSet.of_scan(scans[0])
    for k, scan in enumerate(scans[1:], start=2):
        try:
            step: dict = {}
            merged = integrate_pair(merged, PointSet.of_scan(scan), resolution, params, step)
            if stats is not None:
                stats.append({"scan": k, **step})
        except IntegrationError as exc:
            raise IntegrationError(f"scan {k}: {exc}") from None
    return merged


def plain_average(scans: list[Scan], params: Params | None = None) -> PointSet:
    """Baseline: every overlap point averaged with its closest point in the other
    scan, no segmentation, no normals, no ICP; non-overlap points kept."""
    p = params or Params()
    resolution = float(np.mean([mean_edge_length(s.vertices, s.faces) for s in scans]))
    merged = PointSet.of_scan(scans[0])
    for scan in scans[1:]:
        b = PointSet.of_scan(scan)
        tree_b = cKDTree(b.points)
        da, ia = tree_b.query(merged.points, workers=-1)
        db, _ = cKDTree(merged.points).query(b.points, workers=-1)
        over_a, over_b = da < p.overlap * resolution, db < p.overlap * resolution
        avg = PointSet(0.5 * (merged.points[over_a] + b.points[ia[over_a]]),
                       _unit(merged.normals[over_a] + b.normals[ia[over_a]]),
                       0.5 * (merged.saliency[over_a] + b.saliency[ia[over_a]]),
                       merged.salient[over_a])
        merged = _concat(merged.take(~over_a), b.take(~over_b), avg)
    return merged


def write_ply(points: PointSet, path) -> None:
    """``integrated.ply``: binary PLY points with normals (nx, ny, nz), ``saliency`` and
    ``salient`` (0 / 1) per vertex."""
    export_points_ply({**xyz_columns(points.points, points.normals),
                       "saliency": (points.saliency, "<f4"), "salient": (points.salient, "u1")},
                      path)
