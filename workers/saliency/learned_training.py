"""Training the ``learned`` model from meshes with eye-fixation files.

A data folder holds ``meshes/<name>.obj[.gz]`` (or .ply/.off/.stl) and
``fixations/<name>.txt[.gz]`` with rows ``X Y Z Nx Ny Nz time binTerm`` in the mesh's
frame (the layout of A. Fandos' VR eye-tracking set). Each mesh is loaded as a job
loads it (``process=False``, then the pipeline's ``prepare_surface``); every row goes
to its nearest welded vertex (k-d tree); a vertex with several rows takes their mean
``time`` and the max ``binTerm``. Features are computed exactly as the method computes
them (same proxy rule), so a mesh trains on what inference will see.

A fixation file without a mesh (``fixations/<name>.txt[.gz]`` only: the data's 26
point sets) trains too: its rows are points with normals (duplicates merged), whose
point-computable features (:func:`workers.saliency.learned_features.point_rows`) are
filled and the rest left NaN; it weighs :data:`POINT_SET_WEIGHT` of a mesh.

The target is each mesh's √time standardised within the mesh, (√time − mean) / std.
Standardised, because the scores (AUC, LCC) compare values within one object: an
object's overall level and spread of fixation time, which its geometry cannot predict,
is taken out of the target instead of being fitted by the trees. √ compresses the few
long fixation times that would otherwise dominate the squared error.
The model turns its output back into time (up to scale) with the median over the
training sets of where 0 lies on that scale (:func:`sqrt_zero`). Every mesh
contributes the same number of sampled rows and the same total weight. The sample and
the trees use fixed seeds
(:data:`workers.saliency.learned_model.GBT_SETTINGS`) and the fit runs on one
thread: the same data gives the same file, byte for byte, on any machine.
"""

from __future__ import annotations

import gzip
import hashlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from workers.progress import Progress, null_progress

#: Rows sampled per mesh for training (all of them when fewer).
ROWS_PER_MESH = 1500
#: Weight of a point-only fixation set relative to a mesh.
POINT_SET_WEIGHT = 2.0
_MESH_SUFFIXES = (".obj.gz", ".obj", ".ply", ".off", ".stl")


@dataclass(frozen=True)
class Sample:
    name: str
    mesh: Path
    fixations: Path


@dataclass(frozen=True)
class PointSample:
    name: str
    fixations: Path


@dataclass
class Prepared:
    """One mesh's features (rows of its welded, referenced vertices) and fixations."""

    name: str
    features: NDArray[np.float32]
    vertices: NDArray[np.int64]  # rows of ``features`` that received a fixation row
    time: NDArray[np.float64]
    positive: NDArray[np.bool_]
    digest: str
    weight: float = 1.0


def find_samples(data_dir: str | Path) -> list[Sample]:
    """Every mesh of ``data_dir/meshes`` that has a fixation file, sorted by name."""
    root = Path(data_dir)
    out = []
    for path in sorted((root / "meshes").glob("*")):
        suffix = next((s for s in _MESH_SUFFIXES if path.name.endswith(s)), None)
        if suffix is None:
            continue
        name = path.name[: -len(suffix)]
        fix = next((p for p in (root / "fixations" / f"{name}.txt.gz",
                                root / "fixations" / f"{name}.txt") if p.is_file()), None)
        if fix is not None:
            out.append(Sample(name, path, fix))
    return out


def _fixation_files(root: Path) -> dict[str, Path]:
    out = {}
    for path in sorted((root / "fixations").glob("*")):
        for suffix in (".txt.gz", ".txt"):
            if path.name.endswith(suffix):
                out.setdefault(path.name[: -len(suffix)], path)
    return out


def find_point_samples(data_dir: str | Path) -> list[PointSample]:
    """Every fixation file of ``data_dir/fixations`` without a mesh, sorted by name."""
    root = Path(data_dir)
    meshes = {s.name for s in find_samples(root)}
    return [PointSample(name, path) for name, path in _fixation_files(root).items()
            if name not in meshes]


def load_mesh(path: Path) -> trimesh.Trimesh:
    """A mesh file as a job sees it: loaded with ``process=False``, welded and cleaned,
    restricted to its referenced vertices."""
    from workers.mesh.repair import prepare_surface

    if path.name.endswith(".gz"):
        with gzip.open(path) as fh:
            raw = trimesh.load(fh, file_type=path.name[:-3].rsplit(".", 1)[-1], process=False,
                               force="mesh")
    else:
        raw = trimesh.load(path, process=False, force="mesh")
    mesh = prepare_surface(trimesh.Trimesh(raw.vertices, raw.faces, process=False)).mesh
    used = np.zeros(len(mesh.vertices), dtype=bool)
    used[mesh.faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return trimesh.Trimesh(mesh.vertices[used], remap[mesh.faces], process=False)


def load_fixations(path: Path) -> NDArray[np.float64]:
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] < 8:
        raise ValueError(f"{path}: expected 8 columns X Y Z Nx Ny Nz time binTerm")
    return rows


def fixations_on_vertices(vertices: NDArray, rows: NDArray):
    """(vertex ids, mean time, any binTerm > 0.5) of the vertices that receive a row."""
    nearest = cKDTree(vertices).query(rows[:, :3])[1]
    verts, inverse = np.unique(nearest, return_inverse=True)
    counts = np.bincount(inverse)
    time_mean = np.bincount(inverse, weights=rows[:, 6]) / counts
    positive = np.zeros(len(verts), dtype=bool)
    np.logical_or.at(positive, inverse, rows[:, 7] > 0.5)
    return verts.astype(np.int64), time_mean, positive


def mesh_features(mesh: trimesh.Trimesh, up=(0.0, 1.0, 0.0), front=(0.0, 0.0, 1.0),
                  proxy_vertices: int | None = None) -> NDArray[np.float32]:
    """Per-vertex features of a referenced surface as the method computes them (on the
    QEM proxy above ``proxy_vertices``, copied to each vertex from its nearest proxy
    vertex)."""
    from workers.geometry.proxy import build_proxy
    from workers.saliency.learned import Params
    from workers.saliency.learned_features import vertex_features

    limit = proxy_vertices or Params().proxy_vertices
    proxy = build_proxy(mesh.vertices, mesh.faces, limit)
    x = vertex_features(proxy.vertices, proxy.faces, up, front)
    return x if proxy.identity else x[proxy.nearest]


def prepare(sample: Sample) -> Prepared:
    mesh = load_mesh(sample.mesh)
    rows = load_fixations(sample.fixations)
    verts, t, pos = fixations_on_vertices(mesh.vertices, rows)
    digest = hashlib.sha256(sample.mesh.read_bytes() + sample.fixations.read_bytes()).hexdigest()
    return Prepared(sample.name, mesh_features(mesh), verts, t, pos, digest)


def prepare_points(sample: PointSample) -> Prepared:
    """A point-only fixation set: its distinct points (normals of duplicates summed)
    as the "vertices" every row maps to."""
    from workers.saliency.learned_features import point_rows

    rows = load_fixations(sample.fixations)
    points, inverse = np.unique(rows[:, :3], axis=0, return_inverse=True)
    unit = rows[:, 3:6] / np.maximum(np.linalg.norm(rows[:, 3:6], axis=1, keepdims=True), 1e-12)
    normals = np.zeros_like(points)
    np.add.at(normals, inverse.ravel(), unit)
    verts, t, pos = fixations_on_vertices(points, rows)
    digest = hashlib.sha256(sample.fixations.read_bytes()).hexdigest()
    return Prepared(sample.name, point_rows(points, normals), verts, t, pos, digest,
                    weight=POINT_SET_WEIGHT)


def target(time: NDArray[np.float64]) -> NDArray[np.float64]:
    """The regression target of one mesh: √time standardised within the mesh,
    (√time − mean) / std (0 where the time is constant)."""
    r = np.sqrt(np.maximum(time, 0.0))
    sd = float(r.std())
    return (r - r.mean()) / sd if sd > 0 else np.zeros_like(r)


def sqrt_zero(times: Iterable[NDArray[np.float64]]) -> float:
    """Where time 0 lies on :func:`target`'s scale, −(0 − mean) / std of √time: the
    median over the training sets (the model turns its output back into time with it)."""
    ratios = []
    for time in times:
        r = np.sqrt(np.maximum(time, 0.0))
        if r.std() > 0:
            ratios.append(float(r.mean() / r.std()))
    return float(np.median(ratios)) if ratios else 0.0


def fit(prepared: Iterable[Prepared], exclude: Iterable[str] = ()):
    """Gradient-boosted trees on every prepared mesh not in ``exclude``; a
    :class:`~workers.saliency.learned_model.TreeModel`."""
    from sklearn.ensemble import HistGradientBoostingRegressor
    from threadpoolctl import threadpool_limits

    from workers.saliency.learned_features import FEATURE_NAMES
    from workers.saliency.learned_model import GBT_SETTINGS, TreeModel

    skip = set(exclude)
    xs, ys, ws, used, times = [], [], [], [], []
    for p in sorted(prepared, key=lambda p: p.name):
        if p.name in skip:
            continue
        # A per-mesh seed from its name: the rows one mesh contributes do not depend on
        # which other meshes are in the set.
        seed = int.from_bytes(hashlib.sha256(p.name.encode()).digest()[:4], "little")
        n = len(p.vertices)
        idx = np.sort(np.random.default_rng(seed).choice(n, min(ROWS_PER_MESH, n),
                                                         replace=False))
        xs.append(p.features[p.vertices[idx]])
        ys.append(target(p.time)[idx])
        times.append(p.time)
        ws.append(np.full(len(idx), p.weight * ROWS_PER_MESH / len(idx)))
        used.append({"name": p.name, "rows": int(len(idx)), "sha256": p.digest,
                     "weight": p.weight})
    if not xs:
        raise ValueError("no training meshes (all excluded, or none found)")
    est = HistGradientBoostingRegressor(**GBT_SETTINGS)
    # One OpenMP thread: parallel reductions could sum in another order on another
    # core count, and the file must not depend on the machine.
    with threadpool_limits(1, user_api="openmp"):
        est.fit(np.concatenate(xs), np.concatenate(ys), sample_weight=np.concatenate(ws))
    import sklearn

    training = {"meshes": used, "settings": GBT_SETTINGS,
                "target": "(sqrt(time) - mean) / std per mesh", "rows_per_mesh": ROWS_PER_MESH,
                "point_set_weight": POINT_SET_WEIGHT, "scikit_learn": sklearn.__version__}
    return TreeModel.from_sklearn(est, list(FEATURE_NAMES), training, sqrt_zero(times))


def train_from_folder(data_dir: str | Path, exclude: Iterable[str] = (),
                      progress: Progress = null_progress):
    """Prepare every sample of ``data_dir`` (meshes and point-only sets) and fit the
    model on them."""
    samples = [s for s in find_samples(data_dir) if s.name not in set(exclude)]
    if not samples:
        raise ValueError(f"{data_dir}: no meshes/<name> with a fixations/<name>.txt[.gz]")
    points = [s for s in find_point_samples(data_dir) if s.name not in set(exclude)]
    total = len(samples) + len(points)
    prepared = []
    for i, s in enumerate([*samples, *points]):
        progress(i / (total + 1), f"features {s.name}")
        prepared.append(prepare(s) if isinstance(s, Sample) else prepare_points(s))
    progress(total / (total + 1), "fit")
    model = fit(prepared)
    progress(1.0, "done")
    return model


__all__ = ["PointSample", "Prepared", "Sample", "find_point_samples", "find_samples", "fit",
           "fixations_on_vertices", "load_mesh", "mesh_features", "prepare", "prepare_points",
           "sqrt_zero", "target", "train_from_folder"]
