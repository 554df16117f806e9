"""Speed, memory and proxy fidelity of the ``learned`` saliency method.

Inputs (from ../shared/data, never copied into the repository): igea
(common-3d-test-models, 134K vertices) simplified with fast-simplification to about
100K vertices, and igea midpoint-subdivided twice (2.1M vertices) and simplified back
to about 1M. Each timing is ``learned``'s whole ``compute`` (QEM proxy, features,
trees, map back) with the shipped model, median of ``--repeats`` runs in a fresh
process per mesh (peak RSS is that process's, mesh loading included).

CPU seconds (process time, all threads) are reported beside wall seconds: wall time
also counts whatever else runs on the machine, CPU time only the method.

Proxy fidelity: Pearson correlation of the default map (a ~20K-vertex proxy) with the
unapproximated map (``proxy_vertices`` above the mesh's size: features on every vertex).

Targets: ≤ 3 s at 100K vertices, ≤ 30 s at 1M, ≤ 2 GB.

Usage: ``.venv/bin/python benchmarks/learned.py [--repeats 3] [--write]``
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.fidelity import _shared_data  # noqa: E402
from benchmarks.isolated import run_isolated  # noqa: E402

IGEA = _shared_data() / "common-3d-test-models" / "data" / "igea_triangulated_from_tristrips.ply"
CACHE = Path("/tmp/salience-bench-learned")


def mesh_file(label: str) -> Path:
    """The benchmark mesh ``label`` ("100k" or "1m"), built once into /tmp."""
    import fast_simplification

    from workers.mesh.repair import prepare_surface

    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"igea-{label}.npz"
    if path.is_file():
        return path
    m = prepare_surface(trimesh.load(IGEA, process=False, force="mesh")).mesh
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    if label == "100k":
        v, f = fast_simplification.simplify(v, f, target_count=200_000)
    else:
        for _ in range(2):
            v, f = trimesh.remesh.subdivide(v, f)
        v, f = fast_simplification.simplify(v, f, target_count=2_000_000)
    np.savez(path, v=v, f=f)
    return path


def child(label: str, repeats: int, exact: bool) -> None:
    from workers.saliency.learned import Params, compute

    z = np.load(mesh_file(label))
    mesh = trimesh.Trimesh(z["v"], z["f"], process=False)
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        s = compute(mesh, Params()).values
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    out = {"label": label, "vertices": len(mesh.vertices), "median_s": statistics.median(times),
           "times": times, "median_cpu_s": statistics.median(cpu),
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if exact:
        t = time.perf_counter()
        full = compute(mesh, Params(proxy_vertices=2_000_000)).values
        out["exact_s"] = time.perf_counter() - t
        out["proxy_vs_exact_pearson"] = float(np.corrcoef(s, full)[0, 1])
    print(json.dumps(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--exact", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-exact-1m", action="store_true",
                    help="skip the unapproximated map at 1M (slow)")
    ap.add_argument("--write", action="store_true", help="write benchmarks/results/learned.md")
    a = ap.parse_args()
    if a.child:
        child(a.child, a.repeats, a.exact)
        return
    rows = []
    for label in ("100k", "1m"):
        mesh_file(label)
        args = [__file__, "--child", label, "--repeats", str(a.repeats)]
        if label == "100k" or not a.no_exact_1m:
            args.append("--exact")
        r = run_isolated(*args)
        rows.append(r)
        print(json.dumps(r), flush=True)
    lines = ["| mesh | vertices | learned median wall s | runs s | median CPU s | peak RSS MB | "
             "r(proxy, exact) | exact s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| igea {r['label']} | {r['vertices']:,} | {r['median_s']:.2f} | "
                     + ", ".join(f"{t:.2f}" for t in r["times"])
                     + f" | {r['median_cpu_s']:.2f} | {r['peak_rss_mb']:.0f} | "
                     + (f"{r['proxy_vs_exact_pearson']:.3f} | {r['exact_s']:.1f} |"
                        if "exact_s" in r else "– | – |"))
    text = "\n".join(lines) + "\n"
    print(text)
    if a.write:
        (ROOT / "benchmarks" / "results").mkdir(parents=True, exist_ok=True)
        (ROOT / "benchmarks" / "results" / "learned.md").write_text(
            "# learned saliency: speed, memory, proxy fidelity\n\n"
            "Generated by `benchmarks/learned.py`.\n\n" + text)


if __name__ == "__main__":
    main()
