"""Training the visual-attention SVM (Sec. 3.4) from meshes with human fixations.

A dataset folder holds ``meshes/<name>.obj.gz`` (or ``.obj``, ``.ply``, ``.off``,
``.stl``) and ``fixations/<name>.txt.gz`` (or ``.txt``), the format of
``../shared/data/fandos-eyetracking``: whitespace-separated rows ``X Y Z Nx Ny Nz time
binTerm``. The rows with ``binTerm`` > 0.5 (the dataset's salient fixations) are the
object's human interest points (the paper's "ground truth points", Sec. 3.2); every
evaluated view of the mesh gives one ``(conspicuity maps, GTSmap)`` pair at the SVM's
200×200 size, and one SVM is trained on the pairs of all meshes ("one SVM for all the
objects", Sec. 3.4) — the model ``SALIENCE_ATTENTION_MODEL`` makes the service use for
new meshes.
"""

from __future__ import annotations

import gzip
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from workers.mesh.repair import prepare_surface
from workers.progress import Progress, null_progress, scaled
from workers.render import Renderer, mesh_colouring
from workers.saliency import lee2005
from workers.saliency.visual_attention.combine import ground_truth_map
from workers.saliency.visual_attention.conspicuity import compute_conspicuity_maps, resize
from workers.saliency.visual_attention.method import (
    Params,
    _render_view,
    train_pairs,
    visible_points,
)
from workers.saliency.visual_attention.params import MAP_NAMES
from workers.saliency.visual_attention.svm import AttentionSVM

_MESH_SUFFIXES = (".obj.gz", ".obj", ".ply", ".off", ".stl")


@dataclass
class Sample:
    """One object of a dataset: its name, mesh file and fixation file."""

    name: str
    mesh: Path
    fixations: Path


def find_samples(data_dir: str | Path) -> list[Sample]:
    """Every ``meshes/<name>.*`` with a ``fixations/<name>.txt[.gz]``, sorted by name.

    Raises
    ------
    ValueError
        The folder has no ``meshes``/``fixations`` pair.
    """
    root = Path(data_dir)
    out = []
    for path in sorted((root / "meshes").glob("*")):
        suffix = next((s for s in _MESH_SUFFIXES if path.name.endswith(s)), None)
        if suffix is None:
            continue
        name = path.name[: -len(suffix)]
        for fx in (root / "fixations" / f"{name}.txt.gz", root / "fixations" / f"{name}.txt"):
            if fx.exists():
                out.append(Sample(name, path, fx))
                break
    if not out:
        raise ValueError(f"{root} has no meshes/<name>.obj.gz with fixations/<name>.txt.gz")
    return out


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """A dataset mesh welded and cleaned as a job's (:func:`prepare_surface`): what the
    pipeline hands a method."""
    path = Path(path)
    if path.name.endswith(".gz"):
        with gzip.open(path) as fh:
            raw = trimesh.load(fh, file_type=path.name[:-3].rsplit(".", 1)[-1],
                               process=False, force="mesh")
    else:
        raw = trimesh.load(path, process=False, force="mesh")
    return prepare_surface(trimesh.Trimesh(raw.vertices, raw.faces, process=False)).mesh


def interest_points(path: str | Path, threshold: float = 0.5) -> NDArray[np.float64]:
    """(k, 3) positions of the fixation rows with ``binTerm`` > ``threshold``."""
    rows = np.loadtxt(path, ndmin=2)
    if rows.shape[1] < 8:
        raise ValueError(f"{path}: expected rows 'X Y Z Nx Ny Nz time binTerm'")
    return rows[rows[:, 7] > threshold, :3].astype(np.float64)


def view_pairs(
    mesh: trimesh.Trimesh,
    points: NDArray[np.float64],
    params: Params | None = None,
    progress: Progress = null_progress,
) -> list[tuple[dict, NDArray[np.float64]]]:
    """``(maps, gt)`` at ``svm_size`` for every evaluated view that sees a point.

    The maps are the nine conspicuity maps of the view (as :func:`analyse` renders it),
    the GTSmap is built from the interest points visible in the view (Sec. 3.2.2.1);
    both resized to the SVM's size (float32 maps, to keep many views in memory).
    """
    from workers.render import attention_views

    p = params or Params()
    progress(0.0, "curvature")
    curvature = np.clip(lee2005.compute(mesh, p.curvature, scaled(progress, 0.0, 0.2)).values,
                        0, 1)
    renderer = Renderer(mesh, up=p.up)
    colouring = mesh_colouring(mesh)
    vs = attention_views()
    sets = list(range(len(vs.sets))) if p.view_sets is None else p.view_sets
    used = np.unique(vs.sets[sets].ravel())
    out = []
    for i, g in enumerate(used):
        progress(0.2 + 0.8 * i / len(used), f"view {i + 1}/{len(used)}")
        az, el = vs.viewpoints[g]
        view = _render_view(renderer, colouring, curvature, float(az), float(el), p)
        pts = visible_points(view, points)
        if not len(pts):
            continue
        maps = compute_conspicuity_maps(view.rgb, view.mask, view.curvature, p)
        gt = ground_truth_map(pts, view.mask.shape, view.mask, p)
        out.append(({k: resize(maps[k], p.svm_size).astype(np.float32) for k in MAP_NAMES},
                    resize(gt, p.svm_size)))
    progress(1.0, "done")
    return out


def train_from_pairs(pairs: Sequence[tuple[dict, NDArray[np.float64]]],
                     params: Params | None = None) -> AttentionSVM:
    """One SVM for all the given views (Sec. 3.4), ``svm_max_samples`` pixels in all."""
    if not pairs:
        raise ValueError("no view sees an interest point: nothing to train on")
    return train_pairs(list(pairs), params or Params())


def train_from_folder(
    data_dir: str | Path,
    params: Params | None = None,
    exclude: Sequence[str] = (),
    progress: Progress = null_progress,
) -> tuple[AttentionSVM, list[dict]]:
    """Train one SVM on every object of ``data_dir`` except ``exclude``.

    Returns
    -------
    (model, summary)
        ``summary`` lists per object its name, vertices, interest points and views used.
    """
    p = params or Params()
    samples = [s for s in find_samples(data_dir) if s.name not in set(exclude)]
    if not samples:
        raise ValueError("every object of the dataset is excluded")
    pairs, summary = [], []
    for i, s in enumerate(samples):
        lo, hi = 0.9 * i / len(samples), 0.9 * (i + 1) / len(samples)
        progress(lo, s.name)
        mesh = load_mesh(s.mesh)
        pts = interest_points(s.fixations)
        got = view_pairs(mesh, pts, p, scaled(progress, lo, hi, prefix=f"{s.name}: "))
        pairs += got
        summary.append({"name": s.name, "vertices": len(mesh.vertices),
                        "interest_points": len(pts), "views": len(got)})
    progress(0.9, "svm training")
    model = train_from_pairs(pairs, p)
    progress(1.0, "done")
    return model, summary
