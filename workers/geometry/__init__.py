"""Geometry kernels shared by more than one method (each defined once, vectorised).

A helper that only one method uses lives beside it (``workers/saliency/<method>_*.py``).

- :mod:`.connectivity` — unique edges, vertex adjacency, 1-rings, boundaries.
- :mod:`.curvature` — cotangent Laplacian, mixed Voronoi areas, mean curvature and
  vertex normals (Meyer et al. 2002).
- :mod:`.neighbourhoods` — Euclidean radius neighbourhoods and Gaussian-weighted
  averages G(f, σ) at many σ, exact and grid-accelerated (Lee et al. 2005).
- :mod:`.normalisation` — Itti's non-linear normalisation and min–max.
- :mod:`.measures` — bounding-box diagonal, face areas and mean edge length.
"""

from workers.geometry.connectivity import (
    boundary_edges,
    boundary_vertices,
    one_ring,
    referenced_vertices,
    unique_edges,
    vertex_adjacency,
)
from workers.geometry.curvature import (
    cotangent_laplacian,
    cotangent_weights,
    mean_curvature,
    mean_curvature_normal,
    mixed_voronoi_areas,
    vertex_normals,
)
from workers.geometry.measures import (
    bounding_box,
    bounding_box_diagonal,
    face_areas,
    mean_edge_length,
)
from workers.geometry.neighbourhoods import (
    gaussian_weighted_averages,
    gaussian_weighted_averages_grid,
    grid_nodes,
    radius_pairs,
)
from workers.geometry.normalisation import itti_normalise, local_maxima, minmax_normalise

__all__ = [
    "boundary_edges",
    "boundary_vertices",
    "bounding_box",
    "bounding_box_diagonal",
    "cotangent_laplacian",
    "cotangent_weights",
    "face_areas",
    "gaussian_weighted_averages",
    "gaussian_weighted_averages_grid",
    "grid_nodes",
    "itti_normalise",
    "local_maxima",
    "mean_curvature",
    "mean_curvature_normal",
    "mean_edge_length",
    "minmax_normalise",
    "mixed_voronoi_areas",
    "one_ring",
    "radius_pairs",
    "referenced_vertices",
    "unique_edges",
    "vertex_adjacency",
    "vertex_normals",
]
