"""Speed of the ray-cast renderer (workers/render) against trimesh's ray path, and thumbnails.

For each input: the BVH build; one 600×450 view cast (face ids, barycentrics,
depth: ``Renderer.cast``) and rendered (plus shading to RGB: ``render``); all 62
views of the visual-attention layout (000, Section 3.5) cast and rendered, on one
BVH. Rays per second count every pixel's ray (hits and misses).

Peers, measured in the same run:

- ``trimesh``: what one would write with trimesh alone — ``mesh.ray
  .intersects_location(..., multiple_hits=False)`` (Embree through embreex as well)
  plus ``trimesh.triangles.points_to_barycentric`` for the barycentrics, on the
  same rays; its BVH is built once (not timed).
- ``rebuild``: our renderer rebuilt for every view (a naive per-view BVH); timed on
  4 views, the 62-view figure is 62 × the per-view mean (said so in the table).

Inputs (real meshes from ../shared/data, never copied into the repository):
fandisk (12,946 faces), nefertiti (99,938 faces), igea (269K faces) midpoint-
subdivided once with ``trimesh.remesh.subdivide`` (1,077,528 faces; no 1M-face mesh
exists in the data, so this one is built).

Targets on a 2-core machine: ≥ 5 M rays/s at 100K faces; a 62-view scan at
600×450 ≤ 5 s. Besides wall times the table gives the CPU seconds (process time
over both render threads) of the same runs, which leave out the time the process
waited for a core; with both cores free, the wall time is between half and all of
it.

Thumbnails of a few real meshes go to benchmarks/out/render/ (through the job
pipeline, lee2005 colouring).

Usage: ``.venv/bin/python benchmarks/render.py [--sizes 10K,100K,1M] [--no-thumbnails]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"
MODELS = DATA / "common-3d-test-models" / "data"
OUT = ROOT / "benchmarks" / "out" / "render"
CACHE = Path(tempfile.gettempdir()) / "salience-bench"

W, H = 600, 450


def load(size: str) -> tuple[str, trimesh.Trimesh]:
    if size == "10K":
        m = trimesh.load(MODELS / "fandisk.obj", process=False, force="mesh")
        return "fandisk", trimesh.Trimesh(m.vertices, m.faces, process=False)
    if size == "100K":
        m = trimesh.load(MODELS / "nefertiti.obj", process=False, force="mesh")
        return "nefertiti", trimesh.Trimesh(m.vertices, m.faces, process=False)
    if size == "1M":
        CACHE.mkdir(exist_ok=True)
        cached = CACHE / "igea-mid1.npz"
        if cached.exists():
            z = np.load(cached)
            return "igea ×4 (midpoint)", trimesh.Trimesh(z["v"], z["f"], process=False)
        m = trimesh.load(MODELS / "igea_triangulated_from_tristrips.ply", process=False)
        v, f = trimesh.remesh.subdivide(m.vertices, m.faces)
        np.savez(cached, v=v, f=f)
        return "igea ×4 (midpoint)", trimesh.Trimesh(v, f, process=False)
    raise ValueError(size)


def timed(fn, repeats=1):
    """Best wall time over ``repeats``, with the process CPU time (all threads) of
    that run (it does not count the time the process waited for a core)."""
    from base_tree import best_of

    best, CPU[0], out = best_of(fn, repeats)
    return best, out


CPU = [0.0]  # CPU seconds of the last timed() call


def trimesh_view(mesh, cam):
    """The peer: trimesh's ray API for one view's rays (world coordinates)."""
    origins, directions = cam.rays()
    c, r = np.asarray(cam.frame.centre), cam.frame.radius
    o = origins.astype(np.float64) * r + c
    d = directions.astype(np.float64)
    loc, ray, tri = mesh.ray.intersects_location(o, d, multiple_hits=False)
    face = np.full(len(o), -1, np.int64)
    face[ray] = tri
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], loc)
    depth = np.full(len(o), np.inf)
    depth[ray] = np.einsum("ij,ij->i", loc - o[ray], d[ray])
    return face, bary, depth


def bench(size: str, repeats: int) -> dict:
    from workers.render import Renderer, attention_views, render
    from workers.render.image import ConstantColour

    name, mesh = load(size)
    views = attention_views().viewpoints
    build, renderer = timed(lambda: Renderer(mesh))
    cam = renderer.camera(30, 20, W, H)
    renderer.cast(cam)  # warm: Embree commits lazily on the first query
    _ = renderer.vertex_normals
    t_cast, hits = timed(lambda: renderer.cast(cam), repeats)
    c_cast = CPU[0]
    grey = ConstantColour()
    t_render, _ = timed(lambda: render(renderer, 30, 20, W, H, grey), repeats)
    t_scan, _ = timed(lambda: [renderer.cast(renderer.camera(az, el, W, H)) for az, el in views])
    c_scan = CPU[0]
    t_scan_rgb, _ = timed(lambda: [render(renderer, az, el, W, H, grey) for az, el in views])
    c_scan_rgb = CPU[0]
    # Peer 1: trimesh's own ray path (its BVH built before timing).
    mesh.ray.intersects_first(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    t_tm, (face_tm, _, _) = timed(lambda: trimesh_view(mesh, cam))
    c_tm = CPU[0]
    agree = float((face_tm.reshape(H, W) == hits.face).mean())
    # Peer 2: rebuild the BVH for every view.
    def rebuild():
        for az, el in views[:4]:
            r = Renderer(mesh)
            r.cast(r.camera(az, el, W, H))
    t_rebuild4, _ = timed(rebuild)
    return {
        "size": size,
        "mesh": name,
        "faces": len(mesh.faces),
        "build": build,
        "cast": t_cast,
        "render": t_render,
        "mrays": hits.rays / t_cast / 1e6,
        "mpix": W * H / t_cast / 1e6,
        "cast_frac": hits.rays / (W * H),
        "hit": float(hits.mask.mean()),
        "scan": t_scan,
        "scan_rgb": t_scan_rgb,
        "trimesh": t_tm,
        "agree": agree,
        "rebuild62": t_rebuild4 / 4 * 62,
        "c_cast": c_cast,
        "c_scan": c_scan,
        "c_scan_rgb": c_scan_rgb,
        "c_tm": c_tm,
        "c_mrays": hits.rays / c_cast / 1e6,
    }


def thumbnails() -> list[Path]:
    """Thumbnails through the job pipeline (lee2005), plus spot with its texture file."""
    from workers.pipeline import run_pipeline
    from workers.spec import resolve_spec

    inputs = [
        ("duck", DATA / "trimesh-models" / "Duck.glb", "glb", "y"),
        ("airplane", DATA / "pymeshlab-sample-meshes" / "colored_airplane.ply", "ply", "z"),
        ("nefertiti", MODELS / "nefertiti.obj", "obj", "z"),
        ("bunny", MODELS / "stanford-bunny.obj", "obj", "y"),
    ]
    OUT.mkdir(parents=True, exist_ok=True)
    written = []
    for label, path, fmt, up in inputs:
        if not path.exists():
            print(f"  (skipping {label}: {path} missing)")
            continue
        spec = resolve_spec({"methods": ["lee2005"],
                             "thumbnail": {"width": 400, "height": 300, "up": up}})
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            result = run_pipeline(path, fmt, spec, Path(tmp) / "out")
            took = time.perf_counter() - t0
            for art in ("thumbnail.png", "thumbnail_saliency.png"):
                dst = OUT / f"{label}_{art}"
                shutil.copy(Path(tmp) / "out" / art, dst)
                written.append(dst)
            print(f"  {label:10s} {result.stats['input_faces']:>8,} faces  job {took:5.1f} s, "
                  f"thumbnail stage {result.timings['thumbnail']:.2f} s (up {up})")
    # A textured OBJ needs its image, which a one-file upload lacks: load spot with its
    # texture and call the renderer directly.
    spot = MODELS / "spot" / "spot_quadrangulated.obj"
    if spot.exists():
        from PIL import Image as PILImage

        from workers.mesh.repair import prepare_surface
        from workers.render import thumbnails as render_thumbnails
        from workers.saliency import methods

        mesh = trimesh.load(spot, process=False, force="mesh")  # no .mtl: attach the image
        mesh.visual = trimesh.visual.TextureVisuals(
            uv=mesh.visual.uv, image=PILImage.open(spot.parent / "spot_texture.png"))
        surface = prepare_surface(mesh)
        lee = methods()["lee2005"]
        sal = lee.compute(surface.mesh, lee.params(), lambda *a: None).values[surface.to_surface]
        t0 = time.perf_counter()
        view, files = render_thumbnails(mesh, sal, 400, 300)
        took = time.perf_counter() - t0
        for name, data in files.items():
            dst = OUT / f"spot_{name}"
            dst.write_bytes(data)
            written.append(dst)
        print(f"  spot       {len(mesh.faces):>8,} faces  thumbnails {took:.2f} s (texture)")
    return written


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="10K,100K,1M")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-thumbnails", action="store_true")
    args = ap.parse_args()
    print(f"load average: {os.getloadavg()}; cpus: {os.cpu_count()}; image {W}×{H}")
    rows = [bench(s, args.repeats) for s in args.sizes.split(",")]
    head = (f"{'mesh':22s} {'faces':>10s} {'BVH s':>6s} {'cast s':>7s} {'Mrays/s':>8s} "
            f"{'Mpix/s':>7s} {'cast %':>6s} {'hit %':>6s} {'render s':>8s} {'62 cast s':>9s} "
            f"{'62 rgb s':>9s} {'trimesh s':>9s} {'×':>5s} {'same id %':>9s} "
            f"{'rebuild62 s*':>12s} {'×':>5s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['mesh']:22s} {r['faces']:>10,} {r['build']:6.2f} {r['cast']:7.3f} "
              f"{r['mrays']:8.2f} {r['mpix']:7.2f} {100 * r['cast_frac']:6.1f} "
              f"{100 * r['hit']:6.1f} {r['render']:8.3f} {r['scan']:9.2f} "
              f"{r['scan_rgb']:9.2f} {r['trimesh']:9.3f} {r['trimesh'] / r['cast']:5.1f} "
              f"{100 * r['agree']:9.2f} {r['rebuild62']:12.1f} {r['rebuild62'] / r['scan']:5.1f}")
    print("CPU seconds (process time, both threads) of the same runs:")
    head2 = (f"{'mesh':22s} {'cast cpu s':>10s} {'Mrays/cpu-s':>11s} {'Mpix/cpu-s':>10s} "
             f"{'62 cast cpu s':>13s} {'62 rgb cpu s':>12s} {'trimesh cpu s':>13s} {'×':>5s}")
    print(head2)
    for r in rows:
        print(f"{r['mesh']:22s} {r['c_cast']:10.3f} {r['c_mrays']:11.2f} "
              f"{W * H / r['c_cast'] / 1e6:10.2f} {r['c_scan']:13.2f} {r['c_scan_rgb']:12.2f} "
              f"{r['c_tm']:13.3f} {r['c_tm'] / r['c_cast']:5.1f}")
    print("Mrays/s: rays cast (pixels that cannot see the mesh are not cast) per second; "
          "Mpix/s: pixels of the image per second; cast %: pixels cast; hit %: pixels on the mesh")
    print("cast: face ids + barycentrics + depth of one view; render: + shading to sRGB; "
          "62 cast / 62 rgb: all 62 views on one BVH;\ntrimesh: intersects_location + "
          "points_to_barycentric for one view (× = trimesh / cast); *rebuild62: 62 × the "
          "mean of 4 views each rebuilding the BVH (× = rebuild62 / 62 cast).")
    ok100 = [r for r in rows if r["size"] == "100K"]
    if ok100:
        r = ok100[0]
        print(f"targets at 100K: {r['mrays']:.2f} M rays/s cast, {r['mpix']:.2f} M pixels/s "
              f"(≥ 5: {'met' if r['mrays'] >= 5 else 'MISSED'} / "
              f"{'met' if r['mpix'] >= 5 else 'MISSED'}); 62-view scan {r['scan']:.2f} s cast, "
              f"{r['scan_rgb']:.2f} s with RGB (≤ 5: "
              f"{'met' if r['scan'] <= 5 else 'MISSED'} / "
              f"{'met' if r['scan_rgb'] <= 5 else 'MISSED'})")
    if not args.no_thumbnails:
        print("thumbnails (job pipeline, lee2005, 400×300):")
        for p in thumbnails():
            print(f"  wrote {p.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
