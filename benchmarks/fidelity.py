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
- the ground-truth map is the fixation ``time`` on the mapped vertices; vertices that
  receive no row are left out rather than counted as never looked at, because for
  alien2, car and james the rows are only a subset of the vertices.

Also NSS, CC, SIM and KLD as the learned-saliency literature defines them
(:func:`literature_scores`; both maps normalised to sum 1 over the vertices with a
ground-truth row). CC is Pearson's r of the two normalised maps, so it equals the LCC
column by construction (both are listed because both names are in use).

Two peers run in the same process: ``|H|`` (min–max normalised absolute mean
curvature, the "curvature-based model" Lee et al. and Kim et al. 2010 compare with)
and ``random`` (uniform noise, seed 0). Nothing here tunes any method: every method
runs with its ``Params()`` defaults.

``learned`` is scored LEAVE-ONE-MESH-OUT only ("learned (LOO)"): for each mesh, a
model fitted by :func:`workers.saliency.learned_training.fit` on the other 16 (same
settings as the shipped model), never on it; the features of a mesh depend on that
mesh alone (no normalisation across meshes), so they are computed once per mesh. The
shipped model has seen all 17 and is not scored. Two more rows show orientation: the
mesh rotated +90° about x (lying on its back) scored with the default axes (what a
wrongly oriented upload gets), and with ``up``/``front`` rotated with it (should equal
the unrotated score), on ``--rotated-meshes``.

``--cache DIR`` keeps every method's maps (and the LOO features and maps, which
``benchmarks/human_lod.py`` reads) between runs; ``--slow-meshes`` limits the slow
methods to some meshes.

Usage: ``.venv/bin/python benchmarks/fidelity.py [METHOD ...] [--meshes NAME ...]
[--cache DIR] [--write FILE]``
(default: every registered static method). ``--svm-loo`` adds ``visual_attention`` with
its Sec. 3.4 SVM trained leave-one-out: for each mesh, on the views of the other 16
(their ``binTerm`` fixations as interest points), never on the mesh it scores
(``--svm-params`` '{"view_sets": [0, 15], ...}' to make it cheaper).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.stats import rankdata

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import machine_load  # noqa: E402
from workers.geometry import mean_curvature, minmax_normalise  # noqa: E402
from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.metrics.saliency_agreement import normalise_map  # noqa: E402
from workers.progress import null_progress  # noqa: E402
from workers.saliency import methods  # noqa: E402
from workers.saliency.learned_training import (  # noqa: E402
    fixations_on_vertices,
    load_fixations,
    load_mesh,
)


def _shared_data() -> Path:
    """``shared/data`` beside the checkout or beside one of its parents (a worktree)."""
    for up in ROOT.parents:
        if (up / "shared" / "data").is_dir():
            return up / "shared" / "data"
    return ROOT.parent / "shared" / "data"


DATA = _shared_data() / "fandos-eyetracking"


def load_welded(path: Path) -> trimesh.Trimesh:
    with gzip.open(path) as fh:
        raw = trimesh.load(fh, file_type="obj", process=False, force="mesh")
    return prepare_surface(trimesh.Trimesh(raw.vertices, raw.faces, process=False)).mesh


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


def literature_scores(s: np.ndarray, fix_time: np.ndarray, positive: np.ndarray):
    """NSS, CC, SIM, KLD as the learned-saliency literature defines them (Bylinskii et
    al., "What do different evaluation metrics tell us about saliency models?", PAMI
    2019), on the vertices with a ground-truth row: both maps normalised to sum 1
    (negative values shifted to 0 first); NSS on the z-scored map at ``binTerm``
    vertices; KLD = Σ Q log(ε + Q / (P + ε)) with Q the fixation map, ε = 2.2e-16."""
    eps = 2.2e-16
    p = normalise_map(s, "sum")
    q = normalise_map(fix_time, "sum")
    sd = float(np.std(s))
    nss = float(np.mean((s[positive] - s.mean()) / sd)) if sd > 0 else float("nan")
    cc = float(np.corrcoef(p, q)[0, 1]) if np.ptp(p) > 0 else float("nan")
    sim = float(np.minimum(p, q).sum())
    kld = float(np.sum(q * np.log(eps + q / (p + eps))))
    return nss, cc, sim, kld


class Cache:
    """Maps of slow methods on disk (``--cache DIR``), keyed by method, params, mesh."""

    def __init__(self, root: str | None):
        self.root = Path(root) if root else None

    def get(self, key: str, make):
        if self.root is None:
            return make()
        path = self.root / (hashlib.sha256(key.encode()).hexdigest()[:20] + ".npy")
        if path.is_file():
            return np.load(path), True
        value = make()
        self.root.mkdir(parents=True, exist_ok=True)
        np.save(path, np.asarray(value[0] if isinstance(value, tuple) else value))
        return value


def learned_leave_one_out(held_out: list[str], meshes: list[str], cache_dir: str | None = None):
    """Scorer: ``learned`` with a model fitted on every fixation mesh except
    ``held_out[0]`` (and on the point-only fixation sets, none of which is one of the
    17 meshes). Each mesh's features depend on that mesh alone (no normalisation
    across meshes), so they are computed once; the held-out mesh's rows never enter
    the fit. Returns (scorer, per-mesh model cache)."""
    from workers.saliency.learned import compute
    from workers.saliency.learned_features import FEATURE_NAMES
    from workers.saliency.learned_training import (
        POINT_SET_WEIGHT,
        Prepared,
        Sample,
        find_point_samples,
        find_samples,
        fit,
        prepare,
        prepare_points,
    )

    prepared = []
    for sample in [*find_samples(DATA), *find_point_samples(DATA)]:
        t = time.perf_counter()
        key = hashlib.sha256(("|".join(FEATURE_NAMES) + sample.name).encode()).hexdigest()[:16]
        path = Path(cache_dir) / "learned-features" / f"{key}.npz" if cache_dir else None
        if path is not None and path.is_file():
            with np.load(path) as z:
                # The weight is the current setting's, not the cached one's.
                weight = 1.0 if isinstance(sample, Sample) else POINT_SET_WEIGHT
                prepared.append(Prepared(sample.name, z["features"], z["vertices"], z["time"],
                                         z["positive"], str(z["digest"]), weight))
            continue
        prepared.append(prepare(sample) if isinstance(sample, Sample) else prepare_points(sample))
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            p = prepared[-1]
            np.savez(path, features=p.features, vertices=p.vertices, time=p.time,
                     positive=p.positive, digest=p.digest)
        print(f"learned-loo: features {sample.name} ({time.perf_counter() - t:.1f} s)",
              file=sys.stderr, flush=True)
    models: dict[str, object] = {}

    def model_for(name: str):
        if name not in models:
            models[name] = fit(prepared, exclude=[name])
            assert all(m["name"] != name for m in models[name].training["meshes"])
        return models[name]

    by_name = {p.name: p for p in prepared}

    def score(mesh: trimesh.Trimesh, params=None) -> np.ndarray:
        if params is None:  # the held-out mesh as loaded: reuse its features
            p = by_name[held_out[0]]
            assert len(p.features) == len(mesh.vertices)
            return minmax_normalise(model_for(held_out[0]).predict(p.features))
        return compute(mesh, params, model=model_for(held_out[0])).values

    return score, model_for


def rotate_x90(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh rotated +90° about x (its up +Y becomes +Z: lying on its back)."""
    r = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    return trimesh.Trimesh(mesh.vertices @ r.T, mesh.faces, process=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("methods", nargs="*", help="method names (default: all registered)")
    ap.add_argument("--meshes", nargs="*", help="subset of mesh names")
    ap.add_argument("--slow-meshes", nargs="*",
                    help="score local_global, global_rarity, spectral and visual_attention only "
                    "on these meshes (default: all)")
    ap.add_argument("--rotated-meshes", nargs="*",
                    default=["casting", "chair", "gorgoile", "michael3", "vase"],
                    help="meshes the rotated-upload rows are scored on")
    ap.add_argument("--no-peers", action="store_true", help="skip the |H| and random peers")
    ap.add_argument("--no-methods", action="store_true",
                    help="no registered method: only learned (LOO), its rotated rows and the "
                    "peers")
    ap.add_argument("--no-learned-loo", action="store_true",
                    help="skip learned scored leave-one-mesh-out (and the rotated rows)")
    ap.add_argument("--cache", help="folder caching every method's maps (not the LOO ones)")
    ap.add_argument("--svm-loo", action="store_true",
                    help="add visual_attention with an SVM trained leave-one-out on the other "
                    "fixation meshes (never on the held-out one)")
    ap.add_argument("--svm-params", default="{}",
                    help="JSON visual_attention params for --svm-loo (e.g. fewer view_sets)")
    ap.add_argument("--params", default="{}",
                    help='JSON params per method instead of its defaults, e.g. '
                    '\'{"local_global": {"algorithm": "exact"}}\'')
    ap.add_argument("--write", help="results file (markdown) to write")
    ap.add_argument("--json", help="also write the per-mesh rows to this JSON file")
    ap.add_argument("--merge", nargs="*",
                    help="only build the table from --json files of runs on disjoint meshes")
    a = ap.parse_args()
    if a.merge:
        results: dict[str, list] = {}
        for f in a.merge:
            for method, rows in json.loads(Path(f).read_text()).items():
                results.setdefault(method, []).extend(tuple(r) for r in rows)
        order = sorted({r[0] for rows in results.values() for r in rows})
        write_tables(results, order, a.write)
        return
    overrides = json.loads(a.params)

    table = methods()
    names = a.methods or [n for n, m in sorted(table.items()) if not m.animated]
    unknown = [n for n in names if n not in table]
    if unknown:
        sys.exit(f"unknown method(s) {unknown}; registered: {sorted(table)}")
    chosen = {n: table[n].params(**overrides.get(n, {})) for n in names if not a.no_methods}
    # The shipped model has seen every mesh here: its scores are not evidence, so the
    # registered ``learned`` runs only leave-one-out (below), unless named explicitly.
    if not a.methods and "learned" in chosen:
        del chosen["learned"]
    scorers: dict[str, object] = {
        n: (lambda mesh, m=table[n], p=chosen[n]: m.compute(mesh, p, null_progress).values)
        for n in chosen
    }
    slow = {"local_global", "global_rarity", "spectral", "visual_attention"}
    held_out = [""]  # the mesh being scored, for the leave-one-out models
    all_meshes = sorted(p.name.removesuffix(".obj.gz") for p in (DATA / "meshes").glob("*.obj.gz"))
    if not a.no_learned_loo:
        loo, _ = learned_leave_one_out(held_out, all_meshes, a.cache)
        from workers.saliency.learned import Params as LearnedParams

        scorers["learned (LOO)"] = loo
        rot = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # as rotate_x90
        scorers["learned (LOO), rotated 90°, default axes"] = lambda mesh: loo(
            rotate_x90(mesh), LearnedParams())
        scorers["learned (LOO), rotated 90°, axes rotated"] = lambda mesh: loo(
            rotate_x90(mesh), LearnedParams(up=tuple(rot @ [0, 1.0, 0]),
                                            front=tuple(rot @ [0, 0, 1.0])))
    if not a.no_peers:
        scorers["|H| (peer)"] = lambda mesh: minmax_normalise(
            np.abs(mean_curvature(mesh.vertices, mesh.faces))
        )
        scorers["random (peer)"] = lambda mesh: np.random.default_rng(0).random(len(mesh.vertices))

    if a.svm_loo:
        loo_params = json.loads(a.svm_params)
        scorers["visual_attention svm-loo"] = svm_leave_one_out(loo_params, held_out)
        if loo_params:  # the equal-weights map with the same (cheaper) settings, to compare
            scorers["visual_attention equal (same params)"] = svm_same_params_equal(loo_params)

    cache = Cache(a.cache)
    mesh_names = [n for n in all_meshes if not a.meshes or n in a.meshes]
    results: dict[str, list[tuple]] = {n: [] for n in scorers}
    for name in mesh_names:
        mesh = load_mesh(DATA / "meshes" / f"{name}.obj.gz")
        verts, fix_time, positive = fixations_on_vertices(
            mesh.vertices, load_fixations(DATA / "fixations" / f"{name}.txt.gz"))
        held_out[0] = name
        line = []
        for method, scorer in scorers.items():
            if method in slow and a.slow_meshes is not None and name not in a.slow_meshes:
                continue
            if "rotated" in method and name not in a.rotated_meshes:
                continue
            cacheable = method in chosen
            key = f"{method}|{chosen[method].model_dump_json() if cacheable else ''}|{name}"
            t = time.perf_counter()

            def make(scorer=scorer, mesh=mesh):
                return np.asarray(scorer(mesh), dtype=np.float64), False

            got = cache.get(key, make) if cacheable else make()
            s, cached = got
            if method == "learned (LOO)" and cache.root is not None:  # for human_lod.py
                (cache.root / "learned-loo").mkdir(parents=True, exist_ok=True)
                np.save(cache.root / "learned-loo" / f"{name}.npy", s)
            elapsed = float("nan") if cached else time.perf_counter() - t
            sv = s[verts]
            auc = roc_auc(sv, positive)
            r, rho = correlations(sv, fix_time)
            nss, cc, sim, kld = literature_scores(sv, fix_time, positive)
            results[method].append((name, auc, r, rho, nss, cc, sim, kld, elapsed))
            line.append(f"{method[:24]} {auc:.3f}/{r:.2f}")
        print(f"{name:<11}{len(mesh.vertices):>7,} {int(positive.sum()):>5} pos  "
              + "  ".join(line), file=sys.stderr, flush=True)

    if a.json:
        Path(a.json).write_text(json.dumps(results))
    write_tables(results, mesh_names, a.write)


def _header() -> str:
    """What the tables are and how they were made (the results file's preamble)."""
    import datetime

    from workers.saliency.learned_model import GBT_SETTINGS
    from workers.saliency.learned_training import POINT_SET_WEIGHT, ROWS_PER_MESH

    return (
        "# Fidelity to human fixations\n\n"
        f"Generated {datetime.date.today()} by `benchmarks/fidelity.py "
        f"{' '.join(sys.argv[1:])}` on the 17 meshes of the Fandos eye-tracking set "
        f"(`../shared/data/fandos-eyetracking`); {machine_load()} as it was written "
        "(\"s / mesh\" is wall time; "
        "NaN where a map came from `--cache`).\n\n"
        "`learned (LOO)`: for each mesh a model fitted by the package's `fit` with the "
        f"shipped settings ({GBT_SETTINGS}; {ROWS_PER_MESH} rows per set, each point set "
        f"weighing {POINT_SET_WEIGHT:g} meshes) on the 16 other meshes and the point-only "
        "fixation sets (none of which is one of the 17), never on the mesh it scores; the "
        "shipped model has seen all 17, so it is not scored. Rotated rows: the mesh "
        "turned +90° about x with the default `up`/`front` (a wrongly oriented upload), "
        "and with `up`/`front` rotated with it. CC equals LCC by construction (Pearson is "
        "invariant to the sum-1 normalisation). The paper methods run with their paper "
        "defaults. Training settings tried: `benchmarks/results/learned_experiments.md`."
        "\n\n")


def write_tables(results: dict[str, list], mesh_names: list[str], write: str | None) -> None:
    head = ("| method | meshes | mean AUC | min AUC | mean LCC | mean SRCC | mean NSS | "
            "mean CC | mean SIM | mean KLD | s / mesh |")
    out = [head, "|" + "---|" * 11]
    for method, rows in results.items():
        if not rows:
            continue
        col = np.array([x[1:] for x in rows], dtype=np.float64)
        m = np.nanmean(col, axis=0)
        out.append(f"| {method} | {len(rows)} | {m[0]:.3f} | {np.nanmin(col[:, 0]):.3f} | "
                   f"{m[1]:.3f} | {m[2]:.3f} | {m[3]:.3f} | {m[4]:.3f} | {m[5]:.3f} | "
                   f"{m[6]:.3f} | {m[7]:.1f} |")
    per_mesh = ["| mesh | " + " | ".join(results) + " |", "|---|" + "---|" * len(results)]
    for name in mesh_names:
        cells = []
        for rows in results.values():
            row = next((x for x in rows if x[0] == name), None)
            cells.append(f"{row[1]:.3f} / {row[2]:.2f}" if row else "–")
        per_mesh.append(f"| {name} | " + " | ".join(cells) + " |")
    text = "\n".join(out) + "\n\nPer mesh (AUC / LCC):\n\n" + "\n".join(per_mesh) + "\n"
    print(text)
    text = _header() + text
    if write:
        Path(write).parent.mkdir(parents=True, exist_ok=True)
        Path(write).write_text(text)


if __name__ == "__main__":
    main()
