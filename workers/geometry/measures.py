"""Scale measures every method uses to express its radii: bounding-box diagonal, resolution."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from workers.geometry.connectivity import unique_edges


def bounding_box_diagonal(vertices: ArrayLike) -> float:
    """Length of the diagonal of the axis-aligned bounding box.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Vertex positions.

    Returns
    -------
    float
        ``‖max(vertices) − min(vertices)‖``; 0.0 for an empty array.

    References
    ----------
    .. [1] Lee, Varshney, Jacobs. Mesh Saliency. ACM SIGGRAPH 2005, Sec. 3: the scale
       unit ε is 0.3% of the length of the bounding-box diagonal.
    .. [2] Bulbul et al. Saliency for animated meshes with material properties.
       APGV 2010, Sec. 3.1 Eq. 1 and Sec. 3.2 (restates [1]).

    Notes
    -----
    The box is axis-aligned, as in the papers, so the diagonal (and every radius
    derived from it) changes slightly when a mesh is rotated; it is invariant to
    translation and scales linearly with uniform scaling.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        return 0.0
    lo, hi = bounding_box(v)
    return float(np.linalg.norm(hi - lo))


def bounding_box(vertices: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(min, max)`` corners of the axis-aligned bounding box of ``(n, 3)`` vertices
    (n ≥ 1), the same values as numpy's column-wise min and max of finite input."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        raise ValueError("the bounding box of no vertices is undefined")
    return _bounds(v)


@nb.njit(cache=True, nogil=True)
def _bounds(vertices):
    """Column-wise min and max in one pass over the rows (numpy's column-wise
    reductions stride across the rows once per column and per reduction); the same
    values, as min and max are exact."""
    lo = vertices[0].copy()
    hi = vertices[0].copy()
    for i in range(vertices.shape[0]):
        for j in range(vertices.shape[1]):
            x = vertices[i, j]
            if x < lo[j]:
                lo[j] = x
            elif x > hi[j]:
                hi[j] = x
    return lo, hi


def face_areas(vertices: ArrayLike, faces: ArrayLike) -> np.ndarray:
    """Area of each triangle.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    (m,) ndarray of float64
        ½‖(b − a) × (c − a)‖ per face (a, b, c).

    Notes
    -----
    One numba pass over the faces (no gathered corner arrays); each area is the same
    float64 expression, evaluated in the same order, as the column-wise numpy form
    ``0.5 · sqrt(cx² + cy² + cz²)``, so the values are bit-identical to it.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    out = np.empty(len(f))
    if len(f):
        _face_areas(v, f, out)
    return out


@nb.njit(cache=True, nogil=True)
def _face_areas(v, f, out):
    for i in range(f.shape[0]):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        e1x, e1y, e1z = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        e2x, e2y, e2z = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        cx = e1y * e2z - e1z * e2y
        cy = e1z * e2x - e1x * e2z
        cz = e1x * e2y - e1y * e2x
        out[i] = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


def mean_edge_length(vertices: ArrayLike, faces: ArrayLike) -> float:
    """Mesh resolution: mean length of the unique (undirected) edges.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    float
        Mean length over unique edges, each counted once however many faces share it;
        0.0 when there are no faces.

    References
    ----------
    .. [1] Song, Liu, Martin, Rosin. Mesh saliency via spectral processing. ACM TOG
       2014, Sec. 4 (scale in units of the mesh's average edge length).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    edges = unique_edges(faces)
    if len(edges) == 0:
        return 0.0
    return float(np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1).mean())


def uniform_barycentric(rng: np.random.Generator, count: int) -> np.ndarray:
    """Barycentric coordinates of ``count`` points uniform in a triangle (the square-root
    map: r₁ = √u₁, (1 − r₁, r₁(1 − u₂), r₁u₂)); draws ``rng.random`` twice."""
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    return np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)


def vertex_areas(vertices: ArrayLike, faces: ArrayLike) -> np.ndarray:
    """A third of the area of every face around each vertex (barycentric cells); 0 at
    vertices no face uses."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = len(np.asarray(vertices))
    a = face_areas(vertices, f) / 3.0
    area = np.zeros(n)
    for k in range(3):
        area += np.bincount(f[:, k], weights=a, minlength=n)
    return area
