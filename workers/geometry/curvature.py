"""Discrete differential geometry of triangle meshes (Meyer, Desbrun, Schröder, Barr 2002).

Cotangent weights, mixed Voronoi areas, the cotangent Laplacian, the mean curvature
normal and mean curvature, and area-weighted vertex normals, all vectorised per face
and accumulated onto vertices with ``np.bincount``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

# Twice-area floor: keeps cotangents finite on (near-)degenerate faces that slip past
# the pipeline's degenerate-face removal, relative to the face's own edge lengths.
_TINY = 1e-12


class _FaceGeometry(NamedTuple):
    faces: NDArray[np.int64]
    cross: NDArray[np.float64]  # (m, 3) unnormalised face normals, |cross| = 2 * area
    double_area: NDArray[np.float64]  # (m,)
    cot: NDArray[np.float64]  # (m, 3) cotangent of the angle at corner k
    sq_len: NDArray[np.float64]  # (m, 3) squared length of the edge opposite corner k


def _face_geometry(vertices: ArrayLike, faces: ArrayLike) -> _FaceGeometry:
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    # e_k is the edge opposite corner k.
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0
    cross = np.cross(e2, -e1)  # (p1 - p0) x (p2 - p0)
    double_area = np.linalg.norm(cross, axis=1)
    sq_len = np.stack([(e0 * e0).sum(1), (e1 * e1).sum(1), (e2 * e2).sum(1)], axis=1)
    floor = _TINY * sq_len.max(axis=1) + np.finfo(np.float64).tiny
    da = np.maximum(double_area, floor)
    # cot(angle at k) = (a . b) / |a x b| with a, b the two edges leaving corner k.
    dots = np.stack([-(e2 * e1).sum(1), -(e0 * e2).sum(1), -(e1 * e0).sum(1)], axis=1)
    cot = dots / da[:, None]
    return _FaceGeometry(f, cross, double_area, cot, sq_len)


def cotangent_weights(vertices: ArrayLike, faces: ArrayLike) -> sp.csr_matrix:
    """Symmetric cotangent weight matrix ``W[i, j] = (cot α_ij + cot β_ij) / 2``.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
        α_ij and β_ij are the angles opposite edge (i, j) in its two faces; a boundary
        edge has one term, a non-manifold edge the sum over all its faces.

    References
    ----------
    .. [1] Meyer, Desbrun, Schröder, Barr. Discrete differential-geometry operators for
       triangulated 2-manifolds. VisMath 2002, Sec. 3.3, Eq. 8.
    """
    g = _face_geometry(vertices, faces)
    n = len(np.asarray(vertices).reshape(-1, 3))
    f = g.faces
    # The edge opposite corner k joins corners (k+1, k+2).
    i = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    w = 0.5 * np.concatenate([g.cot[:, 0], g.cot[:, 1], g.cot[:, 2]])
    m = sp.coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
    )
    return m.tocsr()


def cotangent_laplacian(vertices: ArrayLike, faces: ArrayLike) -> sp.csr_matrix:
    """Cotangent Laplacian ``L = D − W`` (positive semi-definite, rows sum to zero).

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
        ``(L x)_i = Σ_j W_ij (x_i − x_j)``. The Laplace–Beltrami operator is
        ``M⁻¹ L`` with ``M = diag(mixed_voronoi_areas)``, up to sign convention.

    References
    ----------
    .. [1] Meyer et al. 2002, Sec. 3.3, Eq. 8 (the sum in the mean curvature normal).

    See Also
    --------
    cotangent_weights, mixed_voronoi_areas, mean_curvature_normal
    """
    w = cotangent_weights(vertices, faces)
    d = np.asarray(w.sum(axis=1)).ravel()
    return (sp.diags(d) - w).tocsr()


def mixed_voronoi_areas(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """Mixed Voronoi area of every vertex.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    (n,) ndarray of float64
        For each face around a vertex: its Voronoi region ``(|e|² cot + |e'|² cot')/8``
        when the face is non-obtuse, half the face area when the angle at the vertex
        is obtuse, a quarter otherwise. The areas sum to the surface area. Vertices no
        face references get 0.

    References
    ----------
    .. [1] Meyer et al. 2002, Sec. 3.3 and 3.4, Fig. 4 (pseudo-code for A_mixed).
    """
    g = _face_geometry(vertices, faces)
    n = len(np.asarray(vertices).reshape(-1, 3))
    area = 0.5 * g.double_area
    # Voronoi share of corner k: edges at k are opposite corners k+1 and k+2.
    c, q = g.cot, g.sq_len
    vor = (
        np.stack(
            [
                q[:, 2] * c[:, 2] + q[:, 1] * c[:, 1],
                q[:, 0] * c[:, 0] + q[:, 2] * c[:, 2],
                q[:, 1] * c[:, 1] + q[:, 0] * c[:, 0],
            ],
            axis=1,
        )
        / 8.0
    )
    obtuse_corner = c < 0.0  # cot < 0 ⇔ angle > 90°
    obtuse_face = obtuse_corner.any(axis=1)
    share = np.where(obtuse_corner, 0.5, 0.25) * area[:, None]
    share = np.where(obtuse_face[:, None], share, vor)
    return np.bincount(g.faces.ravel(), weights=share.ravel(), minlength=n)


def _face_normals_into_vertices(g: _FaceGeometry, n: int) -> NDArray[np.float64]:
    acc = np.empty((n, 3))
    idx = g.faces.ravel()
    for d in range(3):
        acc[:, d] = np.bincount(idx, weights=np.repeat(g.cross[:, d], 3), minlength=n)
    return acc


def _unit(x: NDArray[np.float64]) -> NDArray[np.float64]:
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)


def vertex_normals(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    (n, 3) ndarray of float64
        ``normalise(Σ_faces area(f) n(f))`` over the faces around each vertex; the
        zero vector where that sum vanishes (unreferenced vertices, or faces whose
        normals cancel).

    Notes
    -----
    Orientation follows the faces' winding (counter-clockwise = outward for trimesh
    primitives); an inconsistently wound mesh gives unreliable normals.
    """
    g = _face_geometry(vertices, faces)
    n = len(np.asarray(vertices).reshape(-1, 3))
    return _unit(_face_normals_into_vertices(g, n))


def mean_curvature_normal(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """Mean curvature normal ``K(x_i) = 2 κ_H(x_i) n(x_i)``.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int

    Returns
    -------
    (n, 3) ndarray of float64
        ``K_i = 1/(2 A_mixed,i) Σ_j (cot α_ij + cot β_ij)(x_i − x_j)``; zero where the
        mixed area is zero.

    References
    ----------
    .. [1] Meyer et al. 2002, Sec. 3.3, Eq. 8 with A_mixed of Sec. 3.4.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    return _curvature_parts(v, faces)[0]


def _curvature_parts(v: NDArray[np.float64], faces: ArrayLike):
    g = _face_geometry(v, faces)
    n = len(v)
    f = g.faces
    # Σ_j W_ij (x_i − x_j), accumulated per face edge instead of building L (faster).
    lap = np.zeros((n, 3))
    for k in range(3):
        a, b = f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        w = 0.5 * g.cot[:, k]
        d = (v[a] - v[b]) * w[:, None]
        for c in range(3):
            lap[:, c] += np.bincount(a, weights=d[:, c], minlength=n)
            lap[:, c] -= np.bincount(b, weights=d[:, c], minlength=n)
    area = mixed_voronoi_areas(v, f)
    k_normal = np.divide(lap, area[:, None], out=np.zeros_like(lap), where=area[:, None] > 0)
    normals = _unit(_face_normals_into_vertices(g, n))
    return k_normal, normals, area


def mean_curvature(
    vertices: ArrayLike, faces: ArrayLike, signed: bool = True
) -> NDArray[np.float64]:
    """Discrete mean curvature κ_H per vertex.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
    faces : (m, 3) array_like of int
    signed : bool, optional
        ``True`` (default): ``κ_H = ½ K · n`` with ``n`` the area-weighted vertex
        normal, positive where the surface bends away from its normal (convex parts of
        an outward-oriented closed mesh; ``1/r`` on a sphere of radius ``r``).
        ``False``: ``|κ_H| = ½ ‖K‖`` as in Meyer et al.

    Returns
    -------
    (n,) ndarray of float64
        Zero at vertices with zero mixed area (unreferenced vertices).

    References
    ----------
    .. [1] Meyer et al. 2002, Sec. 3.3, Eq. 8: K(x_i) = 2 κ_H(x_i) n(x_i).

    Notes
    -----
    On a boundary vertex the 1-ring is open and ``K`` gains a tangential component
    (the boundary's own bending) that is not mean curvature. The signed form projects
    it out, which makes it ≈0 on flat open patches and close to the interior value on
    smoothly curved ones; the unsigned Meyer form keeps it, so boundaries look curved.
    Use ``abs(mean_curvature(v, f))`` for a boundary-robust unsigned value. The sign
    follows the face winding.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    k_normal, normals, _ = _curvature_parts(v, faces)
    if signed:
        return 0.5 * (k_normal * normals).sum(axis=1)
    return 0.5 * np.linalg.norm(k_normal, axis=1)
