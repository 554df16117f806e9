"""Speed, memory and proxy fidelity of local-to-global mesh saliency (Song et al.).

Rows:

- **exact** (``algorithm="exact"``): Algorithm 1 on the mesh itself with the row-wise
  kernel, then pooling and the global adjustment;
- **literal** (the peer, on the ~5K mesh only: it holds whole F⁽ʰ⁾ matrices, 0.47 GB
  peak at 4.7K vertices and growing as m², so several GB at 15K): Algorithm 1 exactly
  as printed on whole scipy.sparse matrices (float64, F⁽ʰ⁻¹⁾ L̂^(h−1) as h − 1 matrix
  products), then the same pooling and adjustment;
- **default** (``Params()``): exact up to 8,000 vertices, above that the method on
  three random coarsenings of the edge graph (multilevel matching to 5,000 clusters),
  each mapped back, averaged and smoothed with 10 rounds;
- **cluster** (``proxy_method="cluster"``): the same on an 8,000-vertex uniform
  vertex-clustering proxy (the default before the graph coarsening);
- **qem proxy** (``proxy_method="qem"``): the same with a fast-simplification proxy.

Each run is a fresh subprocess, so memory is per run: "peak RSS" is the process's
high-water mark (``ru_maxrss``: Python, numpy, the mesh included), "Δ RSS" its rise
during the timed call. Correlation is Pearson's r of a proxy map with the exact map of
the same mesh (target ≥ 0.95). The paper reports 18.4 s at 15.5K vertices (14.5 s
local, 3.4 s pooling, 0.5 s global adjustment; quad-core 3.6 GHz i7).

Inputs (real meshes from ../shared/data, never copied into the repository):

- SHREC 2007 watertight 1 (human, 4,706 vertices) ~5K
- SHREC 2007 watertight 24 (human, 15,246 vertices) ~15K
- SHREC 2007 watertight 303 (bust, 15,516 vertices) ~15K — the paper's girl: its
  neighbourhood sizes for h = 2 … 7 are the paper's 20, 70, 212, 551, 1235, 2443
- Stanford bunny ``bun_zipper.ply`` (35,947 vertices) ~30K
- igea (134,345 vertices) ~100K
- igea Loop-subdivided once, midpoint-subdivided once (2.15M vertices) and simplified
  with fast-simplification to 2.0M faces (1,000,002 vertices) ~1M (no mesh in the data
  has 1M vertices); built once and cached in the temp directory (shared with
  ``benchmarks/lee2005.py``).

Targets on a 2-core machine: default path ≤ 3 s at 100K vertices, ≤ 30 s at 1M, ≤ 2 GB.

Usage: ``.venv/bin/python benchmarks/local_global.py [--skip-literal] [--skip-1m]``
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
OUT = Path(tempfile.gettempdir()) / "salience-bench-local-global"

INPUTS = {
    "shrec-1": "~5K",
    "shrec-24": "~15K",
    "shrec-303": "~15K",
    "bun_zipper": "~30K",
    "igea": "~100K",
    "igea-1M": "~1M",
}


def load(name: str):
    import trimesh

    if name.startswith("shrec-"):
        path = DATA / "shrec07-watertight" / "off" / f"{name.split('-')[1]}.off.gz"
        with gzip.open(path) as fh:
            m = trimesh.load(fh, file_type="off", process=False)
    elif name == "bun_zipper":
        m = trimesh.load(DATA / "draco-testdata" / "bun_zipper.ply", process=False)
    else:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from lee2005 import load as load_lee  # the same igea and igea-1M meshes

        return load_lee(name)
    m.merge_vertices()
    return trimesh.Trimesh(m.vertices, m.faces, process=False)


def literal(mesh, params):
    """The peer: Algorithm 1 on whole sparse matrices, then the module's later stages."""
    import scipy.sparse as sp

    from workers.geometry.connectivity import vertex_adjacency
    from workers.geometry.graph import graph_laplacian
    from workers.geometry.normalisation import minmax_normalise
    from workers.saliency import local_global as lg

    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    a = vertex_adjacency(f, len(v))
    m = a.shape[0]
    l_hat = abs(graph_laplacian(a)).tocsr()

    def rows(x):
        return (sp.diags(1.0 / np.asarray(x.sum(axis=1)).ravel()) @ x).tocsr()

    fh = rows(l_hat)
    diffs, sizes = [], [fh.nnz / m]
    for h in range(2, params.max_iter + 1):
        g = fh
        for _ in range(h - 1):
            g = g @ l_hat
        g = g.tocsr()
        g.data = np.arctan(h**1.5 * g.data)
        diffs.append(np.asarray(abs(g - fh).sum(axis=1)).ravel())
        fh = rows(g)
        del g
        sizes.append(fh.nnz / m)
        if fh.nnz / m > params.density * m:
            break
    del fh
    saliency = np.pi / 2 - np.arctan(minmax_normalise(np.sum(diffs, axis=0)))
    local = lg.LocalSaliency(
        saliency, np.array(diffs), h, lg.scale_radii(h), sizes, (1 + h) // 2
    )
    _, _, feats = lg.pool_feature_points(v, a, local, params)
    dist = lg.global_distinctness(local.descriptor[feats])
    g = lg.propagate(v, a, feats, dist, local.feature_radius, params)
    return minmax_normalise(saliency + params.alpha * g), h


def worker(name: str, mode: str) -> None:
    sys.path.insert(0, str(ROOT))
    from workers.saliency.local_global import Params, compute

    mesh = load(name)
    if mode == "prepare":  # builds and caches derived meshes outside the measured runs
        print(json.dumps({"n": len(mesh.vertices)}))
        return
    params = {
        "exact": Params(algorithm="exact"),
        "default": Params(),
        "cluster": Params(algorithm="proxy", proxy_method="cluster", proxy_vertices=8000),
        "qem": Params(algorithm="proxy", proxy_method="qem", proxy_vertices=8000),
        "literal": Params(),
    }[mode]
    import trimesh

    compute(trimesh.creation.icosphere(2), Params(algorithm="exact"))  # load the JIT cache
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    if mode == "literal":
        s, _ = literal(mesh, params)
    else:
        s = compute(mesh, params).values
    elapsed = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    OUT.mkdir(exist_ok=True)
    np.save(OUT / f"{name}-{mode}.npy", s.astype(np.float32))
    print(json.dumps({"n": len(mesh.vertices), "s": elapsed, "peak": peak, "delta": peak - before}))


def run(name: str, mode: str) -> dict | None:
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", name, mode],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    if proc.returncode != 0:
        print(f"  {name} {mode} failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--skip-literal", action="store_true")
    ap.add_argument("--skip-1m", action="store_true")
    a = ap.parse_args()
    if a.worker:
        worker(*a.worker)
        return
    plan = {
        "shrec-1": ["exact", "literal"],
        "shrec-24": ["exact", "default", "cluster", "qem"],
        "shrec-303": ["exact", "default", "cluster"],
        "bun_zipper": ["exact", "default", "cluster", "qem"],
        "igea": ["default"],
        "igea-1M": ["default"],
    }
    if a.skip_literal:
        plan = {k: [m for m in v if m != "literal"] for k, v in plan.items()}
    if a.skip_1m:
        plan.pop("igea-1M")
    print(f"load average before: {os.getloadavg()}")
    print(
        f"{'mesh':<12}{'size':>6}{'vertices':>11}{'mode':>9}{'time s':>9}{'peak RSS MB':>13}"
        f"{'Δ RSS MB':>10}{'r vs exact':>12}{'vs literal':>12}"
    )
    for name, modes in plan.items():
        if run(name, "prepare") is None:
            continue
        res = {}
        for mode in modes:
            r = run(name, mode)
            if r is None:
                continue
            res[mode] = r
            corr = ""
            if mode in ("default", "cluster", "qem", "literal") and "exact" in res and r["n"] > 0:
                e = np.load(OUT / f"{name}-exact.npy")
                s = np.load(OUT / f"{name}-{mode}.npy")
                corr = f"{np.corrcoef(e, s)[0, 1]:.3f}"
            ratio = ""
            if mode == "literal" and "exact" in res:
                ratio = f"{r['s'] / res['exact']['s']:.1f}× slower"
            print(
                f"{name:<12}{INPUTS[name]:>6}{r['n']:>11,}{mode:>9}{r['s']:>9.2f}"
                f"{r['peak'] / 1024:>13.0f}{r['delta'] / 1024:>10.0f}{corr:>12}{ratio:>12}",
                flush=True,
            )
    print("paper (Song et al., Sec. 5): 18.4 s at 15.5K vertices (girl, MATLAB-era i7 3.6 GHz)")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
