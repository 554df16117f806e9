"""Per-vertex features of the ``learned`` saliency method.

Every feature is computed by the project's own kernels on a mesh first put in its
canonical frame (:func:`canonical_frame`): rotated so that the caller's ``up`` is +Y
and ``front`` is +Z (glTF's convention, the one the eye-tracking data uses), centred
on its bounding box and scaled so the box's largest side is 2 (the data's 2×2×2
cube). So every feature is invariant to translation and uniform scale, and to a
rotation when ``up``/``front`` are rotated with the mesh.

Groups (names in :data:`FEATURE_NAMES`, order fixed: a model stores them):

- position: height ``y``, front/back ``z``, distance ``|x|`` from the symmetry plane
  x = 0, distance from the vertical axis and from the centre, and the area-weighted
  rank of y, z and |x| (the fraction of the surface below / behind / nearer the
  plane; robust to how a mesh is scaled along one axis).
- normal against the axes: n·up, n·front, |n·right|.
- curvature: signed mean curvature (Meyer et al. 2002, Eq. 8) times the scale, and
  its graph-smoothed value and |value| at several umbrella-smoothing scales.
- displacement: (p − smooth_k(p)) · n, the signed distance of each vertex from its
  graph-smoothed position at k = 1 … 64 umbrella iterations (bumps > 0, dents < 0),
  and its |value|.
- visibility from the renderer's view sphere (:func:`workers.render.views.sphere_views`):
  fraction of views that see the vertex, the same for the views in front of the
  object (z > 0) and above it (y > 0), and the mean frontal-ness max(0, n·d) over
  the views that see it.
- thickness: distance from the vertex along −n to the next surface (shape-diameter
  style, one Embree ray; 2 = nothing hit), and its graph-smoothed value.
- point neighbourhoods (:func:`point_features`, computable on points with normals, so
  the fixation sets that come without a mesh train them too): for k nearest
  neighbours (k scaled with the point count from :data:`NEIGHBOUR_COUNTS` at
  :data:`REFERENCE_POINTS` points, the data's sampling), the displacement
  (p − mean of the k neighbours) · n, the same over the distance to the k-th
  neighbour, and the normal variation 1 − mean |n · n_j|; and a point thickness: the
  distance along −n to the nearest of the largest neighbourhood's points that faces
  the other way (n · n_j < −0.5) and lies behind the tangent plane (capped at that
  neighbourhood's radius: it sees thin parts only).
- point-splat visibility (:func:`splat_visibility`, on points too): the view-sphere
  visibility group again, but each view's depth buffer is made by splatting the points
  (one pixel = the median distance to the :data:`SPLAT_NEIGHBOUR`-th neighbour) instead
  of ray casting the faces; a point counts as seen when no splat at its pixel is more
  than a slack in front of it (the slack grows with the point's own slope across a
  splat, so a tilted surface does not hide itself).

:func:`point_rows` gives a point set's full feature rows: the position and normal
groups as on a mesh (ranks by point count instead of area), the point-neighbourhood
and point-splat groups, and NaN for the groups that need a surface (curvature, graph
displacement, ray-cast visibility and thickness); the trees send NaN down a learned
branch.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from workers.geometry.connectivity import vertex_adjacency
from workers.geometry.curvature import mean_curvature, vertex_normals
from workers.geometry.measures import vertex_areas
from workers.geometry.proxy import laplacian_smooth

#: Umbrella-smoothing iterations of the displacement and curvature scales.
DISPLACEMENT_SCALES = (1, 2, 4, 8, 16, 32, 64)
CURVATURE_SCALES = (2, 8, 32)
#: Views of the visibility features and their square image size.
VISIBILITY_VIEWS = 32
VISIBILITY_PIXELS = 128
#: Neighbour counts of the point-neighbourhood features at :data:`REFERENCE_POINTS`
#: points (the fixation sets' 20,000); scaled with the number of points.
NEIGHBOUR_COUNTS = (8, 16, 32, 64, 128, 256)
REFERENCE_POINTS = 20_000
MAX_NEIGHBOURS = 512
_CHUNK = 2048
#: Point-splat visibility: views, the neighbour whose distance sets the pixel size,
#: the splat's half-width in pixels, the depth slack in pixels and the largest slope
#: (tan of the angle between normal and view) the slack grows with.
SPLAT_VIEWS = 64
SPLAT_NEIGHBOUR = 6
SPLAT_RADIUS = 1
SPLAT_SLACK = 1.0
SPLAT_MAX_TAN = 8.0
_SPLAT_MAX_PIXELS = 1024

FEATURE_NAMES: tuple[str, ...] = (
    "y", "z", "abs_x", "radial", "centre_dist", "rank_y", "rank_z", "rank_abs_x",
    "n_up", "n_front", "abs_n_right",
    "H",
    *(f"H_s{k}" for k in CURVATURE_SCALES),
    *(f"absH_s{k}" for k in CURVATURE_SCALES),
    *(f"disp_{k}" for k in DISPLACEMENT_SCALES),
    *(f"absdisp_{k}" for k in DISPLACEMENT_SCALES),
    "vis_all", "vis_front", "vis_top", "frontalness",
    "thickness", "thickness_s8",
    *(f"{kind}_{k}" for k in NEIGHBOUR_COUNTS
      for kind in ("knn_disp", "knn_disp_rel", "knn_normal_var")),
    "knn_thickness", "pvis_all", "pvis_front", "pvis_top", "pfrontalness",
)
#: Columns a point set without faces has (the rest are NaN in :func:`point_rows`).
POINT_COLUMNS: tuple[int, ...] = (*range(11), *range(FEATURE_NAMES.index("thickness_s8") + 1,
                                                     len(FEATURE_NAMES)))


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    n = np.linalg.norm(v)
    if not n > 0:
        raise ValueError("axis vectors must be non-zero")
    return v / n


def axes_rotation(up: ArrayLike, front: ArrayLike) -> NDArray[np.float64]:
    """The rotation whose rows are (right, up, front): ``v @ R.T`` is in the canonical
    frame. ``front`` is made orthogonal to ``up`` (Gram–Schmidt); ``right = up × front``
    (so +Y up, +Z front gives the identity)."""
    u = _unit(np.asarray(up, dtype=np.float64))
    f = np.asarray(front, dtype=np.float64)
    f = f - (f @ u) * u
    f = _unit(f) if np.linalg.norm(f) > 1e-9 else None
    if f is None:
        raise ValueError("front must not be parallel to up")
    r = np.cross(u, f)
    return np.stack([r, u, f])


def canonical_frame(vertices: ArrayLike, up: ArrayLike, front: ArrayLike) -> NDArray[np.float64]:
    """Vertices rotated to (right, up, front), centred on their bounding box and
    scaled so its largest side is 2."""
    q = np.asarray(vertices, dtype=np.float64) @ axes_rotation(up, front).T
    lo, hi = q.min(axis=0), q.max(axis=0)
    half = 0.5 * float((hi - lo).max())
    if not half > 0:
        raise ValueError("all vertices are at one point")
    return (q - 0.5 * (lo + hi)) / half


def _area_rank(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Fraction of the total weight at values below each value (mid-point for ties)."""
    order = np.argsort(values, kind="stable")
    w = weights[order]
    cum = np.cumsum(w) - 0.5 * w
    out = np.empty(len(values))
    out[order] = cum / max(float(w.sum()), 1e-300)
    return out


def _visibility(v: NDArray[np.float64], f: NDArray[np.int64], normals: NDArray[np.float64]):
    import trimesh

    from workers.render.raycast import Renderer
    from workers.render.views import sphere_views, view_basis

    mesh = trimesh.Trimesh(v, f, process=False)
    renderer = Renderer(mesh, up="y")
    n = len(v)
    seen_all = np.zeros(n)
    seen_front = np.zeros(n)
    seen_top = np.zeros(n)
    frontal = np.zeros(n)
    views = sphere_views(VISIBILITY_VIEWS)
    w_front = w_top = 0
    for az, el in views:
        cam = renderer.camera(az, el, VISIBILITY_PIXELS, VISIBILITY_PIXELS)
        seen = renderer.visible_vertices(renderer.cast(cam)).astype(np.float64)
        pos = view_basis(az, el, "y")[0]
        seen_all += seen
        frontal += seen * np.clip(normals @ pos, 0.0, 1.0)
        if pos[2] > 0:
            seen_front += seen
            w_front += 1
        if pos[1] > 0:
            seen_top += seen
            w_top += 1
    frontalness = np.divide(frontal, seen_all, out=np.zeros(n), where=seen_all > 0)
    return (seen_all / len(views), seen_front / max(w_front, 1), seen_top / max(w_top, 1),
            frontalness, renderer)


def _thickness(renderer, v: NDArray[np.float64], normals: NDArray[np.float64]) -> NDArray:
    """Distance along −n to the next surface (canonical units; 2 when nothing is hit)."""
    d = renderer.ray_distances(v - 1e-4 * normals, -normals)
    return np.where(np.isfinite(d), np.minimum(d, 2.0), 2.0)


def neighbour_counts(n: int) -> list[int]:
    """The k of each :data:`NEIGHBOUR_COUNTS` entry for ``n`` points (at least 3,
    at most n − 1 and :data:`MAX_NEIGHBOURS`: above 40,000 points, which only a map
    computed without the default proxy sees, the largest scales stop growing and
    cover less of the surface than in training)."""
    return [min(max(3, int(round(k * n / REFERENCE_POINTS))), n - 1, MAX_NEIGHBOURS)
            for k in NEIGHBOUR_COUNTS]


def point_features(v: NDArray[np.float64], normals: NDArray[np.float64]) -> list[NDArray]:
    """The point-neighbourhood columns of points ``v`` (canonical frame) with unit
    ``normals``, in :data:`FEATURE_NAMES` order."""
    from scipy.spatial import cKDTree

    from workers.config import job_threads

    n = len(v)
    if n < 4:
        return [np.zeros(n) for _ in range(3 * len(NEIGHBOUR_COUNTS) + 1)]
    ks = neighbour_counts(n)
    tree = cKDTree(v)
    cols = [np.empty(n) for _ in range(3 * len(ks) + 1)]
    # Rows in chunks, so the (rows × k × 3) neighbour arrays stay small; each row's
    # values do not depend on the chunking.
    for lo in range(0, n, _CHUNK):
        hi = min(n, lo + _CHUNK)
        # The job's threads split the queries; the neighbours are exact whatever the count.
        dist, idx = tree.query(v[lo:hi], k=max(ks) + 1, workers=job_threads())
        vc, nc = v[lo:hi], normals[lo:hi]
        nbr = idx[:, 1:]
        # Per neighbour: its position along the row's normal, and the normals' dot.
        along = np.einsum("ikc,ic->ik", v[nbr], nc)
        dots = np.einsum("ikc,ic->ik", normals[nbr], nc)
        own = (vc * nc).sum(axis=1)
        mean_along = np.cumsum(along, axis=1)
        mean_abs_dot = np.cumsum(np.abs(dots), axis=1)
        for j, k in enumerate(ks):
            d = own - mean_along[:, k - 1] / k
            cols[3 * j][lo:hi] = d
            cols[3 * j + 1][lo:hi] = d / (dist[:, k] + 1e-12)
            cols[3 * j + 2][lo:hi] = 1.0 - mean_abs_dot[:, k - 1] / k
        # Thickness: the nearest opposite-facing neighbour behind the tangent plane,
        # measured along -n; the largest neighbourhood's radius when there is none.
        depth = own[:, None] - along
        opposite = (dots < -0.5) & (depth > 0)
        cols[-1][lo:hi] = np.minimum(np.where(opposite, depth, np.inf).min(axis=1), dist[:, -1])
    return cols


@nb.njit(cache=True)
def _splat_seen(v, normals, dirs, rights, ups, pixel, size, radius, slack, max_tan):
    """``(n, views)`` bool: point i faces view j's camera (``dirs[j]`` points from the
    centre to it) and is no deeper than ``slack`` pixels behind the front-most splat at
    its pixel. Every point is splatted as a small piece of its tangent plane (a surfel)
    over the (2·radius + 1)² pixels around its own, its depth at each pixel centre
    following the plane (slope clamped at grazing angles)."""
    n, m = v.shape[0], dirs.shape[0]
    seen = np.zeros((n, m), dtype=np.bool_)
    half = size / 2.0
    buf = np.empty((size, size))
    xs = np.empty(n)
    ys = np.empty(n)
    depth = np.empty(n)
    for j in range(m):
        buf[:, :] = -np.inf
        for i in range(n):
            x = (v[i, 0] * rights[j, 0] + v[i, 1] * rights[j, 1] + v[i, 2] * rights[j, 2]) / pixel
            y = (v[i, 0] * ups[j, 0] + v[i, 1] * ups[j, 1] + v[i, 2] * ups[j, 2]) / pixel
            z = (v[i, 0] * dirs[j, 0] + v[i, 1] * dirs[j, 1] + v[i, 2] * dirs[j, 2]) / pixel
            xs[i], ys[i], depth[i] = x + half, y + half, z
            c = np.int64(np.floor(x + half))
            r = np.int64(np.floor(y + half))
            for rr in range(max(0, r - radius), min(size, r + radius + 1)):
                for cc in range(max(0, c - radius), min(size, c + radius + 1)):
                    if z > buf[rr, cc]:
                        buf[rr, cc] = z
        for i in range(n):
            facing = (normals[i, 0] * dirs[j, 0] + normals[i, 1] * dirs[j, 1]
                      + normals[i, 2] * dirs[j, 2])
            if facing <= 0:
                continue
            c = min(size - 1, max(0, np.int64(np.floor(xs[i]))))
            r = min(size - 1, max(0, np.int64(np.floor(ys[i]))))
            # The point's own surface rises by up to (radius + 1) · tan(angle) pixels
            # across a splat: that much is not occlusion.
            tan = min(np.sqrt(max(0.0, 1.0 - facing * facing)) / facing, max_tan)
            if depth[i] >= buf[r, c] - slack - (radius + 1) * tan:
                seen[i, j] = True
    return seen


def splat_visibility(v: NDArray[np.float64], normals: NDArray[np.float64]) -> list[NDArray]:
    """Visibility of points ``v`` (canonical frame) with unit ``normals`` from
    :data:`SPLAT_VIEWS` orthographic views of the view sphere
    (:func:`workers.render.views.sphere_views`), by a point-splat depth buffer instead
    of ray casting, so it needs no faces: the fraction of views that see a point, the
    same for the views in front (z > 0) and above (y > 0), and the mean max(0, n·d)
    over the views that see it. The pixel is the median distance to the
    :data:`SPLAT_NEIGHBOUR`-th neighbour (so the splats close the gaps between points
    whatever their count)."""
    from scipy.spatial import cKDTree

    from workers.config import job_threads
    from workers.render.views import sphere_views, view_basis

    n = len(v)
    if n <= SPLAT_NEIGHBOUR:
        return [np.ones(n), np.ones(n), np.ones(n), np.ones(n)]
    dist = cKDTree(v).query(v, k=SPLAT_NEIGHBOUR + 1, workers=job_threads())[0][:, -1]
    extent = float(np.linalg.norm(v, axis=1).max())
    pixel = max(float(np.median(dist)), 2.0 * extent / _SPLAT_MAX_PIXELS, 1e-9)
    size = int(np.ceil(2.0 * extent / pixel)) + 2
    basis = [view_basis(az, el, "y") for az, el in sphere_views(SPLAT_VIEWS)]
    dirs, rights, ups = (np.ascontiguousarray([b[i] for b in basis]) for i in range(3))
    seen = _splat_seen(np.ascontiguousarray(v), np.ascontiguousarray(normals), dirs, rights,
                       ups, pixel, size, SPLAT_RADIUS, SPLAT_SLACK, SPLAT_MAX_TAN)
    seen = seen.astype(np.float64)
    front, top = dirs[:, 2] > 0, dirs[:, 1] > 0
    count = seen.sum(axis=1)
    frontal = (seen * np.clip(normals @ dirs.T, 0.0, 1.0)).sum(axis=1)
    return [count / len(dirs), seen[:, front].mean(axis=1), seen[:, top].mean(axis=1),
            np.divide(frontal, count, out=np.zeros(n), where=count > 0)]


def _position_normal(v: NDArray[np.float64], normals: NDArray[np.float64],
                     weights: NDArray[np.float64]) -> list[NDArray]:
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return [y, z, np.abs(x), np.hypot(x, z), np.linalg.norm(v, axis=1),
            _area_rank(y, weights), _area_rank(z, weights), _area_rank(np.abs(x), weights),
            normals[:, 1], normals[:, 2], np.abs(normals[:, 0])]


def point_rows(points: ArrayLike, normals: ArrayLike, up: ArrayLike = (0, 1, 0),
               front: ArrayLike = (0, 0, 1)) -> NDArray[np.float32]:
    """The ``(n, len(FEATURE_NAMES))`` rows of a point set with normals (no faces):
    the :data:`POINT_COLUMNS` computed, NaN elsewhere. Ranks weigh every point
    equally (a point has no area)."""
    rot = axes_rotation(up, front)
    v = canonical_frame(points, up, front)
    nrm = np.asarray(normals, dtype=np.float64) @ rot.T
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    out = np.full((len(v), len(FEATURE_NAMES)), np.nan, dtype=np.float32)
    cols = (_position_normal(v, nrm, np.ones(len(v))) + point_features(v, nrm)
            + splat_visibility(v, nrm))
    out[:, list(POINT_COLUMNS)] = np.stack(cols, axis=1)
    return out


def vertex_features(
    vertices: ArrayLike, faces: ArrayLike, up: ArrayLike = (0, 1, 0),
    front: ArrayLike = (0, 0, 1),
) -> NDArray[np.float32]:
    """The ``(n, len(FEATURE_NAMES))`` float32 feature matrix of a triangle mesh whose
    vertices are all referenced (the caller restricts to referenced vertices)."""
    f = np.asarray(faces, dtype=np.int64)
    v = canonical_frame(vertices, up, front)
    n = len(v)
    normals = vertex_normals(v, f)
    area = vertex_areas(v, f)
    adjacency: sp.csr_matrix = vertex_adjacency(f, n)

    cols: list[NDArray[np.float64]] = _position_normal(v, normals, area)

    h = mean_curvature(v, f)
    # Clip the rare huge values of sliver triangles so smoothing does not spread them.
    lim = float(np.quantile(np.abs(h), 0.99)) if n else 0.0
    h = np.clip(h, -lim, lim) if lim > 0 else h
    cols.append(h)
    hs, prev, done = {}, h, 0
    for k in CURVATURE_SCALES:
        prev = laplacian_smooth(prev, adjacency, k - done)
        hs[k], done = prev, k
    cols += [hs[k] for k in CURVATURE_SCALES]
    cols += [np.abs(hs[k]) for k in CURVATURE_SCALES]

    disp, cur, done = [], v.copy(), 0
    for k in DISPLACEMENT_SCALES:
        cur = np.stack([laplacian_smooth(cur[:, c], adjacency, k - done) for c in range(3)],
                       axis=1)
        done = k
        disp.append(((v - cur) * normals).sum(axis=1))
    cols += disp
    cols += [np.abs(d) for d in disp]

    vis_all, vis_front, vis_top, frontalness, renderer = _visibility(v, f, normals)
    cols += [vis_all, vis_front, vis_top, frontalness]
    thick = _thickness(renderer, v, normals)
    cols += [thick, laplacian_smooth(thick, adjacency, 8)]
    cols += point_features(v, normals)
    cols += splat_visibility(v, normals)
    out = np.stack(cols, axis=1).astype(np.float32)
    assert out.shape[1] == len(FEATURE_NAMES)
    return out


__all__ = ["FEATURE_NAMES", "NEIGHBOUR_COUNTS", "POINT_COLUMNS", "axes_rotation",
           "canonical_frame", "neighbour_counts", "point_features", "point_rows",
           "vertex_features"]
