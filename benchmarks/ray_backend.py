"""The renderer's Embree binding (workers/render/embree.py) against embreex's wrapper.

Both call the same Embree 4 library (the one the embreex wheel ships) with the same
scene flag and the same single-ray query; they differ in how the mesh reaches
Embree (copied element by element, or read in place) and in the ray loop around
``rtcIntersect1``. Measured in one process, on
the default job's meshes (benchmarks/job.py: igea, its fast-simplification
decimation to 100K faces and its trimesh subdivision to 1.07M), in the renderer's
normalised float32 coordinates:

- *scene*: from the arrays to a committed scene (BVH built). The wrapper copies
  the mesh element by element, then builds on its first ray: timed to the end of
  one ray.
- *view*: one 600×450 view's pixel rays (every pixel, no culling), on one
  thread, and split into 65,536-ray chunks on two threads (as
  ``Renderer.cast`` does).
- *same*: every ray's face, u, v and distance equal between the two.

Wall seconds, best of ``--repeats``, with the CPU seconds (all threads) of that
run; ratio = wrapper / direct.

Usage: ``.venv/bin/python benchmarks/ray_backend.py [--sizes 100k,270k,1m] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from base_tree import best_of as timed  # noqa: E402
from machine import machine_load  # noqa: E402

RESULT = ROOT / "benchmarks" / "results" / "ray_backend.md"
W, H = 600, 450
CHUNK = 65536


def on_two_threads(scene, origins, direction):
    parts = [slice(i, min(i + CHUNK, len(origins))) for i in range(0, len(origins), CHUNK)]
    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda p: scene.intersect(origins[p], direction), parts))


def bench(size: str, repeats: int) -> dict:
    import job

    from workers.render import Renderer
    from workers.render.embree import Scene, _WrapperScene

    mesh = trimesh.load(job.mesh_path(size), process=False)
    r = Renderer(mesh, welded=True)
    v, f = r._normalised, r.faces
    probe = (np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32))

    def wrapper_scene():
        s = _WrapperScene(v, f)
        s.intersect(*probe)  # embreex commits (builds the BVH) on its first ray
        return s

    d_scene, d_scene_cpu, direct = timed(lambda: Scene(v, f), repeats)
    w_scene, w_scene_cpu, wrapper = timed(wrapper_scene, repeats)
    origins, directions = r.camera(30, 20, W, H).rays()
    direction = directions[:1]
    d_view, d_view_cpu, got = timed(lambda: direct.intersect(origins, direction), repeats)
    w_view, w_view_cpu, want = timed(lambda: wrapper.intersect(origins, direction), repeats)
    d_two, d_two_cpu, _ = timed(lambda: on_two_threads(direct, origins, direction), repeats)
    w_two, w_two_cpu, _ = timed(lambda: on_two_threads(wrapper, origins, direction), repeats)
    same = all(np.array_equal(a, b) for a, b in zip(got, want, strict=True))
    return {"size": size, "faces": len(f), "hit": float((got[0] >= 0).mean()),
            "scene": (d_scene, d_scene_cpu, w_scene, w_scene_cpu),
            "view": (d_view, d_view_cpu, w_view, w_view_cpu),
            "two": (d_two, d_two_cpu, w_two, w_two_cpu), "same": same}


def report(rows: list[dict], repeats: int) -> str:
    lines = ["# The renderer's Embree binding against embreex's wrapper "
             "(benchmarks/ray_backend.py)", "",
             f"{machine_load()}. Best of {repeats} runs; wall s (CPU s, all threads); "
             "ratio = wrapper / direct wall. The view is 600×450 = 270,000 rays, every "
             "pixel cast.", "",
             "| mesh | faces | step | direct | embreex wrapper | ratio |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        for key, label in (("scene", "scene (copy + BVH)"), ("view", "view, 1 thread"),
                           ("two", "view, 2 threads")):
            dw, dc, ww, wc = r[key]
            lines.append(f"| igea {r['size']} | {r['faces']:,} | {label} | {dw:.3f} ({dc:.3f}) "
                         f"| {ww:.3f} ({wc:.3f}) | {ww / dw:.2f}× |")
    lines += ["", "Hits identical (face, u, v, distance of every ray): "
              + ", ".join(f"{r['size']} {'yes' if r['same'] else 'NO'} "
                          f"({100 * r['hit']:.0f} % of rays hit)" for r in rows), ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100k,270k,1m")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = [bench(s, args.repeats) for s in args.sizes.split(",")]
    text = report(rows, args.repeats)
    print(text)
    RESULT.write_text(text)


if __name__ == "__main__":
    main()
