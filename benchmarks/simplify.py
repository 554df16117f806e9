"""Speed and quality of the simplifiers, side by side in one run.

Speed: ``qem`` (fast-simplification, the peer), ``saliency_weighted``,
``blended`` and ``preserve`` (and pymeshlab's quality-weighted quadric edge
collapse when pymeshlab is importable; it is never a dependency) to 10 % of the
faces, median of ``--repeats`` interleaved runs, on real meshes and on igea subdivided to
~1M faces (midpoint subdivision once, 1.07M) and ~4M faces (twice, 4.3M). The
subdivided meshes' saliency is igea's Lee 2005 map carried to each new vertex
from its nearest original vertex (saliency time is not part of any timing).
Midpoint subdivision leaves flat four-triangle patches, whose collapses cost
nothing (79 % of the collapses to 10 % on the 1M mesh have key 0), so igea
Loop-subdivided once (1.07M faces, smooth, no zero-cost collapses) is timed
too. ``saliency_weighted`` runs on ``SALIENCE_THREADS`` threads (default: all
cores; fast-simplification uses one); the "sw 1 thread" column is the same
run on one, and "sw, greedy order" the same run without the engine's sweep
phase (every collapse in exact key order, as before the sweeps); where a level
takes no sweeps (below 500K faces, or free collapses first) both columns run
the same code and their ratio shows the machine's noise. Also 4-level
LOD chains (50/20/10/5 % and 10/5/2/1 %) against their finest level alone and
against their coarsest level made directly from the mesh (the same number of
collapses as the chain).

Targets: ``saliency_weighted`` ≤ 1.5× fast-simplification at 1M faces; a
4-level chain ≤ 1.5× its finest level alone.

Quality at 5 % and 1 % of the faces: symmetric Hausdorff mean (Metro-style,
one sample per face plus the vertices, normalised by the bounding-box
diagonal) and the salient-region error (mean distance from the original's
top-20 % salient region to the LOD), with saliency from
``workers.saliency.get("lee2005")``. Targets: salient-region error ≥ 30 % below
``qem``'s, global mean ≤ 1.1× ``qem``'s. These meshes are below the engine's
``Schedule.sweep_min_faces``, so their LODs are in greedy order (what the sweeps cost
in error on the 1M mesh is in the engine's Notes).

Inputs are read from ../shared/data and never copied into the repository.

Usage: ``.venv/bin/python benchmarks/simplify.py [--repeats 3] [--no-4m] [--quick]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workers.config import job_threads  # noqa: E402
from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.metrics import error_report  # noqa: E402
from workers.progress import null_progress  # noqa: E402
from workers.saliency import get as get_method  # noqa: E402
from workers.simplify import engine, get  # noqa: E402
from workers.simplify.lod import lod_chain  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "common-3d-test-models" / "data"
MESHES = {
    "horse": DATA / "horse.ply",
    "nefertiti": DATA / "nefertiti.obj",
    "igea": DATA / "igea_triangulated_from_tristrips.ply",
}
NAMES = ["qem", "saliency_weighted", "blended", "preserve"]


def load(path: Path) -> trimesh.Trimesh:
    return prepare_surface(trimesh.load(path, process=False, force="mesh")).mesh


def saliency_of(mesh: trimesh.Trimesh) -> np.ndarray:
    method = get_method("lee2005")
    return method.compute(mesh, method.params(), null_progress)


def greedy_order():
    """The engine without its sweep phase: every collapse in exact key order (the
    engine before sweeps; ``Schedule.greedy_share`` = 1)."""
    return engine.scheduling(greedy_share=1.0)


def interleaved(fns: dict, repeats: int) -> dict:
    """Median time of each callable over ``repeats`` rounds, one call of each per
    round, so that the shared machine's drift (±20 % over minutes) falls on all
    of them alike rather than on whichever ran last."""
    times: dict = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


@contextmanager
def one_thread():
    previous = os.environ.get("SALIENCE_THREADS")
    os.environ["SALIENCE_THREADS"] = "1"
    try:
        yield
    finally:
        if previous is None:
            del os.environ["SALIENCE_THREADS"]
        else:
            os.environ["SALIENCE_THREADS"] = previous


def pymeshlab_simplify(mesh, saliency, target):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces,
                               v_scalar_array=saliency))  # fmt: skip
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target), qualityweight=True, preservetopology=True,
        preserveboundary=True,
    )  # fmt: skip
    return ms.current_mesh().face_number()


def speed(label, mesh, sal, repeats, peer_pml):
    target = len(mesh.faces) // 10
    row = {"mesh": label, "faces": len(mesh.faces)}

    def run(name, context=nullcontext):
        s = get(name)
        with context():
            row[name + "_faces"] = len(s.simplify(mesh, sal, target, s.params(),
                                                  null_progress).faces)  # fmt: skip

    fns = {name: (lambda name=name: run(name)) for name in NAMES}
    fns["sw_greedy"] = lambda: run("saliency_weighted", greedy_order)
    fns["sw_1"] = lambda: run("saliency_weighted", one_thread)
    row.update(interleaved(fns, repeats))
    if peer_pml:
        row.update(interleaved({"pymeshlab": lambda: pymeshlab_simplify(mesh, sal, target)}, 1))
    return row


def chain_speed(label, mesh, sal, repeats, fractions):
    F = len(mesh.faces)
    targets = [int(F * f) for f in fractions]
    out = {"mesh": label}
    for name in ("qem", "saliency_weighted"):
        s = get(name)
        t = interleaved({
            "fine": lambda s=s: s.simplify(mesh, sal, targets[0], s.params(), null_progress),
            "coarse": lambda s=s: s.simplify(mesh, sal, targets[-1], s.params(), null_progress),
            "chain": lambda s=s: lod_chain(mesh, sal, targets, s, s.params()),
        }, repeats)  # fmt: skip
        out[name] = (t["fine"], t["coarse"], t["chain"])
    return out


def quality(label, mesh, sal):
    rows = []
    for ratio in (0.05, 0.01):
        target = int(len(mesh.faces) * ratio)
        for name in NAMES:
            s = get(name)
            lod = s.simplify(mesh, sal, target, s.params(), null_progress)
            out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
            rep = error_report(mesh, sal, out)
            rows.append({
                "mesh": label, "ratio": ratio, "name": name, "faces": rep["faces"],
                "mean": rep["hausdorff"]["mean"], "max": rep["hausdorff"]["max"],
                "region": rep["salient_region"]["mean"],
                "nonmanifold": rep["topology"]["non_manifold_edges"],
            })  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-4m", action="store_true")
    ap.add_argument("--quick", action="store_true", help="speed on igea and 1M only")
    args = ap.parse_args()
    try:
        import pymeshlab  # noqa: F401

        peer_pml = True
    except ImportError:
        peer_pml = False

    # warm the JIT caches
    warm = trimesh.creation.icosphere(3)
    for name in NAMES:
        get(name).simplify(warm, np.linspace(0, 1, len(warm.vertices)), 200, None, null_progress)
    error_report(warm, np.linspace(0, 1, len(warm.vertices)), warm)

    meshes, sal = {}, {}
    for label, path in MESHES.items():
        meshes[label] = load(path)
        t = time.perf_counter()
        sal[label] = saliency_of(meshes[label])
        print(f"{label}: {len(meshes[label].faces)} faces, lee2005 {time.perf_counter() - t:.1f} s")
    big = {"igea-1M": meshes["igea"].subdivide(), "igea-1M-loop": meshes["igea"].subdivide_loop(1)}
    if not args.no_4m:
        big["igea-4M"] = big["igea-1M"].subdivide()
    tree = cKDTree(meshes["igea"].vertices)
    for label, m in big.items():
        meshes[label] = m
        sal[label] = sal["igea"][tree.query(m.vertices)[1]]

    print("\n## Speed to 10% of faces (median of", args.repeats, "runs, seconds;",
          f"engine threads: {job_threads()})\n")  # fmt: skip
    head = ("| mesh | faces | qem | saliency_weighted | blended | preserve | sw / qem "
            "| sw, greedy order | sw / greedy | sw 1 thread | sw 1 thread / qem |")  # fmt: skip
    if peer_pml:
        head += " pymeshlab (1 run) |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    labels = ["igea", "igea-1M", "igea-1M-loop", "igea-4M"] if args.quick else list(meshes)
    for label in labels:
        if label not in meshes:
            continue
        reps = 1 if label == "igea-4M" else args.repeats
        r = speed(label, meshes[label], sal[label], reps, peer_pml)
        line = (f"| {label} | {r['faces']} | {r['qem']:.3f} | {r['saliency_weighted']:.3f} | "
                f"{r['blended']:.3f} | {r['preserve']:.3f} | "
                f"{r['saliency_weighted'] / r['qem']:.2f}× | {r['sw_greedy']:.3f} | "
                f"{r['saliency_weighted'] / r['sw_greedy']:.2f}× | {r['sw_1']:.3f} | "
                f"{r['sw_1'] / r['qem']:.2f}× |")  # fmt: skip
        if peer_pml:
            line += f" {r['pymeshlab']:.2f} |"
        print(line, flush=True)

    print("\n## 4-level LOD chain vs its finest and its coarsest level alone (seconds)\n")
    # A cascaded chain removes (1 − coarsest) / (1 − finest) times the faces its
    # finest level removes (1.9× for 50/20/10/5 %, 1.1× for 10/5/2/1 %), and as
    # many as its coarsest level made directly from the mesh.
    print("| mesh | levels | simplifier | finest alone | coarsest alone | chain "
          "| chain / finest | chain / coarsest | collapses, chain / finest |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for fractions in ((0.5, 0.2, 0.1, 0.05), (0.1, 0.05, 0.02, 0.01)):
        levels = "/".join(f"{f:.0%}" for f in fractions)
        for label in ("igea", "igea-1M", "igea-1M-loop"):
            c = chain_speed(label, meshes[label], sal[label], args.repeats, fractions)
            for name in ("qem", "saliency_weighted"):
                fine, coarse, ch = c[name]
                work = (1 - fractions[-1]) / (1 - fractions[0])
                print(f"| {label} | {levels} | {name} | {fine:.3f} | {coarse:.3f} | {ch:.3f} | "
                      f"{ch / fine:.2f}× | {ch / coarse:.2f}× | {work:.2f}× |",
                      flush=True)  # fmt: skip

    if args.quick:
        return
    print("\n## Quality (normalised by the bounding-box diagonal; ×1e-4)\n")
    print("| mesh | faces | simplifier | Hausdorff mean | vs qem | salient-region mean | vs qem "
          "| Hausdorff max | non-manifold edges |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for label in MESHES:
        rows = quality(label, meshes[label], sal[label])
        base = {(r["ratio"]): r for r in rows if r["name"] == "qem"}
        for r in rows:
            b = base[r["ratio"]]
            print(f"| {label} | {r['faces']} ({r['ratio']:.0%}) | {r['name']} | "
                  f"{r['mean'] * 1e4:.3f} | {r['mean'] / b['mean']:.2f}× | "
                  f"{r['region'] * 1e4:.3f} | {r['region'] / b['region']:.2f}× | "
                  f"{r['max'] * 1e4:.1f} | {r['nonmanifold']} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
