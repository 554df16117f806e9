"""Method visual_attention (Rouhafzay & Cretu): time per stage and LOD quality (Sec. 4).

Speed: the whole method — lee2005 curvature, 62 views rendered at 600×450, nine
conspicuity maps and Eq. 2–3 per view, best set, occlusion test, salient points,
per-vertex back-projection — on real meshes from ../shared/data, wall time and CPU
seconds per stage. Peers in the same run: ``lee2005`` alone (the curvature input) and
the bare renderer (62 casts + shading, the floor of any rendered-view method).
Target: ≤ 20 s wall for nefertiti (100K faces) with all 62 views at 600×450.

Quality as the paper's Sec. 4: each mesh simplified to 1500 and 3000 faces by
``preserve`` with the method's salient points (Sec. 3.8–3.9, Eq. 10 rings), plain
``qem`` (fast-simplification) and ``saliency_weighted`` driven by ``lee2005``; Metro
mean error (``workers.metrics.hausdorff``, symmetric mean, fraction of the bounding-box
diagonal) and render 1 − SSIM (``workers.metrics.image.ImageError``, the pipeline's
comparison views: the best set of the lee2005 map plus top and bottom, 400×300).
``preserve`` cannot remove faces of its locked region, so its achieved face count is
printed next to the target. ``preserve+VA`` locks Eq. 10's NPN *rings* around each
point (the simplifier's default reading), ``preserve+VA n`` the point and its NPN
nearest neighbours (``neighbours='nearest'``, the literal "number of preserved
neighbors"), ``engine`` the same collapse engine with no point locked (separates
the effect of the points from that of the engine).

Usage: ``.venv/bin/python benchmarks/visual_attention.py [--meshes NAME ...] [--quick]``
(``--quick``: 160×120 views, one view set, fandisk only).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.metrics import hausdorff  # noqa: E402
from workers.metrics.image import ImageError, comparison_views  # noqa: E402
from workers.progress import null_progress  # noqa: E402
from workers.render import Renderer, Shading, attention_views, mesh_colouring, render  # noqa: E402
from workers.saliency import lee2005  # noqa: E402
from workers.saliency.visual_attention import MethodParams, analyse  # noqa: E402
from workers.simplify import get as get_simplifier  # noqa: E402
from workers.simplify.guided import PreserveParams  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "common-3d-test-models" / "data"
#: name → (file, up axis)
MESHES = {
    "fandisk": (DATA / "fandisk.obj", "y"),
    "bunny": (DATA / "stanford-bunny.obj", "y"),
    "rocker-arm": (DATA / "rocker-arm.obj", "y"),
    "horse": (DATA / "horse.ply", "y"),
    "nefertiti": (DATA / "nefertiti.obj", "z"),
}
TARGETS = (1500, 3000)


def load(path: Path) -> trimesh.Trimesh:
    return prepare_surface(trimesh.load(path, process=False, force="mesh")).mesh


def render_floor(mesh: trimesh.Trimesh, p: MethodParams) -> float:
    """Wall seconds to render the views the method renders (BVH, cast, shading)."""
    t = time.perf_counter()
    r = Renderer(mesh, up=p.up)
    colouring = mesh_colouring(mesh)
    vs = attention_views()
    sets = range(len(vs.sets)) if p.view_sets is None else p.view_sets
    for g in np.unique(vs.sets[list(sets)].ravel()):
        az, el = vs.viewpoints[g]
        render(r, az, el, p.image_width, p.image_height, colouring, Shading(), margin=p.margin)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="*", default=list(MESHES), help=f"of {list(MESHES)}")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-quality", action="store_true", help="speed table only")
    a = ap.parse_args()
    names = ["fandisk"] if a.quick else a.meshes
    extra = dict(image_width=160, image_height=120, view_sets=[0]) if a.quick else {}
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    speed, quality = [], []
    for name in names:
        path, up = MESHES[name]
        mesh = load(path)
        p = MethodParams(up=up, **extra)
        t = time.perf_counter()
        lee = lee2005.compute(mesh, lee2005.Params(), null_progress).values
        t_lee = time.perf_counter() - t
        t_render = render_floor(mesh, p)
        t = time.perf_counter()
        c = time.process_time()
        res = analyse(mesh, p, curvature=None)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        speed.append((name, len(mesh.faces), len(res.viewpoints) + len(res.extra_views),
                      wall, cpu, t_lee, t_render, res.timings, len(res.points.vertices),
                      len(res.extra_views)))
        print(f"{name}: {len(mesh.faces):,} faces, {wall:.1f} s wall, {cpu:.1f} CPU-s, "
              f"{len(res.points.vertices)} salient points, {len(res.extra_views)} extra views, "
              f"best set {res.best_set}", flush=True)
        if a.no_quality:
            continue
        renderer = Renderer(mesh, up=up)
        image_error = ImageError(mesh, comparison_views(renderer, lee), renderer=renderer)
        runs = {
            "preserve+VA": (get_simplifier("preserve"), res.saliency,
                            PreserveParams(points=res.points.vertices.tolist())),
            "preserve+VA n": (get_simplifier("preserve"), res.saliency,
                              PreserveParams(points=res.points.vertices.tolist(),
                                             neighbours="nearest")),
            "engine": (get_simplifier("preserve"), res.saliency, PreserveParams(points=[])),
            "qem": (get_simplifier("qem"), None, None),
            "weighted+lee": (get_simplifier("saliency_weighted"), lee, None),
        }
        for target in TARGETS:
            if target >= len(mesh.faces):
                continue
            for label, (simp, sal, params) in runs.items():
                t = time.perf_counter()
                out = simp.simplify(mesh, sal, target, params or simp.params(), null_progress)
                dt = time.perf_counter() - t
                lod = trimesh.Trimesh(out.vertices, out.faces, process=False)
                metro = hausdorff(mesh, lod)["symmetric"]["mean"]
                ssim = image_error(lod)["mean"]
                quality.append((name, target, label, len(lod.faces), metro, ssim, dt))
                print(f"  {target:>5} {label:<13} {len(lod.faces):>6} faces  metro mean "
                      f"{metro:.3e}  1-SSIM {ssim:.4f}  ({dt:.1f} s)", flush=True)

    print()
    print(f"{'mesh':<11}{'faces':>8}{'views':>6}{'wall s':>8}{'CPU s':>7}{'lee s':>7}"
          f"{'render s':>9}{'VA/lee':>7}{'VA/render':>10}  CPU per stage")
    for name, f, nv, wall, cpu, t_lee, t_r, tim, _npts, _nextra in speed:
        stages = " ".join(f"{k}={v:.1f}" for k, v in tim.items() if v >= 0.05)
        print(f"{name:<11}{f:>8,}{nv:>6}{wall:>8.1f}{cpu:>7.1f}{t_lee:>7.1f}{t_r:>9.1f}"
              f"{wall / t_lee:>7.1f}{wall / t_r:>10.1f}  {stages}")
    if quality:
        print()
        print(f"{'mesh':<11}{'target':>7}{'simplifier':<15}{'faces':>7}{'metro mean':>12}"
              f"{'vs qem':>8}{'1-SSIM':>9}{'vs qem':>8}")
        base = {(q[0], q[1]): q for q in quality if q[2] == "qem"}
        for name, target, label, faces, metro, ssim, _ in quality:
            b = base[(name, target)]
            print(f"{name:<11}{target:>7} {label:<14}{faces:>7}{metro:>12.3e}"
                  f"{metro / b[4]:>8.2f}{ssim:>9.4f}{ssim / max(b[5], 1e-12):>8.2f}")
        for label in ("preserve+VA", "preserve+VA n", "engine", "weighted+lee"):
            for target in TARGETS:
                rows = [q for q in quality if q[2] == label and q[1] == target]
                if rows:
                    rm = np.mean([q[4] / base[(q[0], q[1])][4] for q in rows])
                    rs = np.mean([q[5] / max(base[(q[0], q[1])][5], 1e-12) for q in rows])
                    print(f"mean ratio to qem, {label} at {target}: metro {rm:.2f}, "
                          f"1-SSIM {rs:.2f} ({len(rows)} meshes)")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
