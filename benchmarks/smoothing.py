"""Saliency-guided vs plain least-squares Laplacian smoothing (003 Sec. 6.2, Eq. 11–12).

Quality. Three real meshes from ../shared/data (never copied into the repository):
the Stanford bunny, the Cyberware horse (common-3d-test-models) and the armadillo
(libigl-tutorial-data), welded by ``prepare_surface``. Each gets Gaussian noise along
its vertex normals at two levels, σ = 0.2 and 0.5 × the mean edge length (seed 0),
and is also smoothed without noise (σ = 0: the error is then what smoothing does to
the clean shape).
The map is the product default, ``learned``, computed on the *noisy* mesh (what a user
has); the evaluation's salient region is the top 20 % of ``learned`` on the *clean*
mesh. Both solves use floor 0.05 and s = 10 (the default) or s = 1 (Eq. 12 exactly as
printed, see workers/processing/smoothing.py); plain is W_p = s·mean(max(S, floor))·I
(the guided solve's mean weight). Errors to the clean mesh, over all vertices and over the
salient region: vertex distance (÷ the bounding-box diagonal, ×10³) and the mean angle
between corresponding face normals (degrees).

Speed. igea (common-3d-test-models) simplified to ~100K vertices (the mesh
``benchmarks/learned.py`` builds) with a random map: the guided solve as shipped
(Jacobi-preconditioned CG, Laplacian assembly included) against the peer, the same
normal equations factorised by SuperLU (``direct_solve``, assembly excluded), median
of ``--repeats`` runs in this process. Target: ≤ 3 s at 100K vertices.

Usage: ``.venv/bin/python benchmarks/smoothing.py [--repeats 3] [--write]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.fidelity import _shared_data  # noqa: E402
from benchmarks.machine import machine_load  # noqa: E402

DATA = _shared_data()
MESHES = {
    "bunny": DATA / "common-3d-test-models" / "data" / "stanford-bunny.obj",
    "horse": DATA / "common-3d-test-models" / "data" / "horse.ply",
    "armadillo": DATA / "libigl-tutorial-data" / "armadillo.obj",
}
S_VALUES = (10.0, 1.0)
NOISE = (0.0, 0.2, 0.5)  # σ in mean edge lengths; 0: what smoothing does to a clean mesh
RESULTS = ROOT / "benchmarks" / "results" / "smoothing.md"


def load(path: Path) -> trimesh.Trimesh:
    from workers.mesh.repair import prepare_surface

    return prepare_surface(trimesh.load(path, process=False, force="mesh")).mesh


def learned_map(mesh: trimesh.Trimesh) -> np.ndarray:
    from workers.saliency.learned import Params, compute

    return np.clip(np.asarray(compute(mesh, Params()).values, dtype=np.float64), 0, 1)


def errors(clean: trimesh.Trimesh, vertices: np.ndarray, region: np.ndarray) -> dict:
    from workers.geometry.measures import bounding_box_diagonal

    diag = bounding_box_diagonal(clean.vertices)
    dist = np.linalg.norm(vertices - clean.vertices, axis=1) / diag * 1e3
    other = trimesh.Trimesh(vertices, clean.faces, process=False)
    cos = np.einsum("ij,ij->i", clean.face_normals, other.face_normals)
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    face_region = region[clean.faces].any(axis=1)
    return {"dist_all": dist.mean(), "dist_salient": dist[region].mean(),
            "angle_all": angle.mean(), "angle_salient": angle[face_region].mean()}


def quality_rows() -> list[dict]:
    from workers.geometry.measures import mean_edge_length
    from workers.processing.smoothing import plain_smooth, saliency_smooth, salient_region

    rows = []
    for name, path in MESHES.items():
        clean = load(path)
        region = salient_region(learned_map(clean))
        unit = clean.vertex_normals
        edge = mean_edge_length(clean.vertices, clean.faces)
        for level in NOISE:
            rng = np.random.default_rng(0)
            noisy_v = clean.vertices + unit * rng.normal(0, level * edge, len(unit))[:, None]
            noisy = trimesh.Trimesh(noisy_v, clean.faces, process=False)
            sal = learned_map(noisy)
            for s in S_VALUES:
                guided = saliency_smooth(noisy_v, clean.faces, sal, s=s)
                plain = plain_smooth(noisy_v, clean.faces, sal, s=s)
                rows.append({"mesh": name, "vertices": len(clean.vertices), "noise": level,
                             "s": s, "noisy": errors(clean, noisy_v, region),
                             "guided": errors(clean, guided, region),
                             "plain": errors(clean, plain, region)})
                print(rows[-1], flush=True)
    return rows


def speed_row(repeats: int) -> dict:
    import scipy.sparse as sp

    from benchmarks.learned import mesh_file
    from workers.geometry.connectivity import vertex_adjacency
    from workers.geometry.graph import uniform_laplacian
    from workers.processing.smoothing import direct_solve, positional_weights, saliency_smooth

    z = np.load(mesh_file("100k"))
    v, f = z["v"], z["f"]
    sal = np.random.default_rng(0).random(len(v))
    ours, peer, cpu = [], [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = saliency_smooth(v, f, sal)
        ours.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        w2 = positional_weights(sal) ** 2
        lap = uniform_laplacian(vertex_adjacency(f, len(v)))
        system = lap.T @ lap + sp.diags(w2)
        t = time.perf_counter()
        ref = direct_solve(system, w2[:, None] * v)
        peer.append(time.perf_counter() - t)
    return {"vertices": len(v), "ours": statistics.median(ours), "ours_runs": ours,
            "ours_cpu": statistics.median(cpu), "peer": statistics.median(peer),
            "peer_runs": peer, "max_diff": float(np.abs(out - ref).max())}


def render(rows: list[dict], speed: dict, command: str) -> str:
    lines = [
        "# Saliency-guided vs plain Laplacian smoothing",
        "",
        f"Generated by `{command}` ({time.strftime('%Y-%m-%d')}); see the docstring of",
        "`benchmarks/smoothing.py` for inputs and measures. Map: `learned` on the noisy",
        "mesh; salient region: top 20 % of `learned` on the clean mesh; floor 0.05; s = 10",
        "(the default) and s = 1 (Eq. 12 exactly as printed).",
        "Distance: mean vertex distance to the clean mesh ÷ bbox diagonal × 10³; angle: mean",
        "face-normal angle to the clean mesh in degrees.",
        "",
        "| mesh | vertices | noise σ/ē | s | input dist all / salient | plain dist all / salient "
        "| guided dist all / salient | input angle all / salient | plain angle all / salient "
        "| guided angle all / salient |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [r["mesh"], f"{r['vertices']:,}", f"{r['noise']}", f"{r['s']:g}"]
        for key in ("dist", "angle"):
            for kind in ("noisy", "plain", "guided"):
                e = r[kind]
                cells.append(f"{e[key + '_all']:.3f} / {e[key + '_salient']:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Reading (computed from the rows above):", ""]
    for s_value in S_VALUES:
        mine = [r for r in rows if r["s"] == s_value]
        clean = [r for r in mine if r["noise"] == 0]
        noisy = [r for r in mine if r["noise"] > 0]
        kept = [r["plain"]["dist_salient"] / r["guided"]["dist_salient"] for r in clean]
        salient = sum(r["guided"]["dist_salient"] < r["plain"]["dist_salient"] for r in noisy)
        overall = sum(r["guided"]["dist_all"] < r["plain"]["dist_all"] for r in noisy)
        angle = sum(r["guided"]["angle_all"] < r["plain"]["angle_all"] for r in noisy)
        lines.append(
            f"- s = {s_value:g}: on the clean meshes guided smoothing moves the salient "
            f"region {min(kept):.1f}–{max(kept):.1f}× less than plain smoothing. With noise "
            f"guided is closer to the clean mesh than plain overall in {overall} of "
            f"{len(noisy)} cases (normal angle: {angle} of {len(noisy)}) and in the salient "
            f"region in {salient} of {len(noisy)}"
            + (": it holds salient vertices near the input, noise included, so there it "
               "stays noisier than plain." if 2 * salient < len(noisy) else
               ": there plain smoothing's flattening of the shape costs more than the "
               "noise that guided smoothing keeps."))
    lines += [
        "",
        "## Speed at 100K vertices",
        "",
        "CPU s is this process's CPU time over all its threads; wall times include what",
        f"else ran on the machine ({machine_load()} as this table was written).",
        "",
        "| mesh | vertices | guided solve (CG, assembly incl.) median s | runs s | CPU s "
        "| peer: SuperLU factorisation of the same system median s | runs s "
        "| ratio peer ÷ ours | max abs diff |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| igea 100k | {speed['vertices']:,} | {speed['ours']:.2f} | "
        f"{', '.join(f'{t:.2f}' for t in speed['ours_runs'])} | {speed['ours_cpu']:.2f} | "
        f"{speed['peer']:.2f} | {', '.join(f'{t:.2f}' for t in speed['peer_runs'])} | "
        f"{speed['peer'] / speed['ours']:.1f}× | {speed['max_diff']:.1e} |",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--write", action="store_true", help=f"write {RESULTS.relative_to(ROOT)}")
    args = ap.parse_args()
    rows = quality_rows()
    speed = speed_row(args.repeats)
    print(speed, flush=True)
    text = render(rows, speed, "benchmarks/smoothing.py " + " ".join(sys.argv[1:]))
    print(text)
    if args.write:
        RESULTS.write_text(text)


if __name__ == "__main__":
    main()
