"""Exact point-to-surface distance (:class:`workers.metrics.distance.SurfaceDistance`):
the linear BVH searched by branch and bound against the previous k-d tree of triangle
proxies with certify-and-retry (the peer: ``workers/metrics/distance.py`` of ``--base``,
loaded from git into a temporary module, in the same process).

Inputs: igea at 1.07M faces (trimesh's 4-to-1 subdivision) and 269K faces (the
original), as ``benchmarks/job.py`` makes them, each with a 10 % fast-simplification
LOD. The error report's two directions: the original queried with points sampled on
the LOD, and the LOD with points sampled on the original (``--queries`` area-uniform
points each). Build and query are timed in wall time and CPU time (all threads), of
the fastest of ``--repeats``; the distances of both are compared point by point.

Why a BVH and not a uniform grid over the triangles: the queries include points far
from the surface (scan integration, animated frames), which a grid answers by
searching (D / h)³ cells or by a second, coarser level, while a hierarchy answers
them with the same descent as any other; and it needs no cell size fitted to the
triangle sizes. The grid was not built and measured here.

``--leaf`` times other leaf sizes of the new hierarchy (build and query, 1M).

The error report check: :func:`workers.metrics.error_report` of igea 269K against a
10 % and a 1 % LOD, sampled (the job's default) and exact, with the distance class of
``--base`` swapped into ``workers.metrics.report`` and ``workers.metrics.sampled``
(its ``refine_max`` faces taken from the old k-d tree, as ``--base`` did) and with
this tree's; the two report dicts compared.

Usage::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/distance.py [--base REV] [--repeats 3] \
        [--queries 50000] [--leaf 4,16] [--write]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import job  # noqa: E402
from base_tree import best_of, module_at  # noqa: E402

from benchmarks.machine import machine_load  # noqa: E402
from workers.metrics import distance as new  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "distance.md"


def old_module(base: str):
    """``workers/metrics/distance.py`` of ``base`` as a module of its own."""
    return module_at(base, "workers/metrics/distance.py", "old_distance")


def lod_of(mesh: trimesh.Trimesh, reduction: float) -> trimesh.Trimesh:
    import fast_simplification

    v, f = fast_simplification.simplify(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                        target_reduction=reduction)
    return trimesh.Trimesh(v, f, process=False)


def timed(fn, repeats: int):
    """(result, CPU seconds, wall seconds) of the fastest of ``repeats`` calls."""
    wall, cpu, out = best_of(fn, repeats)
    return out, cpu, wall


def speed_rows(old, repeats: int, queries: int) -> list[dict]:
    rows = []
    for size in ("1m", "270k"):
        original = trimesh.load(job.mesh_path(size), process=False)
        lod = lod_of(original, 0.9)
        for target, source, label in ((original, lod, "original ← LOD points"),
                                      (lod, original, "LOD ← original points")):
            pts, _, _ = new.sample_surface(source, queries, seed=1)
            row = {"mesh": f"igea {size}", "direction": label, "faces": len(target.faces)}
            dists = {}
            for name, cls in (("old", old.SurfaceDistance), ("new", new.SurfaceDistance)):
                built, row[f"{name}_build_cpu"], row[f"{name}_build_wall"] = timed(
                    lambda cls=cls, target=target: cls(target), repeats)
                dists[name], row[f"{name}_query_cpu"], row[f"{name}_query_wall"] = timed(
                    lambda built=built, pts=pts: built(pts), repeats)
                del built
            row["max_diff"] = float(np.max(np.abs(dists["new"] - dists["old"])))
            row["max_rel"] = float(np.max(np.abs(dists["new"] - dists["old"])
                                          / np.maximum(dists["old"], 1e-300)))
            row["queries"] = queries
            rows.append(row)
            print(row, flush=True)
    return rows


def leaf_rows(leaves: list[int], repeats: int, queries: int) -> list[dict]:
    original = trimesh.load(job.mesh_path("1m"), process=False)
    lod = lod_of(original, 0.9)
    pts, _, _ = new.sample_surface(lod, queries, seed=1)
    rows, keep = [], new.LEAF
    try:
        for leaf in sorted(set(leaves) | {keep}):
            new.LEAF = leaf
            built, bc, bw = timed(lambda: new.SurfaceDistance(original), repeats)
            _, qc, qw = timed(lambda built=built, pts=pts: built(pts), repeats)
            rows.append({"leaf": leaf, "build_cpu": bc, "build_wall": bw, "query_cpu": qc,
                         "query_wall": qw, "nodes": len(built.child), "default": leaf == keep})
            print(rows[-1], flush=True)
    finally:
        new.LEAF = keep
    return rows


def _float_diff(a, b) -> float:
    """Largest relative difference between the floats of two equal-shaped dicts."""
    if isinstance(a, dict):
        return max([_float_diff(a[k], b[k]) for k in a] or [0.0])
    if isinstance(a, list):
        return max([_float_diff(x, y) for x, y in zip(a, b, strict=True)] or [0.0])
    if isinstance(a, float) and a != b:
        return abs(a - b) / max(abs(a), abs(b))
    return 0.0


def report_rows(old) -> list[dict]:
    from workers.metrics import report, sampled

    class OldWithFaces(old.SurfaceDistance):
        def faces_near(self, points, k):  # what refine_max did at --base
            _, near = self.tree.query(points, k=min(k, self.n_proxies))
            return np.unique(self.owner[np.asarray(near).reshape(-1)])

    original = trimesh.load(job.mesh_path("270k"), process=False)
    v = np.asarray(original.vertices)
    # a smooth map with a salient region (the report only interpolates it)
    sal = np.exp(-np.sum((v - v.mean(0)) ** 2, axis=1) / np.ptp(v, axis=0).max() ** 2 * 8)
    rows = []
    for reduction in (0.9, 0.99):
        lod = lod_of(original, reduction)
        for exact in (False, True):
            out = {}
            for name, cls in (("old", OldWithFaces), ("new", new.SurfaceDistance)):
                report.SurfaceDistance = sampled.SurfaceDistance = cls
                try:
                    t = time.process_time()
                    out[name] = report.error_report(original, sal, lod, exact=exact)
                    out[f"{name}_cpu"] = time.process_time() - t
                finally:
                    report.SurfaceDistance = sampled.SurfaceDistance = new.SurfaceDistance
            rows.append({"lod": f"{100 - round(reduction * 100)} %", "faces": len(lod.faces),
                         "mode": out["new"]["sampling"]["mode"],
                         "identical": out["old"] == out["new"],
                         "max_rel": _float_diff(out["old"], out["new"]),
                         "old_cpu": out["old_cpu"], "new_cpu": out["new_cpu"],
                         "hausdorff_max": out["new"]["hausdorff"]["max"],
                         "measured": out["new"]["sampling"]["measured"]})
            print(rows[-1], flush=True)
    return rows


def render(speed, leaves, reports, base: str, load: str) -> str:
    out = [
        "# Exact point-to-surface distance: linear BVH vs proxy k-d tree",
        "",
        "Regenerate: `PYTHONPATH=$PWD .venv/bin/python benchmarks/distance.py --write`.",
        "",
        f"New: `SurfaceDistance` of this tree (linear BVH, leaves of ≤ {new.LEAF} faces, "
        "branch and bound). Old (peer): `SurfaceDistance` of "
        f"`{base}` (cKDTree over triangle proxies, k = 16, certify and retry), loaded from "
        "git in the same process. CPU = process time over all threads, of the fastest "
        f"of the repeats. Machine: {load} (other work shares the machine: the "
        "CPU columns are the ones to compare).",
        "",
        "## Build and query",
        "",
        f"{speed[0]['queries']} area-uniform query points per row; the LOD is "
        "fast-simplification to 10 %.",
        "",
        "| mesh | target (faces) | build old s CPU / wall | build new s CPU / wall | "
        "new/old CPU | query old µs/pt CPU / wall | query new µs/pt CPU / wall | "
        "new/old CPU | max abs diff | max rel diff |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in speed:
        q = 1e6 / r["queries"]
        out.append(
            f"| {r['mesh']} | {r['direction']} ({r['faces']:,}) "
            f"| {r['old_build_cpu']:.3f} / {r['old_build_wall']:.3f} "
            f"| {r['new_build_cpu']:.3f} / {r['new_build_wall']:.3f} "
            f"| {r['new_build_cpu'] / r['old_build_cpu']:.2f} "
            f"| {r['old_query_cpu'] * q:.2f} / {r['old_query_wall'] * q:.2f} "
            f"| {r['new_query_cpu'] * q:.2f} / {r['new_query_wall'] * q:.2f} "
            f"| {r['new_query_cpu'] / r['old_query_cpu']:.2f} "
            f"| {r['max_diff']:.3g} | {r['max_rel']:.3g} |")
    if leaves:
        out += ["", "## Leaf size (new only, igea 1M ← its 10 % LOD's points)", "",
                "| faces per leaf (most) | nodes | build s CPU / wall | query s CPU / wall |",
                "|---|---|---|---|"]
        for r in leaves:
            mark = " (default)" if r["default"] else ""
            out.append(f"| {r['leaf']}{mark} | {r['nodes']:,} | {r['build_cpu']:.3f} / "
                       f"{r['build_wall']:.3f} | {r['query_cpu']:.3f} / {r['query_wall']:.3f} |")
    if reports:
        out += ["", "## The error report, old vs new distance class", "",
                "`error_report(igea 269K, map, LOD)` with the old and with the new class in "
                "`workers.metrics.report` and `workers.metrics.sampled`; the whole report "
                "dict compared with `==`.", "",
                "| LOD | faces | mode | points measured | dicts identical | max rel diff "
                "of any float | report s CPU old / new | Hausdorff max |",
                "|---|---|---|---|---|---|---|---|"]
        for r in reports:
            out.append(f"| {r['lod']} | {r['faces']:,} | {r['mode']} | {r['measured']} "
                       f"| {'yes' if r['identical'] else 'no'} | {r['max_rel']:.3g} "
                       f"| {r['old_cpu']:.2f} / {r['new_cpu']:.2f} | {r['hausdorff_max']:.6g} |")
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    # 0a0acc3: the last release with the proxy k-d tree
    ap.add_argument("--base", default="0a0acc3")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--queries", type=int, default=50_000)
    ap.add_argument("--leaf", default="4,16", help="other leaf sizes to time ('' for none)")
    ap.add_argument("--no-report", action="store_true")
    ap.add_argument("--write", action="store_true", help=f"write {RESULTS.relative_to(ROOT)}")
    args = ap.parse_args()
    old = old_module(args.base)
    # compile both first (numba), so that no timing holds a compilation
    warm = trimesh.creation.icosphere(1)
    for cls in (old.SurfaceDistance, new.SurfaceDistance):
        cls(warm)(np.random.default_rng(0).normal(size=(10, 3)))
    load = machine_load()
    speed = speed_rows(old, args.repeats, args.queries)
    leaves = leaf_rows([int(x) for x in args.leaf.split(",") if x], args.repeats, args.queries)
    reports = [] if args.no_report else report_rows(old)
    text = render(speed, leaves, reports, args.base,
                  f"{load} at the start, {machine_load()} at the end")
    print(text)
    if args.write:
        RESULTS.write_text(text)


if __name__ == "__main__":
    main()
