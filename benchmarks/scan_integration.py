"""Saliency-guided scan integration (002 Sec. 5.3, Fig. 25) against two baselines.

For each real mesh, two overlapping orthographic range scans are rendered with the
project's renderer (:mod:`workers.render.raycast`; views 50° apart in azimuth,
~100K points each): every pixel's hit point is a scan point and neighbouring pixels
form triangles (none across depth jumps). Scan 2 is then moved by a small rigid
transform (a 0.3° rotation about a random axis and a translation of one pixel,
the sampling resolution, in a random direction) and both scans get isotropic Gaussian
noise of 0.2 pixel. Methods:

- ``saliency-guided``: each scan's spectral saliency and MRF segmentation, then
  :func:`workers.segmentation.scans.integrate` (the time is reported with and
  without the per-scan saliency and segmentation);
- ``plain average``: :func:`workers.segmentation.scans.plain_average` (every overlap
  point averaged with its closest point in the other scan);
- ``k-means``: a k-means clustering integration in the manner of Zhou & Liu 2008
  (the overlap points of both scans clustered, k = the number of overlap points of
  scan 1, initialised at them, 10 Lloyd iterations; each cluster's centroid is one
  integrated point; non-overlap points kept).

Errors: distance of every integrated point to the original mesh's surface (exact
point-to-triangle), in pixels, mean over the points in salient and non-salient
regions and over all; a point's region is that of its nearest original vertex under
the MRF segmentation of the original mesh (the same split for every method). And the
measure of 002 Fig. 25, the integration error of Zhou & Liu 2008: the mean squared
distance from each integrated point to its closest point of the input range scans
(both scans' points, as given to the methods), in pixels².

A second table runs the same two scans as the job a user submits: both written as PLY
and integrated by ``salience run s1.ply s2.ply --integrate -m spectral`` in a fresh
process (its wall time, its report's stages, and the error of its ``integrated.ply``).

Meshes (../shared/data, never copied): the Stanford bunny and igea. Writes
``benchmarks/results/scan_integration.md``.

Usage: ``PYTHONPATH=$PWD nice -n 10 .venv/bin/python benchmarks/scan_integration.py``
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from segmentation import load  # noqa: E402

from benchmarks.machine import machine_load  # noqa: E402
from workers.metrics.distance import SurfaceDistance  # noqa: E402
from workers.render.raycast import Renderer  # noqa: E402
from workers.saliency import spectral  # noqa: E402
from workers.segmentation import mrf  # noqa: E402
from workers.segmentation import scans as si  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "scan_integration.md"
SIZE = 440  # pixels a side: ~100K points for a mesh filling the frame


def range_scan(renderer: Renderer, azimuth: float, elevation: float):
    """Points and grid triangles of one orthographic range image."""
    cam = renderer.camera(azimuth, elevation, SIZE, SIZE)
    hits = renderer.cast(cam)
    pts = renderer.points(hits)
    ok = hits.mask
    index = np.full(ok.shape, -1, dtype=np.int64)
    index[ok] = np.arange(int(ok.sum()))
    a, b = index[:-1, :-1], index[:-1, 1:]
    c, d = index[1:, :-1], index[1:, 1:]
    tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                           np.stack([b, c, d], -1).reshape(-1, 3)])
    tris = tris[(tris >= 0).all(axis=1)]
    v = pts[ok]
    edge = np.max([np.linalg.norm(v[tris[:, i]] - v[tris[:, j]], axis=1)
                   for i, j in ((0, 1), (1, 2), (2, 0))], axis=0)
    tris = tris[edge < 3.0 * cam.pixel_size]  # no triangles across depth jumps
    used = np.unique(tris)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[tris], cam.pixel_size


def segmented(v, f) -> si.Scan:
    mesh = trimesh.Trimesh(v, f, process=False)
    r = spectral.compute_scales(mesh, spectral.Params())
    seg = mrf.segment(v, f, r.scales)
    return si.Scan(v, f, seg.salient, r.values)


def kmeans_integration(scans: list[si.Scan], params: si.Params) -> np.ndarray:
    """k-means clustering of the overlap (after Zhou & Liu 2008); see the module doc."""
    a, b = scans
    h = float(np.mean([si.mean_edge_length(s.vertices, s.faces) for s in scans]))
    da, _ = cKDTree(b.vertices).query(a.vertices, workers=-1)
    db, _ = cKDTree(a.vertices).query(b.vertices, workers=-1)
    oa, ob = da < params.overlap * h, db < params.overlap * h
    pts = np.concatenate([a.vertices[oa], b.vertices[ob]])
    centres = a.vertices[oa].copy()
    for _ in range(10):
        _, label = cKDTree(centres).query(pts, workers=-1)
        counts = np.bincount(label, minlength=len(centres))
        sums = np.stack([np.bincount(label, pts[:, k], len(centres)) for k in range(3)], 1)
        filled = counts > 0
        centres[filled] = sums[filled] / counts[filled, None]
    return np.concatenate([a.vertices[~oa], b.vertices[~ob], centres])


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def run(name: str, rng) -> list[str]:
    mesh = load(name)
    renderer = Renderer(mesh)
    (v1, f1, px), (v2, f2, _) = range_scan(renderer, 0.0, 10.0), range_scan(renderer, 50.0, 10.0)
    axis = rng.normal(size=3)
    move = Rotation.from_rotvec(np.radians(0.3) * axis / np.linalg.norm(axis))
    shift = rng.normal(size=3)
    centre = v2.mean(axis=0)
    v2 = move.apply(v2 - centre) + centre + px * shift / np.linalg.norm(shift)
    v1 = v1 + rng.normal(scale=0.2 * px, size=v1.shape)
    v2 = v2 + rng.normal(scale=0.2 * px, size=v2.shape)

    # The region split: the MRF segmentation of the original mesh.
    r = spectral.compute_scales(mesh, spectral.Params())
    truth_salient = mrf.segment(mesh.vertices, mesh.faces, r.scales).salient
    vertex_tree = cKDTree(mesh.vertices)
    distance = SurfaceDistance(mesh)

    (s1, s2), t_seg = timed(lambda: (segmented(v1, f1), segmented(v2, f2)))
    p = si.Params()
    ours, t_ours = timed(si.integrate, [s1, s2], p)
    plain, t_plain = timed(si.plain_average, [s1, s2], p)
    km, t_km = timed(kmeans_integration, [s1, s2], p)

    rows = []
    # Where ours integrated by ICP (the scans' own salient overlap), every method's
    # points within one pixel of those: the 5.3.2 scheme against the others there.
    icp_tree = cKDTree(ours.points[ours.salient])
    input_tree = cKDTree(np.concatenate([v1, v2]))
    for method, points, t, extra in (("saliency-guided", ours.points, t_ours, t_seg),
                                     ("plain average", plain.points, t_plain, None),
                                     ("k-means (Zhou & Liu 2008 style)", km, t_km, None)):
        d = distance(points) / px
        region = truth_salient[vertex_tree.query(points, workers=-1)[1]]
        near_icp = icp_tree.query(points, distance_upper_bound=px, workers=-1)[0] < px
        fig25 = float(np.mean((input_tree.query(points, workers=-1)[0] / px) ** 2))
        rows.append(
            f"| {name} | {len(v1):,} + {len(v2):,} | {method} | {len(points):,} | "
            f"{d[region].mean():.3f} | {d[~region].mean():.3f} | {d.mean():.3f} | "
            f"{d[near_icp].mean():.3f} | {fig25:.4f} | "
            f"{t:.2f} | {'' if extra is None else f'{t + extra:.2f}'} | "
            f"{t / t_plain:.1f} |")
        print(rows[-1], flush=True)
    return rows, job_row(name, (v1, f1), (v2, f2), px, distance)


def job_row(name: str, scan1, scan2, px: float, distance) -> str:
    """The integration job through the CLI on the two scans (see the module doc)."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k, (v, f) in enumerate((scan1, scan2), start=1):
            paths.append(Path(tmp) / f"scan{k}.ply")
            trimesh.Trimesh(v, f, process=False).export(paths[-1])
        out = Path(tmp) / "out"
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "service.cli", "run", *map(str, paths),
                        "--integrate", "-m", "spectral", "-o", str(out), "-q"],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t
        report = json.loads((out / "report.json").read_text())
        points = np.asarray(trimesh.load(out / "integrated.ply", process=False).vertices)
    stages = report["timings_s"]
    row = (f"| {name} | {len(points):,} | {distance(points).mean() / px:.3f} | "
           + " | ".join(f"{stages.get(k, 0.0):.2f}" for k in JOB_STAGES)
           + f" | {sum(stages.values()):.2f} | {wall:.2f} |")
    print(row, flush=True)
    return row


JOB_STAGES = ("load", "repair", "spectral", "segmentation", "integration", "export")


def main() -> None:
    rng = np.random.default_rng(0)
    parts = ["# Saliency-guided scan integration (002 Sec. 5.3, Fig. 25)", "",
             f"Generated by `benchmarks/scan_integration.py` ({machine_load()} at the "
             "start; times are wall-clock of one run). Two range scans 50° apart, "
             "scan 2 moved by 0.3° and one pixel, noise 0.2 pixel. Errors: mean distance "
             "of the integrated points to the original surface, in pixels (the sampling "
             "resolution); regions from the original mesh's MRF segmentation. \"Where ICP "
             "integrated\": the points within one pixel of those the saliency-guided method "
             "integrated by local ICP (the scans' own salient overlap, Sec. 5.3.2). "
             "\"Fig. 25 integration error\": the measure the paper's Fig. 25 reports "
             "(Zhou & Liu 2008): mean squared distance from the integrated points to "
             "their closest input scan points.", "",
             "| mesh | scan points | method | integrated points | error salient | "
             "error non-salient | error overall | error where ICP integrated | "
             "Fig. 25 integration error (px²) | "
             "integration (s) | with saliency + segmentation of both scans (s) | "
             "time ÷ plain average |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    jobs = []
    for name in ("bunny", "igea"):
        rows, job = run(name, rng)
        parts += rows
        jobs.append(job)
    parts += ["", "## The integration job (`salience run SCAN1 SCAN2 --integrate -m spectral`)",
              "", "Seconds per stage from its report.json (both scans summed), the stages' "
              "total and the CLI's wall time in a fresh process (imports included).", "",
              "| mesh | integrated points | error overall (px) | "
              + " | ".join(JOB_STAGES) + " | stages total | CLI wall |",
              "|---|---|---|" + "---|" * (len(JOB_STAGES) + 2), *jobs]
    OUT.write_text("\n".join(parts) + "\n")
    print("\n".join(parts))


if __name__ == "__main__":
    main()
