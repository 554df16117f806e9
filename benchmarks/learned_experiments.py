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

A configuration is a JSON object; keys (defaults = the shipped settings):

- ``rows``: rows sampled per set (seeded by the set's name, as ``fit`` does);
- ``gbt``: overrides of :data:`workers.saliency.learned_model.GBT_SETTINGS`;
- ``target``: ``max`` (time / max per mesh, shipped), ``rank`` (time's rank within
  the mesh), ``mean`` (time / mean);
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
from workers.saliency.learned_features import FEATURE_NAMES  # noqa: E402
from workers.saliency.learned_training import (  # noqa: E402
    Prepared,
    Sample,
    find_point_samples,
    find_samples,
    load_mesh,
    prepare,
    prepare_points,
)

OUT = ROOT / "benchmarks" / "out"
CACHE = OUT / "learned-experiments"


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
            faces = load_mesh(sample.mesh).faces
            adjacency[p.name] = vertex_adjacency(faces, len(p.features))
        else:
            points.append(p)
    return meshes, points, adjacency


def _target(time_: np.ndarray, kind: str) -> np.ndarray:
    if kind == "max":
        return time_ / time_.max()
    if kind == "mean":
        return time_ / time_.mean()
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


def run(cfg: dict, meshes, points, adjacency) -> list[str]:
    from sklearn.ensemble import HistGradientBoostingRegressor
    from threadpoolctl import threadpool_limits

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
    sets = {}
    chosen = [(p, 1.0) for p in meshes]
    chosen += [(p, cfg["points"]) for p in points] if cfg.get("points", 0) > 0 else []
    def matrix(p):
        x = p.features[:, cols]
        extra = [_rank(p.features[:, FEATURE_NAMES.index(r)]) for r in cfg.get("ranks", [])]
        return np.column_stack([x, *extra]) if extra else x

    for p, weight in chosen:
        seed = int.from_bytes(hashlib.sha256(p.name.encode()).digest()[:4], "little")
        n = len(p.vertices)
        idx = np.sort(np.random.default_rng(seed).choice(n, min(rows, n), replace=False))
        sets[p.name] = (matrix(p)[p.vertices[idx]],
                        _target(p.time, cfg.get("target", "max"))[idx],
                        np.full(len(idx), weight * rows / len(idx)))
    settings = {**GBT_SETTINGS, **cfg.get("gbt", {}),
                **({"loss": cfg["loss"]} if "loss" in cfg else {})}
    scores: dict[int, list] = {}
    for held in meshes:
        train = [v for k, v in sets.items() if k != held.name]
        raw = 0.0
        seeds = cfg.get("seeds", [settings["random_state"]])
        for seed in seeds:
            est = HistGradientBoostingRegressor(**{**settings, "random_state": seed})
            with threadpool_limits(1):
                est.fit(np.concatenate([t[0] for t in train]),
                        np.concatenate([t[1] for t in train]),
                        sample_weight=np.concatenate([t[2] for t in train]))
            raw = raw + est.predict(matrix(held).astype(np.float64)) / len(seeds)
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
