"""Cascaded level-of-detail chains."""

from __future__ import annotations

import numpy as np
import trimesh
from pydantic import BaseModel

from workers.progress import Progress, null_progress, scaled
from workers.simplify import SimplifiedMesh, Simplifier


def lod_chain(
    mesh: trimesh.Trimesh,
    saliency: np.ndarray | None,
    targets: list[int],
    simplifier: Simplifier,
    params: BaseModel | None = None,
    progress: Progress = null_progress,
    wedges: np.ndarray | None = None,
) -> list[SimplifiedMesh]:
    """A chain of LODs, each simplified from the previous one.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Welded surface.
    saliency : (n,) ndarray in [0, 1] or None
    targets : list of int
        Face counts; returned in the given order, computed finest first.
    simplifier : Simplifier
        From :func:`workers.simplify.get`.
    params : pydantic model, optional
        The simplifier's ``Params`` (its defaults when omitted).
    progress : callable
    wedges : (faces, 3) int array, optional
        Corner wedges of ``mesh`` (:func:`workers.simplify.attributes.surface_wedges`):
        simplifiers with a ``chain`` keep the attribute seams they describe;
        ``qem`` (fast-simplification) cannot and ignores them.

    Returns
    -------
    list of SimplifiedMesh
        One per target, in the order of ``targets``. Each level's ``source``
        refers to ``mesh``'s vertices (composed through the coarser steps).

    Notes
    -----
    Simplifiers with a ``chain`` (the engine-based ones) produce all levels in
    one continuous collapse run, snapshotting at each target, so a level's
    quadrics carry everything merged into it — the same as simplifying each
    level from the previous one with its accumulated quadrics, at the cost of
    the finest level alone. Others (``qem``) are called level after level on
    the previous level's output, with its carried saliency.
    """
    params = params or simplifier.params()
    if not targets:
        return []
    order = sorted(range(len(targets)), key=lambda i: -int(targets[i]))
    ordered = [int(targets[i]) for i in order]
    if simplifier.chain is not None:
        levels = simplifier.chain(mesh, saliency, ordered, params, progress, wedges=wedges)
    else:
        levels = []
        current, current_sal = mesh, saliency
        to_input = np.arange(len(mesh.vertices), dtype=np.int64)
        for k, target in enumerate(ordered):
            step = scaled(progress, k / len(ordered), (k + 1) / len(ordered), f"level {k + 1}: ")
            lod = simplifier.simplify(current, current_sal, target, params, step)
            lod.source = to_input[lod.source]
            levels.append(lod)
            current = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
            current_sal = lod.saliency if saliency is not None else None
            to_input = lod.source
    out: list[SimplifiedMesh | None] = [None] * len(targets)
    for rank, i in enumerate(order):
        out[i] = levels[rank]
    return out  # type: ignore[return-value]
