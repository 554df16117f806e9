"""Do saliency-guided LODs keep what people look at? (human-salient LOD error)

On the 17 eye-tracking meshes of ../shared/data/fandos-eyetracking (loaded and mapped
as in ``benchmarks/fidelity.py``), at 5 % and 1 % of the faces:

- human-salient error: the mean distance from the most-fixated original vertices
  (``binTerm`` > 0.5, ~5 % of the vertices; 1 % for MaxPlanck, meca, sofa) to the LOD
  surface (:class:`workers.metrics.distance.SurfaceDistance`), divided by the
  original's bounding-box diagonal;
- global error: the symmetric Hausdorff mean of :func:`workers.metrics.error_report`.

Rows: ``qem`` (fast-simplification), the edge-collapse engine without saliency
(``blended`` with α = 0), and ``saliency_weighted`` (weighting ``linear`` and
``lee2005``), ``blended`` and ``preserve`` (their defaults otherwise), each driven by
``learned`` — scored LEAVE-ONE-MESH-OUT: the map of each mesh comes from a model
trained without it (``benchmarks/fidelity.py --cache`` stores them; otherwise they are
computed here) —, by ``lee2005`` and by ``visual_attention`` (its paper defaults; as in a
job, ``preserve`` driven by it locks the method's own salient points, 000 Sec. 3.7–3.9).
Every number is the mean over the meshes of the per-mesh ratio to ``qem`` (so every mesh
counts alike), next to the mean raw values.

Target: the default simplifier driven by the default map keeps the human-salient error
≥ 25 % below ``qem`` and ≥ 15 % below the engine without saliency at 5 %, with global
error ≤ 1.1× ``qem``.

Usage: ``.venv/bin/python benchmarks/human_lod.py [--cache DIR] [--meshes ...] [--write]``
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

from benchmarks.fidelity import DATA, learned_leave_one_out  # noqa: E402
from workers.metrics import error_report  # noqa: E402
from workers.metrics.distance import SurfaceDistance  # noqa: E402
from workers.progress import null_progress  # noqa: E402
from workers.saliency import get as get_method  # noqa: E402
from workers.saliency.learned_training import (  # noqa: E402
    fixations_on_vertices,
    load_fixations,
    load_mesh,
)
from workers.simplify import get  # noqa: E402

#: (label, simplifier, params, map) — map None: saliency unused.
ROWS = [
    ("qem", "qem", {}, None),
    ("engine, no saliency (blended α=0)", "blended", {"alpha": 0.0}, None),
]
MAPS = ("learned", "lee2005", "visual_attention")
#: The product default: saliency_weighted (weighting linear) driven by learned.
DEFAULT_ROW = "saliency_weighted linear · learned"
for _map in MAPS:
    ROWS += [
        (f"saliency_weighted linear · {_map}", "saliency_weighted", {"weighting": "linear"}, _map),
        (f"saliency_weighted lee2005 · {_map}", "saliency_weighted", {"weighting": "lee2005"},
         _map),
        (f"blended · {_map}", "blended", {}, _map),
        (f"preserve · {_map}", "preserve", {}, _map),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", help="fidelity.py --cache folder (learned LOO maps; the "
                    "lee2005 and visual_attention maps are kept there too)")
    ap.add_argument("--meshes", nargs="*")
    ap.add_argument("--write", action="store_true", help="write benchmarks/results/human_lod.md")
    a = ap.parse_args()
    names = sorted(p.name.removesuffix(".obj.gz") for p in (DATA / "meshes").glob("*.obj.gz"))
    names = [n for n in names if not a.meshes or n in a.meshes]
    held = [""]
    loo = None
    lee, va = get_method("lee2005"), get_method("visual_attention")
    res: dict[tuple[str, float], list[tuple[float, float]]] = {}
    done: list[str] = []
    for name in names:
        t0 = time.perf_counter()
        mesh = load_mesh(DATA / "meshes" / f"{name}.obj.gz")
        verts, _, positive = fixations_on_vertices(
            mesh.vertices, load_fixations(DATA / "fixations" / f"{name}.txt.gz"))
        hot = mesh.vertices[verts[positive]]
        cached = Path(a.cache) / "learned-loo" / f"{name}.npy" if a.cache else None
        if cached is not None and cached.is_file():
            learned = np.load(cached)
        else:
            if loo is None:
                loo, _ = learned_leave_one_out(held, names, a.cache)
            held[0] = name
            learned = loo(mesh)
        lee_map, _ = paper_map(lee, mesh, name, a.cache)
        va_map, va_points = paper_map(va, mesh, name, a.cache)
        maps = {"learned": learned, "lee2005": lee_map, "visual_attention": va_map}
        points = {"visual_attention": va_points}
        diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
        for ratio in (0.05, 0.01):
            target = int(len(mesh.faces) * ratio)
            for label, simp, params, m in ROWS:
                s = get(simp)
                sal = maps[m] if m else np.zeros(len(mesh.vertices))
                if s.takes_points and m in points:  # as build_lods passes them
                    params = {**params, "points": points[m]}
                lod = s.simplify(mesh, sal, target, s.params(**params), null_progress)
                out = trimesh.Trimesh(lod.vertices, lod.faces, process=False)
                human = float(SurfaceDistance(out)(hot).mean()) / diag
                glob = error_report(mesh, None, out, exact=True)["hausdorff"]["mean"]
                res.setdefault((label, ratio), []).append((human, glob))
        print(f"{name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        done.append(name)
        write_table(res, done, a.write)


def paper_map(method, mesh, name: str, cache: str | None):
    """``method``'s map of ``mesh`` with its paper defaults, and its salient point ids
    (None if it selects none); kept under ``CACHE/human-lod/`` when a cache is given
    (delete the folder when the method changes)."""
    path = Path(cache) / "human-lod" / f"{method.name}-{name}.npz" if cache else None
    if path is not None and path.is_file():
        got = np.load(path)
        return got["values"], ([int(v) for v in got["points"]] if "points" in got else None)
    r = method.compute(mesh, method.params(), null_progress)
    points = None if r.salient_points is None else [int(v) for v in r.salient_points.vertices]
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, values=r.values, **({} if points is None else {"points": points}))
    return r.values, points


def write_table(res, done: list[str], write: bool) -> None:
    """Print (and with ``write``, save) the table of the meshes done so far."""
    lines = []
    for ratio in (0.05, 0.01):
        lines += [f"\n### {ratio:.0%} of the faces\n",
                  "| simplifier · map | human-salient / qem | global / qem | "
                  "human-salient / engine α=0 | mean human-salient | mean global |",
                  "|---|---|---|---|---|---|"]
        q = np.array(res[("qem", ratio)])
        e = np.array(res[(ROWS[1][0], ratio)])
        for label, *_ in ROWS:
            r = np.array(res[(label, ratio)])
            lines.append(f"| {label} | {np.mean(r[:, 0] / q[:, 0]):.3f} | "
                         f"{np.mean(r[:, 1] / q[:, 1]):.3f} | {np.mean(r[:, 0] / e[:, 0]):.3f} | "
                         f"{r[:, 0].mean():.2e} | {r[:, 1].mean():.2e} |")
    lines += ["", "### Target (the default simplifier driven by the default map, 5 %)", ""]
    default = np.array(res[(DEFAULT_ROW, 0.05)])
    q, e = np.array(res[("qem", 0.05)]), np.array(res[(ROWS[1][0], 0.05)])
    for what, value, limit in (
            ("human-salient / qem", np.mean(default[:, 0] / q[:, 0]), 0.75),
            ("human-salient / engine α=0", np.mean(default[:, 0] / e[:, 0]), 0.85),
            ("global / qem", np.mean(default[:, 1] / q[:, 1]), 1.10)):
        lines.append(f"- `{DEFAULT_ROW}`: {what} {value:.3f} (≤ {limit:.2f}: "
                     f"{'met' if value <= limit else 'NOT met'})")
    text = "\n".join(lines) + "\n"
    print(text, flush=True)
    if write:
        (ROOT / "benchmarks" / "results").mkdir(parents=True, exist_ok=True)
        (ROOT / "benchmarks" / "results" / "human_lod.md").write_text(
            "# Human-salient LOD error\n\nGenerated by `benchmarks/human_lod.py` on "
            f"{len(done)} eye-tracking meshes ({', '.join(done)}); errors do not depend "
            "on the machine.\n" + text)


if __name__ == "__main__":
    main()
