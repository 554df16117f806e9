"""Salient-region segmentation (002 Sec. 5.2): MRF against thresholding under noise,
its speed at ~100K vertices, and the graph-cut library.

1. Coherence (002 Fig. 23 d–f). For each real mesh and each Gaussian noise level
   (σ = 0.25 and 0.5 mean edge lengths, isotropic, fixed seed), three segmentations
   of the noisy mesh, each compared with the same segmentation of the clean mesh:

   - ``mrf/spectral``: the MRF of :mod:`workers.segmentation.mrf` on spectral's five
     scale maps (the paper's method);
   - ``thr/lee2005``: Lee's rule, lee2005 saliency above its 30th percentile (the
     paper's comparison, Fig. 23 f);
   - ``thr/spectral``: the same rule on spectral's own map;
   - ``thr@mrf-area/spectral``: spectral's map thresholded at the salient area of the
     clean mesh's MRF mask (the MRF's effect alone, at the same mask size: IoU of a
     mask covering 70 % of the surface is high by chance).

   Reported: connected salient regions (over mesh edges) and the area-weighted IoU of
   the noisy mask with the clean mask.
2. Speed at ~100K vertices (igea, 134K vertices): the saliency map (``compute``),
   the same with the per-scale maps (``compute_scales``) and the MRF segmentation
   (neighbourhood search, α-expansion) for spectral and lee2005; the target is
   ≤ 2 s for the segmentation beyond the saliency map.
3. Library: the same energy (horse, spectral scales) minimised by the module's
   α-expansion on PyMaxflow and by gco-wrapper's ``cut_general_graph`` (Boykov,
   Veksler & Zabih's GCO, integer energies), time and energy.
4. The paper's literal rule (five scale labels, the label with the largest area is
   non-salient) on the bumpy sphere of the tests: where the bump ends up.

Meshes (../shared/data, never copied): the teapot, SHREC 2007 hand 181 (no foot model
is in the data; the hand is the nearest limb-like shape), the horse and the Stanford
bunny; igea for the timings. Writes ``benchmarks/results/segmentation.md``.

Usage: ``PYTHONPATH=$PWD nice -n 10 .venv/bin/python benchmarks/segmentation.py``
"""

from __future__ import annotations

import gzip
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import machine_load  # noqa: E402
from workers.geometry.measures import (  # noqa: E402
    bounding_box_diagonal,
    mean_edge_length,
    vertex_areas,
)
from workers.mesh.repair import prepare_surface  # noqa: E402
from workers.saliency import lee2005, spectral  # noqa: E402
from workers.segmentation import mrf  # noqa: E402
from workers.segmentation.regions import iou, region_count, threshold_mask  # noqa: E402

DATA = next(p for p in (ROOT.parent / "shared" / "data", Path("/work/shared/data"))
            if p.exists())
MODELS = DATA / "common-3d-test-models" / "data"
NOISE = (0.25, 0.5)  # σ in mean edge lengths
OUT = ROOT / "benchmarks" / "results" / "segmentation.md"


def load(name: str) -> trimesh.Trimesh:
    """The welded surface the pipeline would hand the methods."""
    if name == "hand-181":
        raw = trimesh.load(gzip.open(DATA / "shrec07-watertight" / "off" / "181.off.gz"),
                           file_type="off", process=False)
    else:
        file = {"teapot": "teapot.obj", "horse": "horse.ply", "bunny": "stanford-bunny.obj",
                "igea": "igea_triangulated_from_tristrips.ply"}[name]
        raw = trimesh.load(MODELS / file, process=False, force="mesh")
    return prepare_surface(raw).mesh


def noisy(mesh: trimesh.Trimesh, level: float, seed: int = 0) -> trimesh.Trimesh:
    h = mean_edge_length(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(seed)
    v = mesh.vertices + rng.normal(scale=level * h, size=mesh.vertices.shape)
    return trimesh.Trimesh(v, mesh.faces, process=False)


def masks(mesh: trimesh.Trimesh, share: float | None = None) -> dict[str, np.ndarray]:
    """The segmentations of one mesh; ``share`` is the salient area of the clean mesh's
    MRF mask, at which ``thr@mrf-area/spectral`` thresholds spectral's map."""
    r = spectral.compute_scales(mesh, spectral.Params())
    seg = mrf.segment(mesh.vertices, mesh.faces, r.scales)
    lee = lee2005.compute(mesh, lee2005.Params()).values
    areas = vertex_areas(mesh.vertices, mesh.faces)
    if share is None:
        share = float(areas[seg.salient].sum() / areas.sum())
    order = np.argsort(-r.values, kind="stable")
    top = np.zeros(len(order), dtype=bool)
    top[order[: int(np.searchsorted(np.cumsum(areas[order]), share * areas.sum()))]] = True
    return {"mrf/spectral": seg.salient, "thr/lee2005": threshold_mask(lee),
            "thr/spectral": threshold_mask(r.values), "thr@mrf-area/spectral": top}


def coherence(names) -> list[str]:
    rows = ["| mesh | vertices | noise σ (edges) | segmentation | regions (clean) | "
            "regions (noisy) | IoU noisy vs clean | salient area (noisy) |",
            "|---|---|---|---|---|---|---|---|"]
    for name in names:
        mesh = load(name)
        clean = masks(mesh)
        areas = vertex_areas(mesh.vertices, mesh.faces)
        share = float(areas[clean["mrf/spectral"]].sum() / areas.sum())
        for level in NOISE:
            other = masks(noisy(mesh, level), share)
            for key in clean:
                a, b = clean[key], other[key]
                rows.append(
                    f"| {name} | {len(mesh.vertices):,} | {level} | {key} | "
                    f"{region_count(a, mesh.faces)} | {region_count(b, mesh.faces)} | "
                    f"{iou(a, b, areas):.3f} | {areas[b].sum() / areas.sum():.3f} |")
            print(rows[-4:], flush=True)
    return rows


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def speed() -> list[str]:
    mesh = load("igea")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    rows = ["| method | vertices | saliency map `compute` (s) | `compute_scales` (s) | "
            "neighbour pairs | pair search (s) | α-expansion (s) | segmentation total (s) | "
            "segmentation ÷ map | salient regions |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for module in (spectral, lee2005):
        p = module.Params()
        _, t_map = timed(module.compute, mesh, p)
        r, t_scales = timed(module.compute_scales, mesh, p)
        radius = mrf.NEIGHBOURHOOD * bounding_box_diagonal(v)
        pairs, t_pairs = timed(mrf.neighbour_pairs, v, f, radius)
        seg, t_seg = timed(mrf.segment, v, f, r.scales)
        rows.append(
            f"| {module.METHOD.name} | {len(v):,} | {t_map:.2f} | {t_scales:.2f} | "
            f"{len(pairs):,} | {t_pairs:.2f} | {t_seg - t_pairs:.2f} | {t_seg:.2f} | "
            f"{t_seg / t_map:.2f} | {region_count(seg.salient, f)} |")
        print(rows[-1], flush=True)
    return rows


def library() -> list[str]:
    try:
        import gco  # the optional "bench" extra: gco-wrapper
    except ImportError:
        return ["gco-wrapper is not installed (`pip install .[bench]`); skipped."]

    mesh = load("horse")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    r = spectral.compute_scales(mesh, spectral.Params())
    p = mrf.Params()
    unary = mrf.observation_costs(r.scales, p.level)
    pairs = mrf.neighbour_pairs(v, f, mrf.NEIGHBOURHOOD * bounding_box_diagonal(v))
    w = np.full(len(pairs), 2.0 * p.beta / (2.0 * len(pairs) / len(v)))
    start = np.argmin(unary, axis=1)
    rows_ = np.arange(len(v))

    def energy(lab):
        return float(unary[rows_, lab].sum() + w[lab[pairs[:, 0]] != lab[pairs[:, 1]]].sum())

    (lab_pm, e_pm, cycles), t_pm = timed(mrf.alpha_expansion, unary, pairs, w, start,
                                         p.max_cycles)
    # gco's energies are 32-bit integers: scale so that the total stays below 2^31.
    q = 1e9 / (unary.max() * len(v) + w.sum())
    k = len(unary[0])
    t = time.perf_counter()
    lab_gco = gco.cut_general_graph(
        pairs.astype(np.int32), np.round(w * q).astype(np.int32),
        np.round(unary * q).astype(np.int32), (1 - np.eye(k)).astype(np.int32),
        n_iter=p.max_cycles, algorithm="expansion", init_labels=start.astype(np.int32),
        down_weight_factor=1)
    t_gco = time.perf_counter() - t
    return ["| solver | vertices | pairs | time (s) | energy | labels differing |",
            "|---|---|---|---|---|---|",
            f"| PyMaxflow α-expansion (module) | {len(v):,} | {len(pairs):,} | {t_pm:.2f} | "
            f"{e_pm:.2f} | – |",
            f"| gco-wrapper cut_general_graph | {len(v):,} | {len(pairs):,} | {t_gco:.2f} | "
            f"{energy(np.asarray(lab_gco)):.2f} | {int((lab_gco != lab_pm).sum())} |",
            "", f"Ratio gco ÷ PyMaxflow time: {t_gco / t_pm:.2f}."]


def literal_rule() -> list[str]:
    sys.path.insert(0, str(ROOT / "tests"))
    from meshes import bump_vertices, bumpy_sphere

    rows = ["| method | noise σ | bump vertices salient (literal rule) | elsewhere "
            "(literal) | bump salient (module) | elsewhere (module) |", "|---|---|---|---|---|---|"]
    for noise in (0.0, 0.006):
        m = bumpy_sphere(4)
        rng = np.random.default_rng(0)
        m = trimesh.Trimesh(m.vertices + rng.normal(scale=noise, size=m.vertices.shape),
                            m.faces, process=False)
        bump = bump_vertices(m)
        for module in (spectral, lee2005):
            r = module.compute_scales(m, module.Params())
            unary = (r.scales.max(axis=0)[None] - r.scales).T / r.scales.max(axis=0).mean()
            radius = mrf.NEIGHBOURHOOD * bounding_box_diagonal(m.vertices)
            pairs = mrf.neighbour_pairs(m.vertices, m.faces, radius)
            w = np.full(len(pairs), 2.0 * 3.0 / (2.0 * len(pairs) / len(m.vertices)))
            lab, _, _ = mrf.alpha_expansion(unary, pairs, w, np.argmin(unary, axis=1), 5)
            areas = vertex_areas(m.vertices, m.faces)
            literal = lab != np.argmax(np.bincount(lab, areas))
            seg = mrf.segment(m.vertices, m.faces, r.scales)
            rows.append(f"| {module.METHOD.name} | {noise} | {literal[bump].mean():.2f} | "
                        f"{literal[~bump].mean():.2f} | {seg.salient[bump].mean():.2f} | "
                        f"{seg.salient[~bump].mean():.2f} |")
    return rows


def main() -> None:
    names = ("teapot", "hand-181", "horse", "bunny")
    parts = ["# Salient-region segmentation (002 Sec. 5.2)", "",
             f"Generated by `benchmarks/segmentation.py` ({machine_load()} at the start; "
             "times are wall-clock of one run). MRF defaults: β = 3, τ = 1.5.", "",
             "## Coherence under noise (002 Fig. 23)", "",
             "IoU is area-weighted, of each segmentation of the noisy mesh with the same "
             "segmentation of the clean mesh; regions are connected components of the "
             "salient mask over mesh edges.", ""]
    parts += coherence(names)
    parts += ["", "## Speed at ~100K vertices (igea)", ""]
    parts += speed()
    parts += ["", "## Graph-cut library (same energy, horse, spectral scales)", ""]
    parts += library()
    parts += ["", "## The paper's literal rule (bumpy sphere of the tests, 2,562 vertices)",
              "", "Five scale labels only, Eq. 21–22 with the same β and units, the label "
              "with the largest area non-salient; against the module's rule (label 0 for "
              "non-salient, τ).", ""]
    parts += literal_rule()
    OUT.write_text("\n".join(parts) + "\n")
    print("\n".join(parts))


if __name__ == "__main__":
    main()
