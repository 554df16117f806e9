"""Best viewpoints by visible saliency.

Bulbul et al. (001, Section 5.3): "we examine a spherical region around a 3D mesh
and the viewpoint in which the total saliency of all visible points reaches the
maximum is selected" — the same rule Lee et al. 2005 use. Works with any
per-vertex saliency map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workers.render.raycast import Renderer, _executor
from workers.render.views import ViewSets, attention_views, sphere_views

#: Image size of the visibility renders used to score views.
SCORE_SIZE = (96, 96)


#: Views whose visible saliency is within this fraction of the best tie with it.
TIE = 0.01


@dataclass(frozen=True)
class ViewScores:
    """Scores of candidate views.

    Attributes
    ----------
    viewpoints : (k, 2) float ndarray
        (azimuth, elevation) in degrees.
    scores : (k,) float ndarray
        Total saliency of the vertices visible from each view (001, Section 5.3).
    image_scores : (k,) float ndarray
        Saliency summed over the pixels of each view (the map interpolated at each
        pixel's hit; 000 Eq. 3 applied to the rendered map), the tie-break.
    """

    viewpoints: np.ndarray
    scores: np.ndarray
    image_scores: np.ndarray

    @property
    def best_index(self) -> int:
        """The view with the highest score; among those within :data:`TIE` of it,
        the one with the highest image score."""
        top = self.scores.max()
        tied = np.flatnonzero(self.scores >= top - TIE * abs(top))
        return int(tied[np.argmax(self.image_scores[tied])])

    @property
    def best(self) -> tuple[float, float]:
        """(azimuth, elevation) of the best view (:attr:`best_index`)."""
        az, el = self.viewpoints[self.best_index]
        return float(az), float(el)


def view_saliency(
    renderer: Renderer,
    saliency: np.ndarray,
    viewpoints: np.ndarray,
    size: tuple[int, int] = SCORE_SIZE,
    vertices: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Visible saliency of each viewpoint, by vertices and by pixels.

    Parameters
    ----------
    renderer : Renderer
    saliency : (n,) array
        Per-vertex values of ``renderer.mesh`` (any non-negative map).
    viewpoints : (k, 2) array
        (azimuth, elevation) in degrees.
    size : (width, height)
        Size of the visibility renders.
    vertices : (n,) bool array, optional
        Count only these vertices (and depth-test only them): the estimate that
        :func:`best_viewpoint` and :func:`best_view_set` prune candidates with.

    Returns
    -------
    vertex_scores, image_scores : (k,) float ndarrays
        The total saliency of the visible vertices, and the saliency summed over
        the render's pixels.

    Notes
    -----
    A vertex is visible from a view when a face it belongs to owns at least one
    pixel of that view's render (the renderer's face ids), or when it passes the
    depth test of :meth:`Renderer.visible_vertices` (so faces smaller than a
    pixel, which no pixel centre hits, do not drop out). Each visible vertex counts
    once, whatever its projected area: the "total saliency of all visible points"
    of 001, Section 5.3. The paper does not say how it samples the "spherical
    region"; :func:`sphere_views` spreads the candidates uniformly. Nor does it
    break ties, and they are common: every view that sees a whole salient region
    scores the same when the rest of the map is flat. :class:`ViewScores` then
    prefers the view in which the saliency covers the most pixels, the one that
    faces the region.
    """
    s = np.asarray(saliency, dtype=np.float64)
    if s.shape != (len(renderer.vertices),):
        raise ValueError(f"saliency has shape {s.shape}, expected ({len(renderer.vertices)},)")
    w, h = size
    views = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 2)
    by_vertex, by_pixel = np.empty(len(views)), np.empty(len(views))

    # With ``vertices``, only the used ones among them are tested and counted: the
    # depth test and the sum then visit the subset alone, not every vertex.
    tested = None if vertices is None else np.flatnonzero(renderer._used & vertices)

    def score(i: int) -> None:
        hits = renderer.cast(renderer.camera(views[i, 0], views[i, 1], w, h))
        by_vertex[i] = renderer.visible_sum(hits, s, tested=tested)[1]
        m = hits.mask
        corners = s[renderer.faces[hits.face[m]]]
        by_pixel[i] = np.einsum("kj,kj->", hits.barycentric[m].astype(np.float64), corners)

    renderer.vertex_normals  # noqa: B018 - computed once, before the threads share it
    # Views on the render threads: a small view's rays are one chunk, cast on one
    # thread, and the depth test releases the GIL, so views run side by side.
    list(_executor("views").map(score, range(len(views))))
    return by_vertex, by_pixel


#: Meshes with more vertices than this prune candidate views on an estimate first
#: in :func:`best_viewpoint` with ``prune``: every mesh, as the estimate's cheaper
#: renders pay for themselves at every size and chose the full rule's view on every
#: mesh measured (``benchmarks/results/view_pruning.md``).
PRUNE_VIEW_VERTICES = 0
#: The same for view sets (:func:`best_view_set` with ``prune``): only large meshes,
#: as most of the sets' views fall within the band and smaller meshes gain nothing
#: (same file).
PRUNE_VERTICES = 150_000
#: The estimate counts (and depth-tests) a random subset of about this many vertices,
#: on renders of half the scoring size.
PRUNE_SAMPLE = 100_000
#: Candidates whose estimate is within this fraction of the best estimate are scored
#: in full (ten times the tie tolerance :data:`TIE`).
PRUNE_BAND = 0.1


def _estimate_keep(renderer: Renderer, saliency: np.ndarray, views: np.ndarray,
                   size: tuple[int, int], sets: np.ndarray | None = None) -> np.ndarray:
    """Indices of the views (or, with ``sets``, of the sets) worth scoring in full:
    those whose score on half-size renders, counting a random subset of the vertices,
    is within :data:`PRUNE_BAND` of the best such score."""
    n = len(renderer.vertices)
    subset = np.random.default_rng(0).random(n) < PRUNE_SAMPLE / n
    half = (max(16, size[0] // 2), max(16, size[1] // 2))
    est, _ = view_saliency(renderer, saliency, views, half, vertices=subset)
    if sets is not None:
        est = est[sets].mean(axis=1)
    return np.flatnonzero(est >= est.max() - PRUNE_BAND * abs(est.max()))


def best_viewpoint(
    renderer: Renderer,
    saliency: np.ndarray,
    viewpoints: np.ndarray | None = None,
    size: tuple[int, int] = SCORE_SIZE,
    prune: bool = False,
) -> ViewScores:
    """The view maximising the total visible saliency (001, Section 5.3).

    ``viewpoints`` defaults to :func:`sphere_views` (100 views spread uniformly
    over the sphere: the paper's "spherical region around a 3D mesh"). Ties are
    broken as :class:`ViewScores` says.

    ``prune`` (on meshes of more than :data:`PRUNE_VIEW_VERTICES` vertices): score every
    candidate first on an estimate (half-size renders, a random subset of
    :data:`PRUNE_SAMPLE` vertices), then in full only those within
    :data:`PRUNE_BAND` of the best estimate; the others get score −inf. The choice is
    the full rule's unless the estimate misses the best view by more than the band.
    """
    views = sphere_views() if viewpoints is None else np.asarray(viewpoints, dtype=np.float64)
    if not prune or len(renderer.vertices) <= PRUNE_VIEW_VERTICES:
        return ViewScores(views, *view_saliency(renderer, saliency, views, size))
    keep = _estimate_keep(renderer, saliency, views, size)
    scores, image = np.full(len(views), -np.inf), np.full(len(views), -np.inf)
    scores[keep], image[keep] = view_saliency(renderer, saliency, views[keep], size)
    return ViewScores(views, scores, image)


@dataclass(frozen=True)
class SetScores:
    """Scores of view sets: ``view_scores`` per viewpoint, ``set_scores`` the mean
    over each set's members, ``best_set`` the highest-scoring set's index."""

    views: ViewSets
    view_scores: np.ndarray
    set_scores: np.ndarray
    set_image_scores: np.ndarray

    @property
    def best_set(self) -> int:
        """Highest mean visible saliency; ties (within :data:`TIE`) broken by the
        mean image score, as for single views."""
        top = self.set_scores.max()
        tied = np.flatnonzero(self.set_scores >= top - TIE * abs(top))
        return int(tied[np.argmax(self.set_image_scores[tied])])

    @property
    def best_viewpoints(self) -> np.ndarray:
        """(4, 2) (azimuth, elevation) of the best set, in the set's order."""
        return self.views.viewpoints[self.views.sets[self.best_set]]


def best_view_set(
    renderer: Renderer,
    saliency: np.ndarray,
    views: ViewSets | None = None,
    size: tuple[int, int] = SCORE_SIZE,
    prune: bool = False,
) -> SetScores:
    """The set of views (default: the 18 sets of :func:`attention_views`) whose
    mean visible saliency is highest — 000, Section 3.5's "set of viewpoints with
    the highest average level of saliency", scored here by any per-vertex map
    (the visual-attention method scores with its own image maps, 000 Eq. 3).

    ``prune`` (on meshes of more than :data:`PRUNE_VERTICES` vertices): as for
    :func:`best_viewpoint`, by set (the views of the sets within the band are scored
    in full; the other views get −inf)."""
    views = views or attention_views()
    if prune and len(renderer.vertices) > PRUNE_VERTICES:
        keep_sets = _estimate_keep(renderer, saliency, views.viewpoints, size, views.sets)
        keep = np.unique(views.sets[keep_sets].ravel())
        scores = np.full(len(views.viewpoints), -np.inf)
        image = np.full(len(views.viewpoints), -np.inf)
        scores[keep], image[keep] = view_saliency(renderer, saliency, views.viewpoints[keep],
                                                  size)
    else:
        scores, image = view_saliency(renderer, saliency, views.viewpoints, size)
    return SetScores(views, scores, scores[views.sets].mean(axis=1),
                     image[views.sets].mean(axis=1))
