"""Pruned view choice against the full rule: the same view, and what it saves.

``best_viewpoint`` (the thumbnail's view, 001 Section 5.3) and ``best_view_set`` (the
LOD report's comparison views, 000 Section 3.5) can first score every candidate on an
estimate (half-size renders, a random subset of at most ``PRUNE_SAMPLE`` vertices) and
then in full only those within ``PRUNE_BAND`` of the best estimate
(``workers/render/select.py``). This benchmark runs both ways on real meshes of
``../shared/data`` with the default method's map (``learned``), on one Renderer per
mesh, and reports whether the pruned choice is the full rule's and the time of each
(the fastest of three runs; the full rule is the peer, measured in the same run).
The results choose ``PRUNE_VIEW_VERTICES`` (single view) and ``PRUNE_VERTICES`` (sets).

Usage: ``.venv/bin/python benchmarks/view_pruning.py`` (a few minutes); writes
``benchmarks/results/view_pruning.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from base_tree import best_of  # noqa: E402
from machine import machine_load  # noqa: E402

from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.render import Renderer, select  # noqa: E402
from workers.saliency import learned  # noqa: E402

DATA = next((p for p in (ROOT / "shared/data", ROOT.parent / "shared/data",
                         Path("/work/shared/data")) if p.exists()), Path("/work/shared/data"))
MODELS = DATA / "common-3d-test-models" / "data"
MESHES = ["alligator.obj", "homer.obj", "cheburashka.obj", "rocker-arm.obj", "beast.obj",
          "stanford-bunny.obj", "horse.ply", "nefertiti.obj", "ogre.obj",
          "igea_triangulated_from_tristrips.ply"]
RESULT = ROOT / "benchmarks" / "results" / "view_pruning.md"


def _fastest(fn, repeats: int = 3):
    """(wall s, result) of the fastest of ``repeats`` calls (:func:`base_tree.best_of`)."""
    best, _cpu, out = best_of(fn, repeats)
    return best, out


def measure(path: Path) -> dict:
    surface = prepare_surface(trimesh.load(path, process=False, force="mesh")).mesh
    sal = np.asarray(learned.compute(surface, learned.Params()).values, dtype=np.float64)
    r = Renderer(surface, welded=True)
    select.best_viewpoint(r, sal, select.sphere_views()[:4])  # kernels, normals, BVH
    row = {"mesh": path.name, "vertices": len(surface.vertices)}
    saved = select.PRUNE_VIEW_VERTICES, select.PRUNE_VERTICES
    try:
        select.PRUNE_VIEW_VERTICES = select.PRUNE_VERTICES = 1 << 62  # the full rule
        t_full, full = _fastest(lambda: select.best_viewpoint(r, sal, prune=True))
        ts_full, full_set = _fastest(lambda: select.best_view_set(r, sal, prune=True))
        select.PRUNE_VIEW_VERTICES = select.PRUNE_VERTICES = 0  # always prune
        t_pr, pruned = _fastest(lambda: select.best_viewpoint(r, sal, prune=True))
        ts_pr, pruned_set = _fastest(lambda: select.best_view_set(r, sal, prune=True))
    finally:
        select.PRUNE_VIEW_VERTICES, select.PRUNE_VERTICES = saved
    row.update(
        view_same=pruned.best == full.best, view_kept=int(np.isfinite(pruned.scores).sum()),
        views=len(pruned.scores), t_full=t_full, t_pruned=t_pr,
        set_same=pruned_set.best_set == full_set.best_set,
        set_kept=int(np.isfinite(pruned_set.view_scores).sum()),
        set_views=len(pruned_set.view_scores), ts_full=ts_full, ts_pruned=ts_pr)
    return row


def main() -> None:
    load_before = machine_load()
    rows = []
    for name in MESHES:
        rows.append(measure(MODELS / name))
        r = rows[-1]
        print(f"{r['mesh']}: view same {r['view_same']} {r['t_pruned']:.3f}/{r['t_full']:.3f} s,"
              f" set same {r['set_same']} {r['ts_pruned']:.3f}/{r['ts_full']:.3f} s", flush=True)
    lines = [
        "# Pruned view choice against the full rule (benchmarks/view_pruning.py)\n",
        f"Default method's map (learned) on each welded surface, one Renderer per mesh; "
        f"seconds are the fastest of 3 runs, the full rule measured in the same run; "
        f"{load_before} at the start, {machine_load()} at the end. *kept*: candidates "
        "scored in full after the estimate.\n",
        "| mesh | vertices | view: same as full | kept / views | pruned s | full s | "
        "pruned / full | set: same as full | kept / set views | pruned s | full s | "
        "pruned / full |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mesh']} | {r['vertices']:,} | {'yes' if r['view_same'] else 'NO'} | "
            f"{r['view_kept']} / {r['views']} | {r['t_pruned']:.3f} | {r['t_full']:.3f} | "
            f"{r['t_pruned'] / r['t_full']:.2f} | {'yes' if r['set_same'] else 'NO'} | "
            f"{r['set_kept']} / {r['set_views']} | {r['ts_pruned']:.3f} | {r['ts_full']:.3f} | "
            f"{r['ts_pruned'] / r['ts_full']:.2f} |")
    view_ratio = np.exp(np.mean([np.log(r["t_pruned"] / r["t_full"]) for r in rows]))
    set_ratio = np.exp(np.mean([np.log(r["ts_pruned"] / r["ts_full"]) for r in rows]))
    lines += [
        "",
        f"Geometric mean pruned / full: single view {view_ratio:.2f}, view sets "
        f"{set_ratio:.2f}. Same choice: single view "
        f"{sum(r['view_same'] for r in rows)} of {len(rows)}, sets "
        f"{sum(r['set_same'] for r in rows)} of {len(rows)}.",
        "",
        "Decision (workers/render/select.py): the single view prunes at every size "
        "(`PRUNE_VIEW_VERTICES = 0`); the sets prune only above `PRUNE_VERTICES` "
        "vertices, since most of their views stay within the band and the estimate "
        "costs about what it saves on these meshes.",
        "",
    ]
    RESULT.write_text("\n".join(lines))
    print(RESULT.read_text())


if __name__ == "__main__":
    main()
