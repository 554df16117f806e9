"""Multi-scale local height-map descriptor with Zernike-moment magnitudes.

The descriptor of Maximo, Patro, Varshney, Farias (Graphical Models 2011) in the
multi-scale form of Wu, Shen, Zhu, Liu (Graphical Models 2013, Sec. 4.1, Eq. 3–4):

1. At a vertex v with unit normal n, take the tangent plane with the principal
   directions (e1, e2) as axes (:func:`principal_frames`).
2. Over the square [−r, r]² of that plane lay a 16 × 16 grid; cells whose centre lies
   outside the radius r are discarded (208 cells remain for a 16 × 16 grid).
3. Each cell's value is the height of the surface above the plane, measured along the
   ray through the cell centre perpendicular to the plane (:func:`height_maps`, a
   triangle rasteriser equal to ray casting; :func:`height_maps_raycast` casts the
   rays with Embree and is the reference).
4. The height map (in units of r) is expanded in the Zernike basis of the unit disk;
   the moment magnitudes |Z_nm| are invariant to rotations in the plane
   (:func:`zernike_basis`, :func:`zernike_magnitudes`).
5. The magnitudes at the scales r ∈ {2l, 3l, 4l}, l = 0.5% of the bounding-box
   diagonal, are concatenated (003 Eq. 3); descriptors are compared with the Euclidean
   distance (003 Eq. 2, 4). :func:`height_descriptor` runs the whole chain.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from workers.geometry.curvature import vertex_normals
from workers.geometry.measures import bounding_box_diagonal, mean_edge_length
from workers.parallel import over_ranges

#: Zernike order used by default: every moment with n ≤ 8 (25 magnitudes per scale).
DEFAULT_ORDER = 8
#: Grid cells along each side of the height map (Wu et al. 2013, Sec. 4.1: 16 × 16).
DEFAULT_GRID = 16
# Largest number of cells of the spatial hash (memory guard for tiny radii).
_MAX_HASH_CELLS = 8_000_000


# --------------------------------------------------------------------------- frames


@nb.njit(cache=True)
def _hash_points(points, lo, h, dims):
    """Counting sort of points into cubic cells: (start offsets, point order)."""
    n = points.shape[0]
    ncell = dims[0] * dims[1] * dims[2]
    key = np.empty(n, np.int64)
    for i in range(n):
        cx = min(max(int((points[i, 0] - lo[0]) / h), 0), dims[0] - 1)
        cy = min(max(int((points[i, 1] - lo[1]) / h), 0), dims[1] - 1)
        cz = min(max(int((points[i, 2] - lo[2]) / h), 0), dims[2] - 1)
        key[i] = (cx * dims[1] + cy) * dims[2] + cz
    start = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        start[key[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return start, order


def _hash_frame(points: NDArray[np.float64], h: float):
    lo = points.min(axis=0)
    span = points.max(axis=0) - lo
    h = max(h, 1e-12 * float(span.max()) + 1e-300)
    dims = np.maximum(np.ceil(span / h).astype(np.int64), 1)
    while int(np.prod(dims)) > _MAX_HASH_CELLS:
        h *= 1.25
        dims = np.maximum(np.ceil(span / h).astype(np.int64), 1)
    return lo, float(h), dims


@nb.njit(cache=True)
def _tangent_basis(nx, ny, nz):
    """An arbitrary unit vector orthogonal to (nx, ny, nz)."""
    ax, ay, az = abs(nx), abs(ny), abs(nz)
    # Cross with the coordinate axis least aligned with n.
    if ax <= ay and ax <= az:
        tx, ty, tz = 0.0, -nz, ny
    elif ay <= az:
        tx, ty, tz = nz, 0.0, -nx
    else:
        tx, ty, tz = -ny, nx, 0.0
    s = math.sqrt(tx * tx + ty * ty + tz * tz)
    return tx / s, ty / s, tz / s


@nb.njit(cache=True, nogil=True)
def _principal_frame_rows(points, normals, centres, cnormals, radius, lo, h, dims, start, order,
                          e1, e2, first, last):  # fmt: skip
    r2 = radius * radius
    for i in range(first, last):
        nx, ny, nz = cnormals[i, 0], cnormals[i, 1], cnormals[i, 2]
        if nx * nx + ny * ny + nz * nz < 0.5:
            continue
        tx, ty, tz = _tangent_basis(nx, ny, nz)
        bx, by, bz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        cx0 = int((centres[i, 0] - radius - lo[0]) / h)
        cy0 = int((centres[i, 1] - radius - lo[1]) / h)
        cz0 = int((centres[i, 2] - radius - lo[2]) / h)
        cx1 = int((centres[i, 0] + radius - lo[0]) / h)
        cy1 = int((centres[i, 1] + radius - lo[1]) / h)
        cz1 = int((centres[i, 2] + radius - lo[2]) / h)
        ata = np.zeros((5, 5))
        atb = np.zeros(5)
        count = 0
        for cx in range(max(cx0, 0), min(cx1, dims[0] - 1) + 1):
            for cy in range(max(cy0, 0), min(cy1, dims[1] - 1) + 1):
                for cz in range(max(cz0, 0), min(cz1, dims[2] - 1) + 1):
                    c = (cx * dims[1] + cy) * dims[2] + cz
                    for k in range(start[c], start[c + 1]):
                        j = order[k]
                        dx = points[j, 0] - centres[i, 0]
                        dy = points[j, 1] - centres[i, 1]
                        dz = points[j, 2] - centres[i, 2]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 >= r2 or d2 == 0.0:
                            continue
                        x = dx * tx + dy * ty + dz * tz
                        y = dx * bx + dy * by + dz * bz
                        z = dx * nx + dy * ny + dz * nz
                        row = (x * x, x * y, y * y, x, y)
                        for a in range(5):
                            atb[a] += row[a] * z
                            for b in range(5):
                                ata[a, b] += row[a] * row[b]
                        count += 1
        theta = 0.0
        if count >= 5:
            # Tiny ridge term keeps the solve finite on degenerate (collinear) samples.
            tr = 0.0
            for a in range(5):
                tr += ata[a, a]
            for a in range(5):
                ata[a, a] += 1e-12 * tr + 1e-300
            coef = np.linalg.solve(ata, atb)
            # Height z ≈ a x² + b xy + c y²: second fundamental form [[a, b/2], [b/2, c]];
            # its eigenvector of the larger eigenvalue is at angle ½·atan2(b, a − c).
            theta = 0.5 * math.atan2(coef[1], coef[0] - coef[2])
        ct, st = math.cos(theta), math.sin(theta)
        e1[i, 0] = ct * tx + st * bx
        e1[i, 1] = ct * ty + st * by
        e1[i, 2] = ct * tz + st * bz
        e2[i, 0] = ny * e1[i, 2] - nz * e1[i, 1]
        e2[i, 1] = nz * e1[i, 0] - nx * e1[i, 2]
        e2[i, 2] = nx * e1[i, 1] - ny * e1[i, 0]


def principal_frames(
    vertices: ArrayLike,
    normals: ArrayLike,
    radius: float,
    centres: ArrayLike | None = None,
    centre_normals: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Principal directions of the surface at every centre, from a local quadric fit.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Surface samples (mesh vertices).
    normals : (n, 3) array_like of float
        Their unit normals (used only when ``centre_normals`` is not given).
    radius : float
        Vertices closer than ``radius`` to a centre enter its fit.
    centres : (q, 3) array_like of float, optional
        Where to evaluate; defaults to ``vertices``.
    centre_normals : (q, 3) array_like of float, optional
        Unit normals at the centres; defaults to ``normals``.

    Returns
    -------
    e1, e2 : (q, 3) ndarray of float64
        Orthonormal tangent axes with ``e1 × e2 = n``: e1 is the direction of the
        larger (signed) normal curvature, e2 the smaller. Zero rows where the normal is
        zero. Where fewer than 5 neighbours are in range the frame is an arbitrary
        tangent basis.

    Notes
    -----
    The height of each neighbour above the tangent plane is fitted by least squares
    with ``z = a x² + b xy + c y² + d x + e y`` (the linear terms absorb a tilted
    normal); the principal directions are the eigenvectors of the second fundamental
    form ``[[a, b/2], [b/2, c]]`` (Cazals and Pouget's osculating jet, order 2). The
    sign of e1 is arbitrary; a 180° turn of the frame maps the height-map grid onto
    itself, so the descriptor does not depend on it. At umbilic points (sphere,
    plane) the directions are undefined and the fit picks one; the Zernike magnitudes
    are invariant to that choice up to the grid's sampling.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    c = v if centres is None else np.ascontiguousarray(centres, dtype=np.float64)
    cn = nrm if centre_normals is None else np.ascontiguousarray(centre_normals, np.float64)
    if len(c) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    lo, h, dims = _hash_frame(v, float(radius))
    start, order = _hash_points(v, lo, h, dims)
    e1, e2 = np.zeros((len(c), 3)), np.zeros((len(c), 3))
    over_ranges(len(c), lambda a, b: _principal_frame_rows(
        v, nrm, c, cn, float(radius), lo, h, dims, start, order, e1, e2, a, b))
    return e1, e2


# --------------------------------------------------------------------------- Zernike


def _radial_coefficients(n: int, m: int) -> list[tuple[int, float]]:
    m = abs(m)
    return [
        (
            n - 2 * k,
            (-1) ** k
            * math.factorial(n - k)
            / (
                math.factorial(k)
                * math.factorial((n + m) // 2 - k)
                * math.factorial((n - m) // 2 - k)
            ),
        )
        for k in range((n - m) // 2 + 1)
    ]


def grid_cells(grid: int = DEFAULT_GRID) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Centres of the height-map cells kept inside the unit disk.

    Parameters
    ----------
    grid : int
        Cells along each side of the square [−1, 1]² (16 in the paper).

    Returns
    -------
    xy : (c, 2) ndarray of float64
        Cell centres in units of the radius r, inside the unit disk.
    index : (grid, grid) ndarray of int64
        ``index[i, j]`` is the column of cell (x-index i, y-index j), −1 when the cell's
        centre lies outside the disk.
    """
    u = (np.arange(grid) + 0.5) * (2.0 / grid) - 1.0
    x, y = np.meshgrid(u, u, indexing="ij")
    inside = x * x + y * y <= 1.0
    index = np.full((grid, grid), -1, dtype=np.int64)
    index[inside] = np.arange(int(inside.sum()))
    return np.stack([x[inside], y[inside]], axis=1), index


def zernike_basis(
    order: int = DEFAULT_ORDER,
    grid: int = DEFAULT_GRID,
    method: Literal["lstsq", "quadrature"] = "lstsq",
) -> tuple[NDArray[np.complex128], list[tuple[int, int]]]:
    """Linear map from a sampled height map to its Zernike moments.

    Parameters
    ----------
    order : int
        Largest radial degree n; every (n, m) with 0 ≤ m ≤ n ≤ order and n − m even.
    grid : int
        Cells along each side of the height map.
    method : {"lstsq", "quadrature"}
        "quadrature": the moment integral ``Z_nm = (n+1)/π ∫∫ f V*_nm dA`` by the
        midpoint rule over the cells (dA = (2/grid)²). "lstsq" (default): the moments
        of the least-squares fit of ``f`` by the Zernike polynomials up to ``order``,
        i.e. the pseudo-inverse of the sampled basis.

    Returns
    -------
    basis : (k, c) ndarray of complex128
        ``Z = basis @ f`` for a height map ``f`` sampled at the cells of
        :func:`grid_cells`.
    nm : list of (n, m)
        The moment each row holds.

    References
    ----------
    .. [1] Maximo et al. 2011 (Zernike moments of the local height field).
    .. [2] Teague, "Image analysis via the general theory of moments", JOSA 70(8), 1980
       (V_nm = R_nm(ρ) e^{imθ}; |Z_nm| is invariant to rotation).

    Notes
    -----
    On a 16 × 16 grid the cells inside the disk cover 3.5% more than π and the sampled
    polynomials are not orthogonal: by quadrature a pure V_nm leaks up to 0.19 into
    other moments and its own moment is off by up to 13%. The least-squares moments
    recover any combination of polynomials of degree ≤ order exactly, so the
    magnitudes of such a field are exactly rotation invariant; the two agree in the
    continuum limit.
    """
    xy, _ = grid_cells(grid)
    rho = np.hypot(xy[:, 0], xy[:, 1])
    theta = np.arctan2(xy[:, 1], xy[:, 0])
    da = (2.0 / grid) ** 2
    nm = [(n, m) for n in range(order + 1) for m in range(n % 2, n + 1, 2)]
    radial = [sum(c * rho**p for p, c in _radial_coefficients(n, m)) for n, m in nm]
    if method == "quadrature":
        rows = [
            (n + 1) / np.pi * da * r * np.exp(-1j * m * theta)
            for (n, m), r in zip(nm, radial, strict=True)
        ]
        return np.array(rows), nm
    # Real basis: R_n0, and R_nm cos mθ, R_nm sin mθ for m > 0.
    cols, where = [], []
    for (_, m), r in zip(nm, radial, strict=True):
        where.append(len(cols))
        cols.append(r * np.cos(m * theta))
        if m > 0:
            cols.append(r * np.sin(m * theta))
    pinv = np.linalg.pinv(np.stack(cols, axis=1))
    rows = []
    for (_, m), w in zip(nm, where, strict=True):
        # f = a R cos mθ + b R sin mθ  ⇒  Z_nm = (a − i b) / 2; Z_n0 = a.
        rows.append(pinv[w] + 0j if m == 0 else 0.5 * (pinv[w] - 1j * pinv[w + 1]))
    return np.array(rows), nm


def zernike_magnitudes(heights: ArrayLike, basis: ArrayLike) -> NDArray[np.float64]:
    """|Z_nm| of height maps: ``abs(heights @ basis.T)`` along the last axis.

    Parameters
    ----------
    heights : (..., c) array_like of float
        Height maps sampled at the cells of :func:`grid_cells`.
    basis : (k, c) array_like of complex
        From :func:`zernike_basis`.

    Returns
    -------
    (..., k) ndarray of float64
    """
    h = np.asarray(heights)
    b = np.asarray(basis)
    dtype = np.float32 if h.dtype == np.float32 else np.float64
    k = b.shape[0]
    both = np.ascontiguousarray(np.concatenate([b.real, b.imag]).T, dtype=dtype)
    z = h.astype(dtype, copy=False) @ both
    return np.hypot(z[..., :k], z[..., k:]).astype(np.float64)


# --------------------------------------------------------------------------- heights


@nb.njit(cache=True)
def _register_faces(vertices, faces, lo, h, dims):
    """Every face in every hash cell its bounding box overlaps: (start, face ids, min cell)."""
    m = faces.shape[0]
    cmin = np.empty((m, 3), np.int64)
    cmax = np.empty((m, 3), np.int64)
    total = 0
    for f in range(m):
        for d in range(3):
            a = vertices[faces[f, 0], d]
            b = vertices[faces[f, 1], d]
            c = vertices[faces[f, 2], d]
            c0 = int((min(a, b, c) - lo[d]) / h)
            c1 = int((max(a, b, c) - lo[d]) / h)
            cmin[f, d] = min(max(c0, 0), dims[d] - 1)
            cmax[f, d] = min(max(c1, 0), dims[d] - 1)
        total += (
            (cmax[f, 0] - cmin[f, 0] + 1)
            * (cmax[f, 1] - cmin[f, 1] + 1)
            * (cmax[f, 2] - cmin[f, 2] + 1)
        )
    ncell = dims[0] * dims[1] * dims[2]
    start = np.zeros(ncell + 1, np.int64)
    for f in range(m):
        for cx in range(cmin[f, 0], cmax[f, 0] + 1):
            for cy in range(cmin[f, 1], cmax[f, 1] + 1):
                for cz in range(cmin[f, 2], cmax[f, 2] + 1):
                    start[(cx * dims[1] + cy) * dims[2] + cz + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    ids = np.empty(total, np.int64)
    for f in range(m):
        for cx in range(cmin[f, 0], cmax[f, 0] + 1):
            for cy in range(cmin[f, 1], cmax[f, 1] + 1):
                for cz in range(cmin[f, 2], cmax[f, 2] + 1):
                    c = (cx * dims[1] + cy) * dims[2] + cz
                    ids[fill[c]] = f
                    fill[c] += 1
    return start, ids, cmin


@nb.njit(cache=True, inline="always")
def _in_frame(vertices, a, px, py, pz, ux, uy, uz, wx, wy, wz, nx, ny, nz):
    """Vertex ``a`` in the local frame at (px, py, pz) with axes u, w, n."""
    dx = vertices[a, 0] - px
    dy = vertices[a, 1] - py
    dz = vertices[a, 2] - pz
    return (dx * ux + dy * uy + dz * uz, dx * wx + dy * wy + dz * wz,
            dx * nx + dy * ny + dz * nz)


@nb.njit(cache=True, nogil=True)
def _raster_height_rows(
    vertices, faces, centres, normals, e1, e2, radii, grid, index, ncells,
    lo, h, dims, start, ids, cmin, out, first, last,
):
    ns = radii.shape[0]
    rmax = radii.max()
    reach = rmax * math.sqrt(2.0)
    half = grid / 2.0
    for i in range(first, last):
        best = np.full((ns, ncells), np.inf)
        px, py, pz = centres[i, 0], centres[i, 1], centres[i, 2]
        ux, uy, uz = e1[i, 0], e1[i, 1], e1[i, 2]
        wx, wy, wz = e2[i, 0], e2[i, 1], e2[i, 2]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        qx0 = min(max(int((px - reach - lo[0]) / h), 0), dims[0] - 1)
        qy0 = min(max(int((py - reach - lo[1]) / h), 0), dims[1] - 1)
        qz0 = min(max(int((pz - reach - lo[2]) / h), 0), dims[2] - 1)
        qx1 = min(max(int((px + reach - lo[0]) / h), 0), dims[0] - 1)
        qy1 = min(max(int((py + reach - lo[1]) / h), 0), dims[1] - 1)
        qz1 = min(max(int((pz + reach - lo[2]) / h), 0), dims[2] - 1)
        for cx in range(qx0, qx1 + 1):
            for cy in range(qy0, qy1 + 1):
                for cz in range(qz0, qz1 + 1):
                    c = (cx * dims[1] + cy) * dims[2] + cz
                    for k in range(start[c], start[c + 1]):
                        f = ids[k]
                        # Visit a face once: in the first cell of the query box it overlaps.
                        if (
                            max(cmin[f, 0], qx0) != cx
                            or max(cmin[f, 1], qy0) != cy
                            or max(cmin[f, 2], qz0) != cz
                        ):
                            continue
                        x0, y0, z0 = _in_frame(vertices, faces[f, 0], px, py, pz,
                                               ux, uy, uz, wx, wy, wz, nx, ny, nz)
                        x1, y1, z1 = _in_frame(vertices, faces[f, 1], px, py, pz,
                                               ux, uy, uz, wx, wy, wz, nx, ny, nz)
                        xmin, xmax = min(x0, x1), max(x0, x1)
                        ymin, ymax = min(y0, y1), max(y0, y1)
                        zmin, zmax = min(z0, z1), max(z0, z1)
                        x2, y2, z2 = _in_frame(vertices, faces[f, 2], px, py, pz,
                                               ux, uy, uz, wx, wy, wz, nx, ny, nz)
                        xmin, xmax = min(xmin, x2), max(xmax, x2)
                        ymin, ymax = min(ymin, y2), max(ymax, y2)
                        zmin, zmax = min(zmin, z2), max(zmax, z2)
                        if xmax < -rmax or xmin > rmax or ymax < -rmax or ymin > rmax:
                            continue
                        if zmin > rmax or zmax < -rmax:
                            continue
                        det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
                        if det == 0.0:
                            continue  # seen edge-on: no ray hits its interior
                        inv = 1.0 / det
                        tol = 1e-9
                        for s in range(ns):
                            r = radii[s]
                            if xmax < -r or xmin > r or ymax < -r or ymin > r:
                                continue
                            if zmin > r or zmax < -r:
                                continue
                            cell = r / half
                            i0 = max(int(math.ceil((xmin + r) / cell - 0.5)), 0)
                            i1 = min(int(math.floor((xmax + r) / cell - 0.5)), grid - 1)
                            j0 = max(int(math.ceil((ymin + r) / cell - 0.5)), 0)
                            j1 = min(int(math.floor((ymax + r) / cell - 0.5)), grid - 1)
                            for a in range(i0, i1 + 1):
                                gx = (a + 0.5) * cell - r
                                for b in range(j0, j1 + 1):
                                    col = index[a, b]
                                    if col < 0:
                                        continue
                                    gy = (b + 0.5) * cell - r
                                    l0 = ((y1 - y2) * (gx - x2) + (x2 - x1) * (gy - y2)) * inv
                                    l1 = ((y2 - y0) * (gx - x2) + (x0 - x2) * (gy - y2)) * inv
                                    l2 = 1.0 - l0 - l1
                                    if l0 < -tol or l1 < -tol or l2 < -tol:
                                        continue
                                    z = l0 * z0 + l1 * z1 + l2 * z2
                                    if abs(z) <= r and abs(z) < abs(best[s, col]):
                                        best[s, col] = z
        for s in range(ns):
            r = radii[s]
            for col in range(ncells):
                z = best[s, col]
                # No surface within |height| ≤ r along the ray: the surface falls away.
                out[i, s, col] = -1.0 if z == np.inf else z / r


def _frames_args(vertices, faces, centres, normals, e1, e2):
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    c = np.ascontiguousarray(centres, dtype=np.float64)
    return (
        v,
        f,
        c,
        np.ascontiguousarray(normals, dtype=np.float64),
        np.ascontiguousarray(e1, dtype=np.float64),
        np.ascontiguousarray(e2, dtype=np.float64),
    )


def height_maps(
    vertices: ArrayLike,
    faces: ArrayLike,
    centres: ArrayLike,
    normals: ArrayLike,
    e1: ArrayLike,
    e2: ArrayLike,
    radii: Sequence[float],
    grid: int = DEFAULT_GRID,
) -> NDArray[np.float32]:
    """Height maps on the tangent planes of many centres, by triangle rasterisation.

    Parameters
    ----------
    vertices, faces : arrays
        The triangle mesh.
    centres : (q, 3) array_like of float
        Where the maps are taken (the vertices themselves, usually).
    normals, e1, e2 : (q, 3) array_like of float
        Orthonormal frame at every centre: plane normal and the grid's x and y axes.
    radii : sequence of float
        One map per radius r; each covers [−r, r]² with ``grid × grid`` cells.
    grid : int
        Cells per side (16 in the paper).

    Returns
    -------
    (q, len(radii), c) ndarray of float32
        Heights in units of r at the ``c`` cells of :func:`grid_cells`, in [−1, 1].

    Notes
    -----
    A cell's value is the signed distance, along the normal, from the cell centre to
    the surface crossing its perpendicular ray nearest to the plane, among crossings
    with |height| ≤ r (Wu et al. 2013, Sec. 4.1; the bound keeps other sheets of the
    mesh, e.g. the far side of a thin part, out of the map). Every triangle whose
    bounding box meets the cube [−√2 r, √2 r]³ around the centre is projected onto the
    plane and the cell centres inside it take the barycentric height, which is exactly
    where a ray cast would hit it (:func:`height_maps_raycast` checks this). Cells whose
    ray meets no surface within |height| ≤ r take −1 (height −r): on an outward-oriented
    closed surface the surface has fallen away below the plane there (a sharp tip); on
    an open border it is missing. All scales are rasterised in one pass over the
    triangles near each centre (numba, the centres split between the job's threads).
    """
    v, f, c, n, a, b = _frames_args(vertices, faces, centres, normals, e1, e2)
    r = np.asarray(radii, dtype=np.float64)
    if r.ndim != 1 or r.size == 0 or not np.all(r > 0):
        raise ValueError("radii must be a non-empty list of positive numbers")
    _, index = grid_cells(grid)
    ncells = int((index >= 0).sum())
    if len(c) == 0 or len(f) == 0:
        return np.full((len(c), len(r), ncells), -1.0, dtype=np.float32)
    reach = float(r.max()) * math.sqrt(2.0)
    # Hash cells a third of the reach: the scanned box then holds little beyond the ball.
    lo, h, dims = _hash_frame(v, reach / 3.0)
    start, ids, cmin = _register_faces(v, f, lo, h, dims)
    out = np.empty((len(c), len(r), ncells), np.float32)
    over_ranges(len(c), lambda first, last: _raster_height_rows(
        v, f, c, n, a, b, r, int(grid), index, ncells, lo, h, dims, start, ids, cmin, out,
        first, last))
    return out


def height_maps_raycast(
    vertices: ArrayLike,
    faces: ArrayLike,
    centres: ArrayLike,
    normals: ArrayLike,
    e1: ArrayLike,
    e2: ArrayLike,
    radii: Sequence[float],
    grid: int = DEFAULT_GRID,
) -> NDArray[np.float32]:
    """The same height maps as :func:`height_maps`, by casting every cell's ray.

    For every centre, radius and cell, a ray starts at height −r below the cell centre
    and runs along the normal; all its hits (trimesh's ray interface, Embree through
    embreex when installed) within |height| ≤ r are kept and the one nearest the plane
    gives the cell's value. The reference for the rasteriser and its speed peer
    (``benchmarks/global_rarity.py``); centres are processed in batches of ~200K rays.
    """
    import trimesh

    v, f, c, n, a, b = _frames_args(vertices, faces, centres, normals, e1, e2)
    r = np.asarray(radii, dtype=np.float64)
    xy, _ = grid_cells(grid)
    mesh = trimesh.Trimesh(v, f, process=False)
    ns, nc = len(r), len(xy)
    out = np.full((len(c), ns, nc), -1.0, dtype=np.float32)
    if len(c) == 0:
        return out
    batch = max(1, 200_000 // nc)  # centres per batch: ~200K rays at a time
    for s, rad in enumerate(r):
        for lo in range(0, len(c), batch):
            cb, ab, bb, nb_ = (x[lo : lo + batch] for x in (c, a, b, n))
            # (q, c, 3) cell centres on each tangent plane.
            pts = (
                cb[:, None, :]
                + rad * xy[None, :, 0, None] * ab[:, None, :]
                + rad * xy[None, :, 1, None] * bb[:, None, :]
            )
            dirs = np.broadcast_to(nb_[:, None, :], pts.shape)
            origins = (pts - rad * dirs).reshape(-1, 3)
            dirs = np.ascontiguousarray(dirs.reshape(-1, 3))
            loc, ray, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
            z = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray]) - rad
            keep = np.abs(z) <= rad
            ray, z = ray[keep], z[keep]
            best = np.full(len(origins), np.inf)
            order = np.argsort(-np.abs(z))  # assign farthest first so the nearest wins
            best[ray[order]] = z[order]
            flat = np.where(np.isinf(best), -1.0, best / rad)
            out[lo : lo + batch, s, :] = flat.reshape(len(cb), nc)
    return out


# --------------------------------------------------------------------------- descriptor


def descriptor_radii(
    vertices: ArrayLike, scales: Sequence[float] = (2.0, 3.0, 4.0), l_fraction: float = 0.005
) -> NDArray[np.float64]:
    """The radii r_i = scales_i · l with l = ``l_fraction`` of the bounding-box diagonal."""
    diag = bounding_box_diagonal(vertices)
    return np.asarray(scales, dtype=np.float64) * l_fraction * diag


def height_descriptor(
    vertices: ArrayLike,
    faces: ArrayLike,
    scales: Sequence[float] = (2.0, 3.0, 4.0),
    l_fraction: float = 0.005,
    grid: int = DEFAULT_GRID,
    order: int = DEFAULT_ORDER,
    heights: Literal["raster", "raycast"] = "raster",
    normals: ArrayLike | None = None,
    unit: float | None = None,
    progress: Callable[[float, str], None] | None = None,
) -> NDArray[np.float32]:
    """Multi-scale rotation-invariant height-map descriptor of every vertex.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int
    scales : sequence of float
        Radii in units of l (paper: 2l, 3l, 4l).
    l_fraction : float
        l as a fraction of the bounding-box diagonal (paper: 0.5%).
    grid : int
        Height-map cells per side (paper: 16).
    order : int
        Largest Zernike degree n (25 moments per scale at the default 8).
    heights : {"raster", "raycast"}
        How heights are found (:func:`height_maps` or :func:`height_maps_raycast`).
    normals : (n, 3) array_like of float, optional
        Vertex normals; area-weighted face normals by default.
    unit : float, optional
        The length l is ``l_fraction · unit``; defaults to the bounding-box diagonal
        (which changes a little when the mesh is rotated; pass it to compare poses).
    progress : callable, optional
        ``progress(fraction, stage)`` at the start of each stage ("frames", "heights",
        "zernike").

    Returns
    -------
    (n, len(scales) · k) ndarray of float32
        ``M_v = [|Z|_{r1}, |Z|_{r2}, …]`` (Wu et al. 2013, Eq. 3); compare rows with the
        Euclidean distance (003 Eq. 4). Rows of vertices without a normal (unreferenced)
        are zero.

    References
    ----------
    .. [1] Wu, Shen, Zhu, Liu. Mesh saliency with global rarity. Graphical Models 75
       (2013), Sec. 4.1, Eq. 2–4, Fig. 2.
    .. [2] Maximo, Patro, Varshney, Farias. A robust and rotationally invariant local
       surface descriptor with applications to non-local mesh processing. Graphical
       Models 73 (2011).

    Notes
    -----
    - "A square sub-region with side length r … cells outside the radius r are
      discarded": the two statements disagree by a factor 2; we read r as the radius
      of the disk (the square has side 2r), the reading under which "outside the
      radius r" discards anything and the Zernike unit disk is the disk of radius r.
    - Heights are divided by r, so each scale's map lies in [−1, 1] and the
      descriptor (hence the paper's σ_a in descriptor distances) is independent of the
      mesh's size.
    - Moments are those of the least-squares Zernike fit of the sampled map
      (:func:`zernike_basis`), not the midpoint-rule integral, which on a 16 × 16 grid
      mixes moments by up to 19%.
    - Zernike order: the paper defers to Maximo et al.; we keep every moment with
      n ≤ 8 (25 per scale, 75 in all). 8 is the Nyquist-like limit of the grid: the
      radius holds 8 cells, and a degree-n polynomial has about n/2 radial oscillations
      and n angular ones over the outer ring of ~50 cells. Raise ``order`` for more
      detail.
    - Principal directions come from a quadric fit over the vertices within the
      smallest radius (at least two mean edge lengths) (:func:`principal_frames`).
    - Normals are area-weighted vertex normals (:func:`vertex_normals`).
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if unit is None:
        radii = descriptor_radii(v, scales, l_fraction)
    else:
        radii = np.asarray(scales, dtype=np.float64) * l_fraction * float(unit)
    if not np.all(radii > 0):
        raise ValueError("mesh is degenerate: its bounding-box diagonal is zero")
    report = progress or (lambda fraction, stage: None)
    report(0.0, "frames")
    nrm = vertex_normals(v, f) if normals is None else np.asarray(normals, dtype=np.float64)
    fit_radius = max(float(radii.min()), 2.0 * mean_edge_length(v, f))
    e1, e2 = principal_frames(v, nrm, fit_radius)
    report(0.1, "heights")
    maps = (height_maps if heights == "raster" else height_maps_raycast)(
        v, f, v, nrm, e1, e2, radii, grid
    )
    report(0.9, "zernike")
    basis, _ = zernike_basis(order, grid)
    desc = zernike_magnitudes(maps.reshape(-1, maps.shape[-1]), basis)
    desc = desc.reshape(len(v), -1).astype(np.float32)
    desc[np.linalg.norm(nrm, axis=1) < 0.5] = 0.0
    return desc


__all__ = [
    "DEFAULT_GRID",
    "DEFAULT_ORDER",
    "descriptor_radii",
    "grid_cells",
    "height_descriptor",
    "height_maps",
    "height_maps_raycast",
    "principal_frames",
    "zernike_basis",
    "zernike_magnitudes",
]
