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
LOD chains (50/20/10/5 % and 10/5/2/1 %) against their coarsest level made
directly from the mesh (the same number of collapses as the chain).

Targets: ``saliency_weighted`` ≤ 1.5× fast-simplification at 1M faces; a
4-level chain ≤ 1.5× the time of making its most-reduced level directly (the
chain's overhead for its intermediate levels).

Quality at 5 % and 1 % of the faces: symmetric Hausdorff mean (Metro-style,
one sample per face plus the vertices, normalised by the bounding-box
diagonal) and the salient-region error (mean distance from the original's
top-20 % salient region to the LOD), with saliency from
``workers.saliency.get("lee2005")``, for every simplifier with its defaults and
for ``saliency_weighted`` with each of its weightings. Targets: salient-region
error ≤ 0.70× ``qem``'s, global mean ≤ 1.1× ``qem``'s (the "targets" column).
These meshes are below the engine's ``Schedule.sweep_min_faces``, so their LODs are
in greedy order (what the sweeps cost in error on the 1M mesh is in the engine's
Notes).

Inputs are read from ../shared/data (or ``$SHARED_DATA``) and never copied into the
repository. The
tables go to stdout and to ``--out`` (default ``benchmarks/results/simplify.md``,
regenerated on every run, with the command line and the machine's load).

Usage: ``.venv/bin/python benchmarks/simplify.py [--repeats 3] [--no-4m]
[--quick | --quality-only] [--out PATH]``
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

from benchmarks.machine import machine_load  # noqa: E402
from workers.config import job_threads  # noqa: E402
from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.metrics import error_report  # noqa: E402
from workers.progress import null_progress  # noqa: E402
from workers.saliency import get as get_method  # noqa: E402
from workers.simplify import engine, get  # noqa: E402
from workers.simplify.lod import lod_chain  # noqa: E402

# ../shared/data beside the checkout; SHARED_DATA names it from elsewhere (a worktree).
SHARED = Path(os.environ.get("SHARED_DATA", ROOT.parent / "shared" / "data"))
DATA = SHARED / "common-3d-test-models" / "data"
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
    return method.compute(mesh, method.params(), null_progress).values


def greedy_order():
    """The engine without its sweep phase: every collapse in exact key order (the
    engine before sweeps; ``Schedule.greedy_share`` = 1)."""
    return engine.scheduling(greedy_share=1.0)


def interleaved(fns: dict, repeats: int) -> dict:
    """Median time of each callable over ``repeats`` rounds, one call of each per
    round, so that a drift in the machine's speed falls on all of them alike rather
    than on whichever ran last."""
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
            "coarse": lambda s=s: s.simplify(mesh, sal, targets[-1], s.params(), null_progress),
            "chain": lambda s=s: lod_chain(mesh, sal, targets, s, s.params()),
        }, repeats)  # fmt: skip
        out[name] = (t["coarse"], t["chain"])
    return out


WEIGHTINGS = ("lee2005", "linear", "exponential")


def variants() -> list[tuple[str, dict]]:
    """Quality rows: every simplifier with its defaults, and saliency_weighted with
    each of its other weightings."""
    default = get("saliency_weighted").params().weighting
    others = [("saliency_weighted", {"weighting": w}) for w in WEIGHTINGS if w != default]
    return [("qem", {}), ("saliency_weighted", {}), *others, ("blended", {}), ("preserve", {})]


REGION_TARGET, MEAN_TARGET = 0.70, 1.1


def variant_label(name, overrides):
    if name != "saliency_weighted":
        return name
    if not overrides:
        return f"saliency_weighted (default: {get(name).params().weighting})"
    return f"saliency_weighted, weighting {overrides['weighting']}"


def quality(label, mesh, sal):
    rows = []
    for ratio in (0.05, 0.01):
        target = int(len(mesh.faces) * ratio)
        for name, overrides in variants():
            s = get(name)
            lod = s.simplify(mesh, sal, target, s.params(**overrides), null_progress)
            out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
            rep = error_report(mesh, sal, out, exact=True)  # the dense report: comparable
            rows.append({
                "mesh": label, "ratio": ratio, "name": variant_label(name, overrides),
                "faces": rep["faces"],
                "mean": rep["hausdorff"]["mean"], "max": rep["hausdorff"]["max"],
                "region": rep["salient_region"]["mean"],
                "nonmanifold": rep["topology"]["non_manifold_edges"],
            })  # fmt: skip
    return rows


class Report:
    """Lines printed as they come and written to the results file at the end."""

    def __init__(self):
        self.lines: list[str] = []

    def __call__(self, line: str = "") -> None:
        print(line, flush=True)
        self.lines.append(line)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-4m", action="store_true")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="speed on igea and 1M only")
    mode.add_argument("--quality-only", action="store_true", help="the quality table only")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "simplify.md")
    args = ap.parse_args()
    try:
        import pymeshlab  # noqa: F401

        peer_pml = True
    except ImportError:
        peer_pml = False
    emit = Report()
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load_before = machine_load()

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
    if not args.quality_only:
        big = {"igea-1M": meshes["igea"].subdivide(),
               "igea-1M-loop": meshes["igea"].subdivide_loop(1)}  # fmt: skip
        if not args.no_4m:
            big["igea-4M"] = big["igea-1M"].subdivide()
        tree = cKDTree(meshes["igea"].vertices)
        for label, m in big.items():
            meshes[label] = m
            sal[label] = sal["igea"][tree.query(m.vertices)[1]]

    if not args.quality_only:
        speed_tables(emit, args, meshes, sal, peer_pml)
    if not args.quick:
        quality_notes(emit, quality_table(emit, meshes, sal))

    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join(["benchmarks/simplify.py", *sys.argv[1:]])
    header = [
        "# benchmarks/simplify.py results",
        "",
        f"Generated by `{command}` on {started}, engine threads {job_threads()}; "
        f"machine shared with other jobs: {load_before} at the start, "
        f"{machine_load()} at the end. Ratios compare runs interleaved in this one "
        "run, so the load falls on both sides alike.",
        "",
    ]
    args.out.write_text("\n".join(header + emit.lines) + "\n")
    print(f"\nwritten to {args.out}")


def speed_tables(emit, args, meshes, sal, peer_pml) -> None:
    emit(f"## Speed to 10% of faces (median of {args.repeats} runs, seconds; "
         f"engine threads: {job_threads()})")  # fmt: skip
    emit()
    head = ("| mesh | faces | qem | saliency_weighted | blended | preserve | sw / qem "
            "| sw, greedy order | sw / greedy | sw 1 thread | sw 1 thread / qem |")  # fmt: skip
    if peer_pml:
        head += " pymeshlab (1 run) |"
    emit(head)
    emit("|" + "---|" * (head.count("|") - 1))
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
        emit(line)

    emit()
    emit("## 4-level LOD chain vs its most-reduced level made directly (seconds)")
    emit()
    emit("Target: chain ≤ 1.5× its coarsest level alone. Both remove the same number of "
         "faces; the ratio is what the intermediate levels cost (their extraction and "
         "the restarts between levels).")  # fmt: skip
    emit()
    emit("| mesh | levels | simplifier | coarsest alone | chain | chain / coarsest | target |")
    emit("|---|---|---|---|---|---|---|")
    for fractions in ((0.5, 0.2, 0.1, 0.05), (0.1, 0.05, 0.02, 0.01)):
        levels = "/".join(f"{f:.0%}" for f in fractions)
        for label in ("igea", "igea-1M", "igea-1M-loop"):
            c = chain_speed(label, meshes[label], sal[label], args.repeats, fractions)
            for name in ("qem", "saliency_weighted"):
                coarse, ch = c[name]
                met = "met" if ch / coarse <= 1.5 else "missed"
                emit(f"| {label} | {levels} | {name} | {coarse:.3f} | {ch:.3f} | "
                     f"{ch / coarse:.2f}× | {met} |")  # fmt: skip
    emit()


def quality_table(emit, meshes, sal) -> list[dict]:
    emit("## Quality (normalised by the bounding-box diagonal; ×1e-4)")
    emit()
    emit(f"Targets: salient-region mean ≤ {REGION_TARGET:.2f}× qem's and Hausdorff mean "
         f"≤ {MEAN_TARGET:.1f}× qem's; saliency from lee2005.")  # fmt: skip
    emit()
    emit("| mesh | faces | simplifier | Hausdorff mean | vs qem | salient-region mean | vs qem "
         "| targets | Hausdorff max | non-manifold edges |")  # fmt: skip
    emit("|---|---|---|---|---|---|---|---|---|---|")
    out = []
    for label in MESHES:
        rows = quality(label, meshes[label], sal[label])
        base = {(r["ratio"]): r for r in rows if r["name"] == "qem"}
        for r in rows:
            b = base[r["ratio"]]
            r["vs_mean"], r["vs_region"] = r["mean"] / b["mean"], r["region"] / b["region"]
            region_ok, mean_ok = r["vs_region"] <= REGION_TARGET, r["vs_mean"] <= MEAN_TARGET
            if r["name"] == "qem":
                met = "—"
            else:
                met = {(True, True): "both", (True, False): "region only",
                       (False, True): "global only", (False, False): "neither"}[
                    (region_ok, mean_ok)]  # fmt: skip
            emit(f"| {label} | {r['faces']} ({r['ratio']:.0%}) | {r['name']} | "
                 f"{r['mean'] * 1e4:.3f} | {r['vs_mean']:.2f}× | "
                 f"{r['region'] * 1e4:.3f} | {r['vs_region']:.2f}× | {met} | "
                 f"{r['max'] * 1e4:.1f} | {r['nonmanifold']} |")  # fmt: skip
            out.append(r)
    emit()
    return out


def missed(r) -> str:
    """The targets a quality row misses, with its ratios ('' when it meets both)."""
    out = []
    if r["vs_region"] > REGION_TARGET:
        out.append(f"salient region {r['vs_region']:.2f}×")
    if r["vs_mean"] > MEAN_TARGET:
        out.append(f"global {r['vs_mean']:.2f}×")
    return ", ".join(out)


def quality_notes(emit, rows) -> None:
    emit("## Notes")
    emit()
    emit("Where each simplifier misses a target in the table above (ratios to qem):")
    emit()
    for name in dict.fromkeys(r["name"] for r in rows if r["name"] != "qem"):
        misses = [f"{r['mesh']} {r['ratio']:.0%}: {missed(r)}" for r in rows
                  if r["name"] == name and missed(r)]  # fmt: skip
        emit(f"- {name}: " + ("; ".join(misses) if misses else "meets both on every row"))
    emit()
    emit("Decisions (issue 25): `saliency_weighted`'s default weighting is the one that "
         "meets both targets on every row, `linear`; Lee 2005's own λ-step rule stays "
         "available as `weighting: \"lee2005\"`, exactly as the paper has it. `blended` "
         "and `preserve` keep their papers' parameters: their salient-region error on "
         "nefertiti (0.72–0.79× qem when decided) is accepted as measured, with no tuning "
         "toward the number.")  # fmt: skip


if __name__ == "__main__":
    main()
