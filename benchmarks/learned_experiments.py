"""Leave-one-mesh-out experiments for the ``learned`` model's training settings.

Each fixation set's features are computed once by the package's own code
(:func:`workers.saliency.learned_training.prepare` for the 17 meshes,
:func:`~workers.saliency.learned_training.prepare_points` for the 26 point-only sets)
and kept in ``benchmarks/out/learned-experiments/`` (git-ignored), so an experiment is
only fitting and scoring: for each of the 17 meshes, scikit-learn's
``HistGradientBoostingRegressor`` fitted on the other 16 (and, when asked, the point
sets, none of which is one of the 17), scored on the held-out mesh with
``benchmarks/fidelity.py``'s ``roc_auc`` (against ``binTerm``) and Pearson LCC
(against fixation ``time``) on the vertices that receive a fixation row.

A configuration is a JSON object; keys (defaults = the shipped settings, except
``target``, whose default is the one shipped before 2026-12-24: the shipped target is
``{"target": "zsqrt", "invert": true}``):

- ``rows``: rows sampled per set (seeded by the set's name, as ``fit`` does);
- ``gbt``: overrides of :data:`workers.saliency.learned_model.GBT_SETTINGS`;
- ``target``: ``max`` (time / max per mesh, the default), ``rank`` (time's rank
  within the mesh), ``mean`` (time / mean), ``std`` (time / std), ``z`` ((time − mean)
  / std), ``sqrt`` (√(time / max)), ``zsqrt`` (the package's
  :func:`~workers.saliency.learned_training.target`: (√time − mean) / std);
- ``invert`` (with ``zsqrt``): the map turned back into time as the model file does,
  max(0, s + c)² with c = :func:`~workers.saliency.learned_training.sqrt_zero` of the
  training sets (AUC changes only where the clip at 0 ties values);
- ``pos_weight``: weight of the ``binTerm``-positive rows relative to the others (each
  set keeps its total weight);
- ``keep``: only these feature names (or prefixes ending in ``*``), after ``drop``;
- ``stack``: ``{"folds": k, "sigmas": [...]}``, a two-stage (auto-context) model: the
  first stage's map, its per-set z-score and its surround means
  (:func:`surround_mean`, Gaussian widths
  ``sigmas``) are added as columns of a second fit; on the training sets the first
  stage's maps are out-of-fold (k-fold cross-fitted within the training sets of the
  fold, by name hash), so the held-out mesh is in no fit of either stage;
- ``points``: weight of each point-only set relative to a mesh (0 = left out);
- ``columns``: ``all`` or ``no_knn`` (without the point-neighbourhood group);
- ``drop``: feature names (or name prefixes ending in ``*``) left out of the fit;
- ``ranks``: feature names whose rank within each set (over all its rows, NaN kept)
  is added as a column;
- ``loss``: shorthand for ``gbt.loss`` (e.g. ``poisson``);
- ``posts``: umbrella-smoothing iterations of the predicted map tried after the fit;
- ``seeds``: ``random_state`` values; the map is the mean of the models fitted with
  each (with ``max_features`` < 1 they differ in the features their splits see), which
  a model file could store as one set of trees (the k models' trees, leaves scaled by
  1/k, the mean of their baselines).

Every run appends its rows to ``benchmarks/out/learned-experiments.log``;
``benchmarks/results/learned_experiments.md`` is the curated log.

Usage: ``nice -n 19 env OMP_NUM_THREADS=1 .venv/bin/python benchmarks/learned_experiments.py
'{"points": 1}' '{"rows": 5000}' ...``
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import rankdata

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.fidelity import DATA, correlations, roc_auc  # noqa: E402
from workers.saliency.learned_features import FEATURE_NAMES, canonical_frame  # noqa: E402
from workers.saliency.learned_training import (  # noqa: E402
    Prepared,
    Sample,
    find_point_samples,
    find_samples,
    load_fixations,
    load_mesh,
    prepare,
    prepare_points,
    sqrt_zero,
    target,
)

OUT = ROOT / "benchmarks" / "out"
CACHE = OUT / "learned-experiments"
#: Canonical-frame positions of every set's rows (for the stacked model's context).
POSITIONS: dict[str, np.ndarray] = {}


def load_sets() -> tuple[list[Prepared], list[Prepared], dict]:
    """(meshes, point sets, adjacency per mesh), features cached by feature names."""
    from workers.geometry.connectivity import vertex_adjacency

    meshes, points, adjacency = [], [], {}
    for sample in [*find_samples(DATA), *find_point_samples(DATA)]:
        key = hashlib.sha256(("|".join(FEATURE_NAMES) + sample.name).encode()).hexdigest()[:16]
        path = CACHE / f"{sample.name}-{key}.npz"
        if path.is_file():
            with np.load(path) as z:
                p = Prepared(sample.name, z["features"], z["vertices"], z["time"],
                             z["positive"], str(z["digest"]))
        else:
            t = time.perf_counter()
            p = prepare(sample) if isinstance(sample, Sample) else prepare_points(sample)
            CACHE.mkdir(parents=True, exist_ok=True)
            np.savez(path, features=p.features, vertices=p.vertices, time=p.time,
                     positive=p.positive, digest=p.digest)
            print(f"features {sample.name} ({time.perf_counter() - t:.1f} s)", file=sys.stderr,
                  flush=True)
        if isinstance(sample, Sample):
            meshes.append(p)
            mesh = load_mesh(sample.mesh)
            adjacency[p.name] = vertex_adjacency(mesh.faces, len(p.features))
            POSITIONS[p.name] = canonical_frame(mesh.vertices, (0, 1, 0), (0, 0, 1))
        else:
            points.append(p)
            rows = load_fixations(sample.fixations)
            POSITIONS[p.name] = canonical_frame(np.unique(rows[:, :3], axis=0), (0, 1, 0),
                                                (0, 0, 1))
    return meshes, points, adjacency


def _target(time_: np.ndarray, kind: str) -> np.ndarray:
    if kind == "max":
        return time_ / time_.max()
    if kind == "mean":
        return time_ / time_.mean()
    if kind == "sqrt":
        return np.sqrt(time_ / time_.max())
    if kind == "z":
        return (time_ - time_.mean()) / time_.std()
    if kind == "zsqrt":
        return target(time_)
    if kind == "std":
        return time_ / time_.std()
    if kind == "rank":
        return rankdata(time_) / len(time_)
    raise ValueError(f"unknown target {kind!r}")


def _rank(values: np.ndarray) -> np.ndarray:
    """Rank within the set over its finite values, in (0, 1]; NaN stays NaN."""
    out = np.full(len(values), np.nan)
    ok = np.isfinite(values)
    if ok.any():
        out[ok] = rankdata(values[ok]) / ok.sum()
    return out


def _fit_predict(settings, seeds, train, predict_rows):
    """Mean over ``seeds`` of the trees fitted on ``train`` [(x, y, w)], evaluated on
    each matrix of ``predict_rows``."""
    from sklearn.ensemble import HistGradientBoostingRegressor
    from threadpoolctl import threadpool_limits

    x = np.concatenate([t[0] for t in train])
    y = np.concatenate([t[1] for t in train])
    w = np.concatenate([t[2] for t in train])
    out = [0.0] * len(predict_rows)
    for seed in seeds:
        est = HistGradientBoostingRegressor(**{**settings, "random_state": seed})
        with threadpool_limits(1):
            est.fit(x, y, sample_weight=w)
        for i, rows in enumerate(predict_rows):
            out[i] = out[i] + est.predict(rows.astype(np.float64)) / len(seeds)
    return out


def surround_mean(v: np.ndarray, values: np.ndarray, sigma: float) -> np.ndarray:
    """Each point's Gaussian-weighted mean of ``values`` (columns) over the points
    around it (width ``sigma``), by normalised convolution on a grid of cell sigma / 2:
    counts and sums binned, both blurred, the ratio read back trilinearly."""
    from scipy import ndimage

    h = 0.5 * sigma
    lo = v.min(axis=0) - 3.0 * sigma
    dims = tuple(int(d) for d in np.ceil((v.max(axis=0) + 3.0 * sigma - lo) / h) + 1)
    cell = np.minimum(np.floor((v - lo) / h).astype(np.int64), np.array(dims) - 1)
    flat = np.ravel_multi_index(cell.T, dims)
    size = int(np.prod(dims))
    coords = ((v - lo) / h - 0.5).T

    def blurred(weights):
        grid = np.bincount(flat, weights=weights, minlength=size).astype(np.float64)
        grid = grid.reshape(dims)
        grid = ndimage.gaussian_filter(grid, 2.0, mode="constant", truncate=3.0)
        return ndimage.map_coordinates(grid, coords, order=1, mode="nearest")

    den = np.maximum(blurred(None), 1e-12)
    return np.stack([blurred(values[:, j]) / den for j in range(values.shape[1])], axis=1)


def _context(name: str, pred: np.ndarray, sigmas) -> np.ndarray:
    """Stacked model's extra columns: the first-stage map, its per-set z-score and its
    surround means at ``sigmas`` (canonical units)."""
    sd = float(pred.std())
    cols = [pred, (pred - pred.mean()) / sd if sd > 0 else np.zeros_like(pred)]
    cols += [surround_mean(POSITIONS[name], pred[:, None], sg)[:, 0] for sg in sigmas]
    return np.column_stack(cols)


def run(cfg: dict, meshes, points, adjacency) -> list[str]:
    from workers.geometry.proxy import laplacian_smooth
    from workers.saliency.learned_model import GBT_SETTINGS
    from workers.saliency.learned_training import ROWS_PER_MESH

    t0 = time.perf_counter()
    rows = cfg.get("rows", ROWS_PER_MESH)
    cols = (list(range(len(FEATURE_NAMES))) if cfg.get("columns", "all") == "all"
            else list(range(FEATURE_NAMES.index("knn_disp_8"))))
    drop = cfg.get("drop", [])
    cols = [c for c in cols if not any(
        FEATURE_NAMES[c] == d or (d.endswith("*") and FEATURE_NAMES[c].startswith(d[:-1]))
        for d in drop)]
    if "keep" in cfg:  # only these (names or prefixes*) of the columns left
        cols = [c for c in cols if any(
            FEATURE_NAMES[c] == d or (d.endswith("*") and FEATURE_NAMES[c].startswith(d[:-1]))
            for d in cfg["keep"])]
    chosen = [(p, 1.0) for p in meshes]
    chosen += [(p, cfg["points"]) for p in points] if cfg.get("points", 0) > 0 else []
    by_name = {p.name: p for p, _ in chosen}

    def matrix(p):
        x = p.features[:, cols]
        extra = [_rank(p.features[:, FEATURE_NAMES.index(r)]) for r in cfg.get("ranks", [])]
        return np.column_stack([x, *extra]) if extra else x

    full = {p.name: matrix(p) for p, _ in chosen}
    sample = {}
    for p, weight in chosen:
        seed = int.from_bytes(hashlib.sha256(p.name.encode()).digest()[:4], "little")
        n = len(p.vertices)
        idx = np.sort(np.random.default_rng(seed).choice(n, min(rows, n), replace=False))
        w = np.full(len(idx), weight * rows / len(idx))
        if cfg.get("pos_weight", 1.0) != 1.0:
            w = w * np.where(p.positive[idx], cfg["pos_weight"], 1.0)
            w = w * (weight * rows / w.sum())  # each set keeps its total weight
        sample[p.name] = (idx, _target(p.time, cfg.get("target", "max"))[idx], w)
    settings = {**GBT_SETTINGS, **cfg.get("gbt", {}),
                **({"loss": cfg["loss"]} if "loss" in cfg else {})}
    seeds = cfg.get("seeds", [settings["random_state"]])
    stack = cfg.get("stack")  # {"folds": k, "sigmas": [...]}: two-stage auto-context

    def rows_of(name, x):
        idx, y, w = sample[name]
        return x[by_name[name].vertices[idx]], y, w

    scores: dict[int, list] = {}
    for held in meshes:
        names = [k for k in sample if k != held.name]
        train = [rows_of(k, full[k]) for k in names]
        if stack:
            # Out-of-fold first-stage maps of the training sets, cross-fitted within them
            # (the held-out mesh is in none of these fits).
            k = stack.get("folds", 4)
            group = {nm: int.from_bytes(hashlib.sha256(nm.encode()).digest()[:4], "little") % k
                     for nm in names}
            oof = {}
            for g in range(k):
                inside = [nm for nm in names if group[nm] == g]
                fit_on = [rows_of(nm, full[nm]) for nm in names if group[nm] != g]
                for nm, pr in zip(inside, _fit_predict(settings, seeds, fit_on,
                                                        [full[nm] for nm in inside]), strict=True):
                    oof[nm] = pr
            (first,) = _fit_predict(settings, seeds, train, [full[held.name]])
            sig = stack.get("sigmas", [0.05, 0.1, 0.25])
            aug = {nm: np.column_stack([full[nm], _context(nm, oof[nm], sig)]) for nm in names}
            train = [rows_of(nm, aug[nm]) for nm in names]
            held_x = np.column_stack([full[held.name], _context(held.name, first, sig)])
        else:
            held_x = full[held.name]
        (raw,) = _fit_predict(settings, seeds, train, [held_x])
        if cfg.get("invert") and cfg.get("target") == "zsqrt":
            # Back from standardised sqrt(time) to time, as the model file does: t ∝
            # (z + c)², c from the training sets only (the held-out one unseen).
            raw = np.maximum(raw + sqrt_zero(by_name[k].time for k in names), 0.0) ** 2
        for post in cfg.get("posts", [0]):
            s = laplacian_smooth(raw, adjacency[held.name], post) if post else raw
            sv = s[held.vertices]
            scores.setdefault(post, []).append(
                (held.name, roc_auc(sv, held.positive), correlations(sv, held.time)[0]))
    lines = []
    for post, got in scores.items():
        auc = np.array([g[1] for g in got])
        lcc = np.array([g[2] for g in got])
        label = json.dumps({**{k: v for k, v in cfg.items() if k != "posts"},
                            **({"post": post} if post else {})}, sort_keys=True)
        lines.append(f"| `{label}` | {auc.mean():.3f} | {auc.min():.3f} "
                     f"({got[int(np.argmin(auc))][0]}) | {lcc.mean():.3f} | "
                     f"{time.perf_counter() - t0:.0f} |")
        lines.append("<!-- " + " ".join(f"{g[0]}:{g[1]:.3f}/{g[2]:.2f}" for g in got) + " -->")
    return lines


def main() -> None:
    configs = [json.loads(a) for a in sys.argv[1:]] or [{}]
    meshes, points, adjacency = load_sets()
    print("| config | mean AUC | min AUC | mean LCC | wall s |\n|---|---|---|---|---|")
    for cfg in configs:
        lines = run(cfg, meshes, points, adjacency)
        print("\n".join(lines), flush=True)
        with open(OUT / "learned-experiments.log", "a") as fh:
            fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
