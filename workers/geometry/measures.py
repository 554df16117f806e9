"""Scale measures every method uses to express its radii: bounding-box diagonal, resolution."""

from __future__ import annotations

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
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        return 0.0
    return float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))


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
