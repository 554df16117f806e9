"""Saliency-guided mesh segmentation by an MRF over scale labels (002 Sec. 5.2).

Every vertex p gets a label: 0 (non-salient) or s ∈ {1, …, S}, a scale of a
multi-scale saliency map M̃_p(s) (spectral: the five DoG scales of 002 Sec. 3;
lee2005: its five centre-surround scales), minimising (002 Eq. 20)::

    E(s) = Σ_p E_p(s_p) + β Σ_p Σ_{q ∈ N_p} E_pq(s_p, s_q)
    E_p(s)  = |M̃_p(s) − max_s M̃_p(s)| + τ          (Eq. 21, plus τ; s ≥ 1)
    E_p(0)  = max_s M̃_p(s)
    E_pq(s_p, s_q) = 1 if s_p ≠ s_q else 0           (Eq. 22, Potts)

by α-expansion graph cuts (Boykov, Veksler, Zabih 2001): each expansion move is one
binary s–t min cut (Kolmogorov & Zabih 2004's construction, built with vectorised
array calls) solved by PyMaxflow's Boykov–Kolmogorov max-flow. Salient vertices are
those with a scale label; the scale label says at which scale the vertex's region
is salient.

Readings and deviations (the paper gives no β, no normalisation, and writes the
neighbourhood as N_p(s), "the neighbourhood of p at scale s as used in Gaussian
filtering in Section 3"):

- **The non-salient label.** The paper labels with the five scales only and calls
  the label most vertices take non-salient. 002 Eq. 21 compares a vertex's scales with
  one another and never with other vertices, so which scale wins says nothing about
  how salient the vertex is: on a sphere with one bump, spectral's and lee2005's
  bumps take the same arg-max scale as most of the sphere, and the majority-label
  rule leaves the bump non-salient (``benchmarks/results/segmentation.md``). We add
  label 0 with cost max_s M̃_p(s) and give every scale label 002 Eq. 21's cost plus τ
  (``Params.level``): on its own a vertex is salient where its largest scale
  saliency exceeds τ, at its arg-max scale (Eq. 21's label); the Potts term then
  makes the labelling consistent over neighbourhoods, which is what the paper's MRF
  is for ("a point is labeled as salient no matter how low its saliency value is,
  if all its neighbours are salient").
- **Neighbourhood.** α-expansion needs one graph for every label, so N_p is the
  Gaussian neighbourhood of 002 Sec. 3 at its finest scale, whatever the method: the
  ball of radius 2.5√t_1 = 2.5ε, ε = 0.2 % of the bounding-box diagonal
  (:data:`NEIGHBOURHOOD`), together with the 1-ring, so that a coarse mesh whose
  edges are longer than that radius still has neighbours. (lee2005's own finest
  neighbourhood, 2σ_1 = 1.2 % of the diagonal, holds several times as many pairs and
  makes the cuts much slower; ``benchmarks/results/docstring_measurements.md``.)
- **Units.** The maps are divided by the mean over vertices of max_s M̃_p(s), so
  E_p and τ are in units of a typical vertex's largest scale saliency whatever the
  method and mesh; each ordered pair (p, q ∈ N_p) costs β / n̄ with n̄ the mean
  neighbourhood size, so that a vertex whose whole neighbourhood disagrees with it
  pays β on its own side (and about β again on its neighbours' sides) whatever the
  mesh resolution. Defaults β = 3, τ = 1.5 (chosen on a noisy sphere with a bump,
  ``benchmarks/results/segmentation.md``).
- Vertices no face references take no part (label −1, not salient).
"""

from __future__ import annotations

from dataclasses import dataclass

import maxflow
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from workers.geometry.connectivity import referenced_vertices, unique_edges
from workers.geometry.measures import bounding_box_diagonal

#: Radius of N_p as a fraction of the bounding-box diagonal: 002 Sec. 3.1–3.2's finest
#: Gaussian neighbourhood, 2.5√t_1 with t_1 = ε², ε = 0.2 % of the diagonal.
NEIGHBOURHOOD = 2.5 * 0.002

# An expansion move is kept only if it lowers the energy by more than this fraction.
_RELATIVE_GAIN = 1e-9
# The cycles stop once a whole cycle lowers the energy by less than this fraction of it.
CYCLE_GAIN = 1e-4


class Params(BaseModel):
    """Parameters of the MRF segmentation (002 Sec. 5.2)."""

    model_config = ConfigDict(extra="forbid")

    beta: float = Field(
        default=3.0,
        ge=0.0,
        le=1000.0,
        description=(
            "β of 002 Eq. 20: weight of the label-consistency term against the "
            "observation term (both normalised, see the module notes); 0 = every vertex "
            "takes its arg-max scale."
        ),
    )
    level: float = Field(
        default=1.5,
        ge=0.0,
        le=100.0,
        description=(
            "τ: a vertex leans salient where its largest scale saliency exceeds τ times "
            "the mesh's mean of it (see the module notes)."
        ),
    )
    max_cycles: int = Field(
        default=5,
        ge=1,
        le=100,
        description="At most this many α-expansion cycles over all labels (stops earlier "
                    "when a cycle lowers the energy no more).",
    )


@dataclass(frozen=True)
class Segmentation:
    """The MRF's labelling of one mesh.

    Attributes
    ----------
    labels : (n,) int64
        0 for non-salient, s = 1 … S for salient at scale s (−1 where no face
        references the vertex).
    salient : (n,) bool
        Vertices with a scale label.
    energy : float
        E(s) of the result (normalised units).
    cycles : int
        α-expansion cycles run.
    """

    labels: NDArray[np.int64]
    salient: NDArray[np.bool_]
    energy: float
    cycles: int


def neighbour_pairs(vertices: NDArray[np.float64], faces: NDArray[np.int64],
                    radius: float) -> NDArray[np.int64]:
    """Unordered pairs (i < j) closer than ``radius``, together with the mesh edges:
    the ball's pairs, then the edges longer than the radius (the others are among the
    ball's pairs already), each pair once."""
    n = len(vertices)
    edges = np.sort(unique_edges(faces).astype(np.int64), axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    if not (radius > 0 and n > 1):
        return edges
    # N(v, d) is an open ball (as in workers.geometry.neighbourhoods.radius_pairs);
    # scipy's query_pairs keeps distance <= d, the boundary is measure-zero.
    ball = cKDTree(vertices).query_pairs(radius, output_type="ndarray").astype(np.int64)
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    return np.concatenate([ball, edges[length > radius]])


def observation_costs(scale_maps: NDArray[np.float64], level: float) -> NDArray[np.float64]:
    """E_p(l) for every vertex and label, (n, S + 1): column 0 the non-salient label,
    column s 002 Eq. 21 plus τ; in units of the mean over vertices of max_s M̃_p(s)."""
    m = np.asarray(scale_maps, dtype=np.float64).T  # (n, S)
    top = m.max(axis=1, keepdims=True)
    unit = float(top.mean())
    if not unit > 0:
        unit = 1.0
    # |M̃_p(s) − max_s M̃_p(s)| (Eq. 21; the max is never exceeded)
    return np.concatenate([top, top - m + level * unit], axis=1) / unit


def alpha_expansion(unary: NDArray[np.float64], pairs: NDArray[np.int64],
                    weights: NDArray[np.float64], labels: NDArray[np.int64],
                    max_cycles: int) -> tuple[NDArray[np.int64], float, int]:
    """Minimise Σ_p unary[p, s_p] + Σ_(p,q) weights·[s_p ≠ s_q] by α-expansion.

    Each move (one label α) is a binary problem x_p ∈ {keep, take α} whose pairwise
    terms are submodular for the Potts metric; it is represented as an s–t graph
    (Kolmogorov & Zabih 2004) and cut by PyMaxflow. A move is accepted if it lowers
    the energy; a cycle visits every label once, and the cycles stop when one lowers
    the energy by less than :data:`CYCLE_GAIN` of it (Boykov et al. run them to no
    improvement at all; the last cycles move a few hundred labels of 10⁵ and the energy
    by under 10⁻⁴, ``benchmarks/results/segmentation.md``). Returns the labels, the
    energy and the number of cycles run.
    """
    n, n_labels = unary.shape
    i, j = pairs[:, 0], pairs[:, 1]
    rows = np.arange(n)

    def energy(lab):
        return float(unary[rows, lab].sum() + weights[lab[i] != lab[j]].sum())

    best = energy(labels)
    # A label that no vertex observes best and none holds would only be taken for the
    # sake of its neighbours, who do not hold it either: its moves are skipped.
    candidates = np.flatnonzero(np.bincount(np.argmin(unary, axis=1), minlength=n_labels)
                                + np.bincount(labels, minlength=n_labels))
    cycles = 0
    for cycles in range(1, max_cycles + 1):  # noqa: B007 (the count is returned)
        improved = False
        before = best
        for alpha in candidates:
            fp, fq = labels[i], labels[j]
            a = weights * (fp != fq)  # E(keep, keep)
            b = weights * (fp != alpha)  # E(keep, α)
            c = weights * (fq != alpha)  # E(α, keep)
            # E = a + (c − a)·x_p + (0 − c)·x_q + (b + c − a)·(1 − x_p)·x_q
            take = unary[:, alpha] + np.bincount(i, c - a, n) - np.bincount(j, c, n)
            keep = unary[rows, labels]
            g = maxflow.Graph[float](n, len(i))
            nodes = g.add_nodes(n)
            g.add_grid_tedges(nodes, take, keep)  # sink side (x = 1) pays `take`
            g.add_edges(i, j, b + c - a, np.zeros(len(i)))  # cut when x_p = 0, x_q = 1
            g.maxflow()
            x = g.get_grid_segments(nodes)
            if not x.any():
                continue
            proposal = np.where(x, alpha, labels)
            e = energy(proposal)
            if e < best - _RELATIVE_GAIN * max(abs(best), 1.0):
                labels, best, improved = proposal, e, True
        if not improved or before - best < CYCLE_GAIN * max(abs(before), 1.0):
            break
    return labels, best, cycles


def segment(vertices: NDArray[np.float64], faces: NDArray[np.int64],
            scale_maps: NDArray[np.float64], params: Params | None = None) -> Segmentation:
    """Salient / non-salient segmentation of a mesh from its per-scale saliency maps.

    Parameters
    ----------
    vertices, faces : the mesh the maps live on
    scale_maps : (S, n) array
        M̃_p(s), one row per scale (``SaliencyResult.scales``).
    params : Params, optional

    Returns
    -------
    Segmentation
    """
    p = params or Params()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    maps = np.asarray(scale_maps, dtype=np.float64)
    if maps.ndim != 2 or maps.shape[1] != len(v):
        raise ValueError(f"scale maps must have shape (S, {len(v)}), got {maps.shape}")
    used = referenced_vertices(f, len(v))
    idx = np.flatnonzero(used)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[idx] = np.arange(len(idx))
    sub_v, sub_f = v[idx], remap[f]
    unary = observation_costs(maps[:, idx], p.level)
    start = np.argmin(unary, axis=1)  # on its own: the arg-max scale, or 0 below τ
    pairs = neighbour_pairs(sub_v, sub_f, NEIGHBOURHOOD * bounding_box_diagonal(sub_v))
    n_bar = 2.0 * len(pairs) / max(len(idx), 1)
    weights = np.full(len(pairs), 2.0 * p.beta / max(n_bar, 1e-12))  # β/n̄ per ordered pair
    if p.beta > 0 and len(pairs):
        sub_labels, e, cycles = alpha_expansion(unary, pairs, weights, start, p.max_cycles)
    else:
        sub_labels, cycles = start, 0
        e = float(unary[np.arange(len(idx)), start].sum())
    labels = np.full(len(v), -1, dtype=np.int64)
    labels[idx] = sub_labels
    return Segmentation(labels, labels > 0, e, cycles)
