"""How well saliency methods predict human fixations (opt-in quality benchmark).

Data: the 17 meshes of ../shared/data/fandos-eyetracking (``meshes/<name>.obj.gz``) with
VR eye-tracking of 32 people (``fixations/<name>.txt.gz``: rows ``X Y Z Nx Ny Nz time
binTerm``, not in vertex order). Every mesh is loaded with ``process=False`` and
welded and cleaned by the pipeline's own ``prepare_surface`` (what a job hands a
method); every fixation row is mapped to its
nearest welded vertex with a k-d tree. A vertex receiving several rows (the resampled
meshes MaxPlanck, meca, sofa) takes the mean ``time`` and the max ``binTerm`` of its
rows. On the vertices that receive a row we report:

- ROC AUC of the saliency against ``binTerm`` (rank / Mann–Whitney statistic, ties
  averaged; 0.5 = chance);
- Pearson and Spearman correlation of the saliency with fixation ``time``;
- Saliency Error (SE, Eq. 8 of Song et al., *Local-to-global mesh saliency*, Sec. 5.2:
  mean |S − S_gt| of the two maps min–max normalised to [0, 1]; lower is better) and
  Similarity (SL, Eq. 9: histogram intersection Σ min of the two maps each normalised
  to sum 1; higher is better, 1 = identical), from
  :mod:`workers.metrics.saliency_agreement`. The ground-truth distribution S_gt is
  the fixation ``time`` on the mapped vertices (the same vertices as above; vertices
  that receive no row are left out rather than counted as never looked at, because
  for alien2, car and james the rows are only a subset of the vertices). The paper
  scores against Schelling distributions per class; here each mesh is its own class.

Two peers run in the same process: ``|H|`` (min–max normalised absolute mean
curvature, the "curvature-based model" Lee et al. and Kim et al. 2010 compare with)
and ``random`` (uniform noise, seed 0). Nothing here tunes any method: every method
runs with its ``Params()`` defaults.

Usage: ``.venv/bin/python benchmarks/fidelity.py [METHOD ...] [--meshes NAME ...]``
(default: every registered static method). ``--svm-loo`` adds ``visual_attention`` with
its Sec. 3.4 SVM trained leave-one-out: for each mesh, on the views of the other 16
(their ``binTerm`` fixations as interest points), never on the mesh it scores
(``--svm-params`` '{"view_sets": [0, 15], ...}' to make it cheaper).
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.stats import rankdata

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workers.geometry import mean_curvature, minmax_normalise  # noqa: E402
from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.metrics.saliency_agreement import saliency_error, similarity  # noqa: E402
from workers.progress import null_progress  # noqa: E402
from workers.saliency import methods  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "fandos-eyetracking"


def load_welded(path: Path) -> trimesh.Trimesh:
    with gzip.open(path) as fh:
        raw = trimesh.load(fh, file_type="obj", process=False, force="mesh")
    return prepare_surface(trimesh.Trimesh(raw.vertices, raw.faces, process=False)).mesh


def fixations_on_vertices(mesh: trimesh.Trimesh, path: Path):
    rows = np.loadtxt(path)
    dist, nearest = cKDTree(mesh.vertices).query(rows[:, :3])
    verts, inverse = np.unique(nearest, return_inverse=True)
    counts = np.bincount(inverse)
    time_mean = np.bincount(inverse, weights=rows[:, 6]) / counts
    positive = np.zeros(len(verts), dtype=bool)
    np.logical_or.at(positive, inverse, rows[:, 7] > 0.5)
    return verts, time_mean, positive, float(dist.max()), len(rows)


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """ROC AUC as the Mann–Whitney U statistic over average ranks (ties count ½)."""
    n_pos = int(positive.sum())
    n_neg = len(positive) - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(scores)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def correlations(scores: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    if np.ptp(scores) == 0 or np.ptp(target) == 0:
        return float("nan"), float("nan")
    pearson = float(np.corrcoef(scores, target)[0, 1])
    spearman = float(np.corrcoef(rankdata(scores), rankdata(target))[0, 1])
    return pearson, spearman


def svm_leave_one_out(params: dict, held_out: list[str]):
    """Scorer: visual_attention with an SVM (Sec. 3.4) trained on the views of every
    fixation mesh except ``held_out[0]`` (set by the loop before each mesh), tested on
    that one. The training pairs of all 17 meshes are computed once."""
    from workers.saliency.visual_attention import MethodParams, analyse
    from workers.saliency.visual_attention.training import (
        find_samples,
        interest_points,
        load_mesh,
        train_from_pairs,
        view_pairs,
    )

    p = MethodParams(**{**params, "weighting": "svm", "interest_points": None})
    pairs = {}
    for sample in find_samples(DATA):
        t = time.perf_counter()
        pairs[sample.name] = view_pairs(load_mesh(sample.mesh), interest_points(sample.fixations),
                                        p)
        print(f"svm-loo: {sample.name} {len(pairs[sample.name])} training views "
              f"({time.perf_counter() - t:.0f} s)", file=sys.stderr, flush=True)

    def score(mesh: trimesh.Trimesh) -> np.ndarray:
        train = [pr for name, got in pairs.items() if name != held_out[0] for pr in got]
        assert held_out[0] in pairs and len(train) < sum(len(g) for g in pairs.values())
        model = train_from_pairs(train, p)
        return analyse(mesh, p, model=model).saliency

    return score


def svm_same_params_equal(params: dict):
    """Scorer: visual_attention with equal weights and the --svm-params settings."""
    from workers.saliency.visual_attention import MethodParams, analyse

    p = MethodParams(**{**params, "weighting": "equal", "interest_points": None})
    return lambda mesh: analyse(mesh, p).saliency


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("methods", nargs="*", help="method names (default: all registered)")
    ap.add_argument("--meshes", nargs="*", help="subset of mesh names")
    ap.add_argument("--no-peers", action="store_true", help="skip the |H| and random peers")
    ap.add_argument("--svm-loo", action="store_true",
                    help="add visual_attention with an SVM trained leave-one-out on the other "
                    "fixation meshes (never on the held-out one)")
    ap.add_argument("--svm-params", default="{}",
                    help="JSON visual_attention params for --svm-loo (e.g. fewer view_sets)")
    ap.add_argument("--params", default="{}",
                    help='JSON params per method instead of its defaults, e.g. '
                    '\'{"local_global": {"algorithm": "exact"}}\'')
    a = ap.parse_args()
    overrides = json.loads(a.params)

    table = methods()
    names = a.methods or [n for n, m in sorted(table.items()) if not m.animated]
    unknown = [n for n in names if n not in table]
    if unknown:
        sys.exit(f"unknown method(s) {unknown}; registered: {sorted(table)}")
    chosen = {n: table[n].params(**overrides.get(n, {})) for n in names}
    scorers: dict[str, object] = {
        n: (lambda mesh, m=table[n], p=chosen[n]: m.compute(mesh, p, null_progress).values)
        for n in names
    }
    if not a.no_peers:
        scorers["|H| (peer)"] = lambda mesh: minmax_normalise(
            np.abs(mean_curvature(mesh.vertices, mesh.faces))
        )
        scorers["random (peer)"] = lambda mesh: np.random.default_rng(0).random(len(mesh.vertices))

    held_out = [""]  # the mesh being scored, for the leave-one-out SVM
    if a.svm_loo:
        loo_params = json.loads(a.svm_params)
        scorers["visual_attention svm-loo"] = svm_leave_one_out(loo_params, held_out)
        if loo_params:  # the equal-weights map with the same (cheaper) settings, to compare
            scorers["visual_attention equal (same params)"] = svm_same_params_equal(loo_params)

    mesh_paths = sorted((DATA / "meshes").glob("*.obj.gz"))
    if a.meshes:
        mesh_paths = [p for p in mesh_paths if p.name.removesuffix(".obj.gz") in a.meshes]
    results: dict[str, list[tuple[str, float, float, float, float, float, float]]] = {
        n: [] for n in scorers
    }
    print(
        f"{'mesh':<11}{'vertices':>9}{'rows':>7}{'mapped':>8}{'pos':>6}{'max d':>9}  "
        + "  ".join(f"{n[:14]:>14} AUC / r / ρ / SE / SL / s" for n in scorers)
    )
    for path in mesh_paths:
        name = path.name.removesuffix(".obj.gz")
        mesh = load_welded(path)
        verts, fix_time, positive, max_d, n_rows = fixations_on_vertices(
            mesh, DATA / "fixations" / f"{name}.txt.gz"
        )
        cells = []
        held_out[0] = name
        for method, scorer in scorers.items():
            t = time.perf_counter()
            s = np.asarray(scorer(mesh), dtype=np.float64)
            elapsed = time.perf_counter() - t
            auc = roc_auc(s[verts], positive)
            r, rho = correlations(s[verts], fix_time)
            se = saliency_error(s[verts], fix_time)
            sl = similarity(s[verts], fix_time)
            results[method].append((name, auc, r, rho, elapsed, se, sl))
            cells.append(
                f"{auc:>14.3f} {r:>5.2f} {rho:>5.2f} {se:>5.3f} {sl:>5.3f} {elapsed:>5.1f}"
            )
        print(
            f"{name:<11}{len(mesh.vertices):>9,}{n_rows:>7,}{len(verts):>8,}"
            f"{int(positive.sum()):>6}{max_d:>9.2g}  " + "  ".join(cells),
            flush=True,
        )

    print()
    print(
        f"{'method':<16}{'meshes':>7}{'mean AUC':>10}{'median AUC':>12}{'mean r':>8}"
        f"{'mean ρ':>8}{'mean SE':>9}{'mean SL':>9}{'AUC>0.5':>9}{'total s':>9}"
    )
    for method, rows in results.items():
        auc = np.array([x[1] for x in rows])
        r = np.array([x[2] for x in rows])
        rho = np.array([x[3] for x in rows])
        secs = sum(x[4] for x in rows)
        se = np.array([x[5] for x in rows])
        sl = np.array([x[6] for x in rows])
        print(
            f"{method:<16}{len(rows):>7}{np.nanmean(auc):>10.3f}{np.nanmedian(auc):>12.3f}"
            f"{np.nanmean(r):>8.3f}{np.nanmean(rho):>8.3f}{np.nanmean(se):>9.3f}{np.nanmean(sl):>9.3f}"
            f"{int(np.sum(auc > 0.5)):>6}/{len(rows):<2}{secs:>9.1f}"
        )


if __name__ == "__main__":
    main()
