"""Speed, memory and fidelity of Wu et al. 2013 mesh saliency with global rarity.

Each run is a fresh subprocess (peak RSS per run, ``ru_maxrss``); numba's cached
kernels are loaded by a warm-up call on a small mesh that is not timed. Times are per
stage, from the method's progress reports:

- ``proxy``: QEM simplification to ``proxy_vertices`` (20,000 by default; only above it)
- ``frames`` (normals + principal directions), ``heights`` (16 × 16 height maps at
  3 scales), ``zernike`` (moment magnitudes): the multi-scale descriptor, Sec. 4.1
- ``segment`` (Felzenszwalb–Huttenlocher) and ``local`` (Eq. 5–6), Sec. 4.2
- ``k-means`` and ``global`` (Eq. 9–10), Sec. 5
- ``map``: nearest-vertex transfer + smoothing back to the full mesh

Peers measured in the same run:

- the full computation without a proxy (``proxy_vertices=0``) where it finishes in
  reasonable time: its time, and the Pearson correlation of the two final maps
  (the ≥ 0.95 requirement of the proxy path);
- ray casting (Embree via trimesh/embreex) instead of rasterisation for the height
  maps at ~10K vertices: the same maps, a time ratio for the descriptor stage.

Inputs (real meshes from ../shared/data, never copied into the repository):
rocker-arm (10,044 V), horse (48,485 V), igea (134,345 V), and igea Loop-subdivided once,
midpoint-subdivided once and simplified to 2.0M faces (1,000,002 V; see
``benchmarks/lee2005.py``, whose cached build it shares).

Targets (2-core machine): ≤ 3 s at ~100K vertices, ≤ 30 s at ~1M, ≤ 2 GB.

Usage: ``.venv/bin/python benchmarks/global_rarity.py [--only rocker-arm igea ...]
[--no-full-large]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from isolated import run_isolated

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from lee2005 import DATA, rss_mb  # noqa: E402
from lee2005 import load as lee_load  # noqa: E402

INPUTS = ["rocker-arm", "horse", "igea", "igea-1M"]

# Wu et al. 2013, Table 1 (dual-core 2.93 GHz, 4 GB): descriptor in minutes, the rest s.
PAPER = [
    ("Lion", "32K", 6.09, 0.59, 0.042, 2.497, 3.141),
    ("Armadillo", "34K", 5.76, 0.62, 0.046, 2.749, 3.433),
    ("Bimba", "30K", 4.65, 0.58, 0.040, 2.304, 2.783),
    ("Dragon", "26K", 3.72, 0.56, 0.036, 1.455, 2.253),
    ("Gargo", "35K", 7.44, 0.65, 0.048, 2.825, 3.648),
    ("Venus", "22K", 3.39, 0.55, 0.031, 1.231, 1.703),
]

STAGES = {
    "proxy": "proxy",
    "descriptor: frames": "frames",
    "descriptor: heights": "heights",
    "descriptor: zernike": "zernike",
    "segmentation": "segment",
    "local contrast": "local",
    "k-means": "k-means",
    "global rarity": "global",
    "combine": "combine",
    "map to full": "map",
}
COLS = ["proxy", "frames", "heights", "zernike", "segment", "local", "k-means", "global",
        "combine", "map"]


def load(name: str):
    import trimesh

    if name == "horse":
        m = trimesh.load(DATA / "horse.ply", process=False)
        m.merge_vertices()
        return trimesh.Trimesh(m.vertices, m.faces, process=False)
    return lee_load(name)


def worker(name: str, mode: str, out: str) -> None:
    import trimesh

    from workers.saliency.global_rarity import Params, compute

    warm = trimesh.creation.icosphere(3)
    compute(warm, Params(), lambda f, s: None)
    compute(warm, Params(heights="raycast"), lambda f, s: None)
    mesh = load(name)
    before = rss_mb()
    params = {
        "proxy": Params(),
        "full": Params(proxy_vertices=0),
        "raycast": Params(proxy_vertices=0, heights="raycast"),
    }[mode]
    marks: list[tuple[float, str]] = []

    def progress(fraction: float, stage: str) -> None:
        if not marks or marks[-1][1] != stage:
            marks.append((time.perf_counter(), stage))

    t = time.perf_counter()
    s = compute(mesh, params, progress).values
    total = time.perf_counter() - t
    marks.append((time.perf_counter(), "end"))
    stages: dict[str, float] = {}
    for (t0, st), (t1, _) in zip(marks[:-1], marks[1:], strict=True):
        key = STAGES.get(st)
        if key:
            stages[key] = stages.get(key, 0.0) + t1 - t0
    np.save(out, s)
    print(json.dumps({"n": len(mesh.vertices), "total": total, "stages": stages,
                      "rss_before": before, "rss_peak": rss_mb()}))


def run(*args: str) -> dict:
    return run_isolated(__file__, *args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=INPUTS, default=INPUTS)
    ap.add_argument("--no-full-large", action="store_true",
                    help="skip the full (no-proxy) peer at 134K (a minute or more)")
    ap.add_argument("--worker", nargs=3, metavar=("MESH", "MODE", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--prepare", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.prepare:
        for name in a.prepare:
            load(name)
        print("{}")
        return
    if a.worker:
        worker(*a.worker)
        return

    run("--prepare", *a.only)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.only:
            res = run("--worker", name, "proxy", f"{tmp}/{name}-proxy.npy")
            row = {"mesh": name, "mode": "default", **res}
            rows.append(row)
            print(json.dumps(row), flush=True)
            peers = []
            if name == "rocker-arm":
                peers = ["raycast"]
            elif name == "horse" or (name == "igea" and not a.no_full_large):
                peers = ["full"]
            for peer in peers:
                pres = run("--worker", name, peer, f"{tmp}/{name}-{peer}.npy")
                s0 = np.load(f"{tmp}/{name}-proxy.npy")
                s1 = np.load(f"{tmp}/{name}-{peer}.npy")
                prow = {"mesh": name, "mode": peer, **pres,
                        "pearson": float(np.corrcoef(s0, s1)[0, 1])}
                rows.append(prow)
                print(json.dumps(prow), flush=True)

    print()
    hdr = (f"{'mesh':<11}{'mode':<9}{'vertices':>10}{'total s':>9}"
           + "".join(f"{c:>9}" for c in COLS) + f"{'peak MB':>9}{'r vs default':>13}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        st = r["stages"]
        cells = "".join(f"{st[c]:>9.2f}" if c in st else f"{'—':>9}" for c in COLS)
        pr = f"{r['pearson']:>13.4f}" if "pearson" in r else f"{'':>13}"
        print(f"{r['mesh']:<11}{r['mode']:<9}{r['n']:>10,}{r['total']:>9.2f}{cells}"
              f"{r['rss_peak']:>9.0f}{pr}")
    print("\nratios (peer / default, same run):")
    by = {(r["mesh"], r["mode"]): r for r in rows}
    for (mesh, mode), r in by.items():
        if mode == "default" or (mesh, "default") not in by:
            continue
        d = by[(mesh, "default")]
        if mode == "raycast":
            ray = r["stages"]["heights"]
            ras = d["stages"]["heights"]
            print(f"  {mesh}: height maps by ray casting {ray:.2f} s vs rasterising "
                  f"{ras:.2f} s = {ray / ras:.1f}×; saliency Pearson {r['pearson']:.4f}")
        else:
            print(f"  {mesh}: full computation {r['total']:.2f} s vs proxy {d['total']:.2f} s "
                  f"= {r['total'] / d['total']:.1f}×; Pearson {r['pearson']:.4f}")
    print("\nWu et al. 2013, Table 1 (their machine: dual-core 2.93 GHz):")
    print(f"{'model':<11}{'verts':>6}{'descriptor':>12}{'K-M s':>8}{'global s':>9}"
          f"{'segment s':>10}{'local s':>9}")
    for m, nv, desc, km, glob, seg, loc in PAPER:
        print(f"{m:<11}{nv:>6}{desc:>9.2f} min{km:>8.2f}{glob:>9.3f}{seg:>10.3f}{loc:>9.3f}")
    print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    print("Targets: ≤ 3 s at ~100K, ≤ 30 s at ~1M, ≤ 2048 MB; proxy Pearson ≥ 0.95.")


if __name__ == "__main__":
    main()
