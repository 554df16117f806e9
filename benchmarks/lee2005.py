"""Speed, memory and fidelity of Lee et al. 2005 mesh saliency: fast (grid) vs exact path.

For each input the fast path (``algorithm="fast"``) and, where it finishes in reasonable
time, the exact definition (``algorithm="exact"``, the peer) are timed, each in a fresh
subprocess so that peak memory is per run. Memory is the process's peak resident set
size (``resource.getrusage(RUSAGE_SELF).ru_maxrss``): "peak RSS" is the whole
process (Python, numpy, the mesh), "Δ RSS" the rise of that high-water mark during the
``compute`` calls. Fidelity is the Pearson correlation of the fast path's saliency with
the exact path's; where the exact path is too slow on the whole mesh, the raw
centre-surround maps (before normalisation) are compared at a random sample of vertices
where the exact sums are evaluated over all neighbours.

Inputs (real meshes from ../shared/data, never copied into the repository):

- rocker-arm (10,044 vertices)
- igea_triangulated_from_tristrips (134,345 vertices)
- igea Loop-subdivided once (537,374 vertices)
- igea Loop-subdivided once, midpoint-subdivided once (2.15M vertices) and simplified
  with fast-simplification to 2.0M faces (1,000,002 vertices)

Targets on a 2-core machine: ≤ 3 s at 100K vertices, ≤ 30 s at 1M, ≤ 2 GB.

Usage: ``.venv/bin/python benchmarks/lee2005.py [--repeats 3] [--no-exact-large]
[--sample 2000]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from isolated import run_isolated

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "common-3d-test-models" / "data"
CACHE = Path(tempfile.gettempdir()) / "salience-bench"

INPUTS = {
    "rocker-arm": "10K",
    "igea": "134K",
    "igea-loop1": "537K",
    "igea-1M": "1.0M",
}


def load(name: str):
    """The welded mesh for ``name`` (built meshes are cached under the temp directory)."""
    import trimesh

    if name == "rocker-arm":
        m = trimesh.load(DATA / "rocker-arm.obj", process=False)
        m.merge_vertices()
        return trimesh.Trimesh(m.vertices, m.faces, process=False)
    base = trimesh.load(DATA / "igea_triangulated_from_tristrips.ply", process=False)
    base.merge_vertices()
    if name == "igea":
        return trimesh.Trimesh(base.vertices, base.faces, process=False)
    CACHE.mkdir(exist_ok=True)
    path = CACHE / f"{name}.npz"
    if not path.exists():
        v, f = trimesh.remesh.subdivide_loop(base.vertices, base.faces, iterations=1)
        if name == "igea-1M":
            import fast_simplification

            v, f = trimesh.remesh.subdivide(v, f)
            v, f = fast_simplification.simplify(
                v.astype(np.float32), f.astype(np.int32), target_reduction=1 - 2.0e6 / len(f)
            )
        np.savez(path, v=np.asarray(v, np.float64), f=np.asarray(f, np.int64))
    d = np.load(path)
    return trimesh.Trimesh(d["v"], d["f"], process=False)


def rss_mb() -> float:
    # ru_maxrss is in KiB on Linux.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(name: str, algorithm: str, repeats: int, out: str) -> None:
    from workers.saliency.lee2005 import Params, compute

    mesh = load(name)
    before = rss_mb()
    params = Params(algorithm=algorithm)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        s = compute(mesh, params, lambda f, st: None).values
        times.append(time.perf_counter() - t)
    np.save(out, s)
    print(
        json.dumps(
            {
                "n": len(mesh.vertices),
                "times": times,
                "rss_before": before,
                "rss_peak": rss_mb(),
            }
        )
    )


def sampled_raw_fidelity(name: str, sample: int, out: str) -> None:
    """Pearson of fast vs exact raw centre-surround maps at ``sample`` random vertices."""
    from workers.geometry import (
        bounding_box_diagonal,
        gaussian_weighted_averages,
        mean_curvature,
    )
    from workers.saliency.lee2005 import Params, centre_surround_maps

    mesh = load(name)
    p = Params(algorithm="fast")
    fast = centre_surround_maps(mesh, p)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    c = mean_curvature(v, f)
    eps = p.epsilon_fraction * bounding_box_diagonal(v)
    centre = np.asarray(p.scales) * eps
    sigmas = np.concatenate([centre, p.surround_factor * centre])
    idx = np.random.default_rng(0).choice(len(v), size=sample, replace=False)
    t = time.perf_counter()
    g = gaussian_weighted_averages(v, c, sigmas, p.radius_factor, centres=v[idx])
    exact_time = time.perf_counter() - t
    k = len(centre)
    exact = np.abs(g[:k] - g[k:])
    r = [float(np.corrcoef(exact[i], fast[i, idx])[0, 1]) for i in range(k)]
    print(json.dumps({"pearson_per_scale": r, "exact_time_sample": exact_time}))


def run(*args: str) -> dict:
    return run_isolated(__file__, *args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--no-exact-large",
        action="store_true",
        help="skip the exact path at 134K (about a minute or two)",
    )
    ap.add_argument(
        "--sample",
        type=int,
        default=2000,
        help="vertices for the sampled fidelity check at 537K and 1M",
    )
    ap.add_argument("--only", nargs="*", choices=list(INPUTS), default=list(INPUTS))
    ap.add_argument(
        "--worker", nargs=4, metavar=("MESH", "ALGO", "REPEATS", "OUT"), help=argparse.SUPPRESS
    )
    ap.add_argument("--sampled", nargs=3, metavar=("MESH", "SAMPLE", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--prepare", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.prepare:
        for name in a.prepare:
            load(name)
        print("{}")
        return
    if a.worker:
        worker(a.worker[0], a.worker[1], int(a.worker[2]), a.worker[3])
        return
    if a.sampled:
        sampled_raw_fidelity(a.sampled[0], int(a.sampled[1]), a.sampled[2])
        return

    # Build the subdivided meshes in their own process first, so that building them
    # does not count in the workers' peak RSS.
    run("--prepare", *a.only)
    print(
        f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; "
        f"fast: median of {a.repeats} runs (1M: of {max(1, min(a.repeats, 2))}), exact: 1 run"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.only:
            n_runs = a.repeats if name != "igea-1M" else max(1, min(a.repeats, 2))
            fast = run("--worker", name, "fast", str(n_runs), f"{tmp}/{name}-fast.npy")
            row = {
                "mesh": name,
                "n": fast["n"],
                "fast_s": float(np.median(fast["times"])),
                "fast_rss": fast["rss_peak"],
                "fast_drss": fast["rss_peak"] - fast["rss_before"],
            }
            exact_ok = name == "rocker-arm" or (name == "igea" and not a.no_exact_large)
            if exact_ok:
                ex = run("--worker", name, "exact", "1", f"{tmp}/{name}-exact.npy")
                s_fast = np.load(f"{tmp}/{name}-fast.npy")
                s_exact = np.load(f"{tmp}/{name}-exact.npy")
                row.update(
                    exact_s=ex["times"][0],
                    exact_rss=ex["rss_peak"],
                    pearson=float(np.corrcoef(s_fast, s_exact)[0, 1]),
                    pearson_what="final saliency, all vertices",
                )
            else:
                sm = run("--sampled", name, str(a.sample), f"{tmp}/{name}-sampled.json")
                row.update(
                    pearson=min(sm["pearson_per_scale"]),
                    pearson_what=f"raw S_i, {a.sample} sampled vertices, worst scale",
                    per_scale=sm["pearson_per_scale"],
                )
            rows.append(row)
            print(json.dumps(row), flush=True)

    print()
    hdr = (
        f"{'mesh':<12}{'vertices':>10}{'fast s':>9}{'exact s':>9}{'exact/fast':>11}"
        f"{'peak RSS MB':>12}{'Δ RSS MB':>10}{'Pearson':>9}  compared on"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        ex = f"{r['exact_s']:.2f}" if "exact_s" in r else "—"
        ratio = f"{r['exact_s'] / r['fast_s']:.1f}×" if "exact_s" in r else "—"
        print(
            f"{r['mesh']:<12}{r['n']:>10,}{r['fast_s']:>9.2f}{ex:>9}{ratio:>11}"
            f"{r['fast_rss']:>12.0f}{r['fast_drss']:>10.0f}{r['pearson']:>9.4f}  "
            f"{r['pearson_what']}"
        )
    print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    print("Targets: ≤ 3 s at ~100K, ≤ 30 s at ~1M, ≤ 2048 MB; Pearson ≥ 0.95.")


if __name__ == "__main__":
    main()
