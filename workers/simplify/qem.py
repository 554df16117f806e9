"""Plain quadric-error simplification with fast-simplification (the baseline)."""

from __future__ import annotations

import fast_simplification
import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, Field

from workers.progress import Progress, null_progress
from workers.simplify import SimplifiedMesh, Simplifier, register


class Params(BaseModel):
    """Parameters of fast-simplification's QEM (its own defaults)."""

    model_config = ConfigDict(extra="forbid")

    aggressiveness: float = Field(
        default=7.0,
        ge=0.0,
        le=10.0,
        description=(
            "fast-simplification's `agg`: how fast its error threshold grows per pass "
            "(library default 7; lower is slower and closer to greedy QEM)."
        ),
    )
    preserve_border: bool = Field(
        default=False,
        description="Forbid collapses that move open-boundary vertices (fast-simplification).",
    )


def simplify(
    mesh: trimesh.Trimesh,
    saliency: np.ndarray | None,
    target_faces: int,
    params: Params | None = None,
    progress: Progress = null_progress,
) -> SimplifiedMesh:
    """Simplify with fast-simplification's quadric edge collapse.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Welded surface.
    saliency : (n,) ndarray or None
        Optional; only carried to the output (mean over each merged cluster).
    target_faces : int
    params : Params, optional
    progress : callable

    Returns
    -------
    SimplifiedMesh

    References
    ----------
    .. [1] M. Garland and P. S. Heckbert, "Surface simplification using quadric
       error metrics", SIGGRAPH 1997.
    .. [2] S. Forstmann, "Fast Quadric Mesh Simplification" (the algorithm
       fast-simplification wraps: threshold passes instead of a global heap).

    Notes
    -----
    fast-simplification does not sort collapses globally; it sweeps all edges
    with a growing error threshold. It neither checks the link condition nor
    guarantees manifold output (FINDINGS): igea subdivided to 1.07M faces → 10 %
    gives one non-manifold edge. This is reported, not repaired: every LOD's
    error report carries ``topology`` (non-manifold and boundary edge counts,
    :func:`workers.metrics.edge_topology`); the engine-based simplifiers keep a
    manifold input manifold. ``source`` comes from its collapse
    history (``[i0, i1]``: i1 merged into i0); a vertex's carried saliency is the
    mean over the input vertices merged into it.

    Targets: fast-simplification's passes stop after 100 thresholds or when no
    collapse passes its own tests, and on some meshes that is far above the
    target (the CAD part ``featuretype.STL`` of trimesh's test models, 3,476
    faces: it stops at 1,202 faces for targets of 695 and 174, with
    ``aggressiveness`` 3 or 7, at the mesh's own or unit scale; a built cylinder
    it leaves untouched). When its result has more than 1 % more faces
    than the target, the shared engine (:mod:`workers.simplify.engine`) goes on
    from there with plain quadrics (unit weights, no saliency in the key) to the
    target, and the LOD's report says so in its ``notes``.
    """
    params = params or Params()
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    n = len(vertices)
    target = int(target_faces)
    progress(0.0, "qem")
    if target >= len(faces):
        sal = np.zeros(n) if saliency is None else np.clip(np.asarray(saliency, float), 0, 1)
        return SimplifiedMesh(vertices.copy(), faces.copy(), sal, np.arange(n, dtype=np.int64))
    points, out_faces, collapses = fast_simplification.simplify(
        vertices,
        faces,
        target_count=max(target, 1),
        agg=params.aggressiveness,
        preserve_border=params.preserve_border,
        return_collapses=True,
    )
    collapses = np.asarray(collapses, dtype=np.int64).reshape(-1, 2)
    root = np.arange(n, dtype=np.int64)
    root[collapses[:, 1]] = collapses[:, 0]
    while True:  # pointer jumping to each vertex's final survivor
        nxt = root[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    merged = np.zeros(n, dtype=bool)
    merged[collapses[:, 1]] = True
    survivors = np.flatnonzero(~merged)
    if len(survivors) != len(points):
        # Vertices dropped without a recorded collapse: recover the map by replay.
        _, _, mapping = fast_simplification.replay_simplification(
            vertices.astype(np.float32), faces, collapses
        )
        survivors = np.full(len(points), -1, dtype=np.int64)
        keep = (mapping >= 0) & ~merged
        survivors[mapping[keep]] = np.flatnonzero(keep)
    out_index = np.full(n, -1, dtype=np.int64)
    out_index[survivors] = np.arange(len(survivors))
    if saliency is None:
        sal = np.zeros(len(points))
    else:
        s = np.clip(np.asarray(saliency, dtype=np.float64), 0.0, 1.0)
        cluster = out_index[root]
        ok = cluster >= 0
        total = np.bincount(cluster[ok], weights=s[ok], minlength=len(points))
        count = np.bincount(cluster[ok], minlength=len(points))
        sal = np.where(count > 0, total / np.maximum(count, 1), s[np.maximum(survivors, 0)])
    out = SimplifiedMesh(
        vertices=np.asarray(points, dtype=np.float64),
        faces=np.asarray(out_faces, dtype=np.int64).reshape(-1, 3),
        saliency=np.clip(sal, 0.0, 1.0),
        source=survivors.astype(np.int64),
    )
    if len(out.faces) > _TARGET_SLACK * target:
        out = _finish_with_engine(out, target, progress)
    progress(1.0, "qem")
    return out


# fast-simplification's result counts as on target up to this factor above it.
_TARGET_SLACK = 1.01


def _finish_with_engine(lod: SimplifiedMesh, target: int, progress: Progress) -> SimplifiedMesh:
    """Plain QEM (the shared engine, unit weights) from where fast-simplification stopped."""
    from workers.simplify.engine import FLIP_COS, collapse

    stopped = len(lod.faces)
    progress(0.9, f"qem: fast-simplification stopped at {stopped} faces; finishing")
    r = collapse(lod.vertices, lod.faces, [target], saliency=lod.saliency, flip_cos=FLIP_COS)[0]
    note = (f"fast-simplification stopped at {stopped} faces (target {target}); the "
            f"engine's plain QEM removed the rest, to {len(r.faces)}")  # fmt: skip
    return SimplifiedMesh(r.vertices, r.faces, r.saliency, lod.source[r.source], notes=[note])


SIMPLIFIER = register(
    Simplifier(
        name="qem",
        params=Params,
        simplify=simplify,
        title="Quadric error metrics (fast-simplification)",
        reference="Garland & Heckbert, SIGGRAPH 1997; Forstmann's Fast Quadric Mesh "
        "Simplification (fast-simplification 0.2)",
        needs_saliency=False,
    )
)
