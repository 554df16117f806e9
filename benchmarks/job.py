"""The job the user waits for: ``salience run MESH --lod 0.1 -o out/`` (default method,
one LOD at 10 %, thumbnails on), stage by stage, before and after, on igea and its
subdivisions.

For each mesh and each code tree (``before``: the base commit checked out in a
temporary worktree; ``after``: this tree) it runs the CLI as a user would, in a fresh
process, and reads ``report.json``'s stage timings, the process's peak RSS
(``wait4``), the wall time and the time to the first progress-bar output. Beside it,
in this process: fast-simplification alone on the same welded surface and target (the
simplify stage's peer). Optionally the same job through a running service (``salience
serve --workers 1``, POST → succeeded by long poll; with ``--repeats N``, N jobs on one
running service after a warm-up job, and their median wall time).

Both trees run in this checkout's virtual environment; a package that only this
tree's ``pyproject.toml`` lists is hidden from the "before" tree (stub modules that
raise ImportError, first on its path), so "before" runs as its own dependencies had it.

Checks: the error report of a LOD (igea and its subdivision, 10 % and 1 %, a
fast-simplification LOD so both trees measure the same pair) before vs after, within
the after report's confidence; the thumbnail's view the same or scoring within 1 % of
the before view.

Meshes (written once to ``benchmarks/out/job_meshes/``): igea (269K faces,
``igea_triangulated_from_tristrips.ply``), a fast-simplification decimation to 100K,
and trimesh's 4-to-1 subdivision once (1.07M) and twice (4.3M).

Raw runs are kept in ``benchmarks/out/job_runs.json`` (keyed by tree, commit and mesh),
so a slow "before" can be measured once and the table rebuilt;
``benchmarks/results/job.md`` is regenerated from it.

Usage::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/job.py [--base dde41b7] [--repeats 3] \
        [--trees before,after] [--sizes 100k,270k,1m,4m] [--service 100k,270k,1m] \
        [--checks] [--report-only]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import machine_load  # noqa: E402

OUT = ROOT / "benchmarks" / "out"
MESHES = OUT / "job_meshes"
RUNS = OUT / "job_runs.json"
RESULT = ROOT / "benchmarks" / "results" / "job.md"
# The worktree's shared/ (or the main checkout's ../shared), as the data README says.
_IGEA = "common-3d-test-models/data/igea_triangulated_from_tristrips.ply"
IGEA = next((p / _IGEA for p in (ROOT / "shared/data", ROOT.parent / "shared/data",
                                 Path("/work/shared/data")) if (p / _IGEA).exists()),
            Path("/work/shared/data") / _IGEA)
PYTHON = str(ROOT / ".venv" / "bin" / "python")
SIZES = ("100k", "270k", "1m", "4m")
AUX = ("repair", "export", "lod_render_error", "lod_export", "thumbnail")
METHOD = "learned"  # workers/spec.py's default method


# meshes -------------------------------------------------------------------------------

def mesh_path(size: str) -> Path:
    """The benchmark mesh of one size, made (and cached) on first use."""
    import trimesh

    MESHES.mkdir(parents=True, exist_ok=True)
    path = MESHES / f"igea_{size}.ply"
    if path.exists():
        return path
    base = trimesh.load(IGEA, process=False)
    if size == "270k":
        mesh = base
    elif size == "100k":
        import fast_simplification

        v, f = fast_simplification.simplify(np.asarray(base.vertices, np.float32),
                                            np.asarray(base.faces), target_count=100_000)
        mesh = trimesh.Trimesh(v, f, process=False)
    elif size == "1m":
        mesh = base.subdivide()
    elif size == "4m":
        mesh = base.subdivide().subdivide()
    else:
        raise SystemExit(f"unknown size {size}")
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    mesh.export(path)
    return path


# trees --------------------------------------------------------------------------------

def prepare_tree(label: str, base: str, after: str | None = None) -> Path:
    """``before``: ``base`` checked out in a temporary worktree; ``after``: this tree,
    or ``after`` (a commit) checked out likewise."""
    if label == "after":
        if after is None:
            return ROOT
        base = after
    path = Path(tempfile.gettempdir()) / f"salience-job-{base}"
    if not (path / "workers").exists():
        subprocess.run(["git", "worktree", "add", "--detach", str(path), base], cwd=ROOT,
                       check=True, capture_output=True)
    return path


def tree_commit(tree: Path) -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, check=True,
                          capture_output=True, text=True).stdout.strip() + (
        # (this benchmark's own results file does not make the tree dirty)
        "+dirty" if subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                    "--", ".", ":!benchmarks/results"],
                                   cwd=tree, capture_output=True, text=True).stdout.strip()
        else "")


def _dependency_names(tree: Path) -> set[str]:
    import re
    import tomllib

    deps = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["dependencies"]
    return {re.split(r"[\s<>=!~\[;]", d, maxsplit=1)[0].lower() for d in deps}


def _hidden_packages(tree: Path) -> Path | None:
    """Both trees run in this checkout's virtual environment; a package this tree's
    pyproject.toml adds (say ``xxhash``) must not speed up a tree that does not list it.
    A folder of stub modules that raise ImportError, first on that tree's path, hides
    them (the packages' import names are their distribution names here)."""
    hidden = sorted(_dependency_names(ROOT) - _dependency_names(tree))
    if not hidden:
        return None
    stubs = Path(tempfile.gettempdir()) / f"salience-job-hidden-{'-'.join(hidden)}"
    stubs.mkdir(exist_ok=True)
    for name in hidden:
        (stubs / f"{name.replace('-', '_')}.py").write_text(
            f"raise ImportError('{name} is not a dependency of this tree')\n")
    return stubs


def _env(tree: Path, data_dir: Path | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SALIENCE_")}
    stubs = _hidden_packages(tree)
    env["PYTHONPATH"] = str(tree) if stubs is None else f"{stubs}{os.pathsep}{tree}"
    if data_dir is not None:
        env.update({"SALIENCE_DATA_DIR": str(data_dir), "SALIENCE_MAX_UPLOAD_MB": "1024"})
    return env


# one CLI job --------------------------------------------------------------------------

def run_cli(tree: Path, mesh: Path, out: Path, lods: tuple[str, ...] = ("0.1",)) -> dict:
    """``salience run MESH --lod 0.1 -o OUT`` in a fresh process: wall time, time to the
    first progress output, peak RSS and report.json."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [PYTHON, "-m", "service.cli", "run", str(mesh), "-o", str(out)]
    for lod in lods:
        cmd += ["--lod", lod]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=tree, env=_env(tree), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    first: list[float] = []
    err: list[bytes] = []

    def read_err():
        while True:
            chunk = proc.stderr.read1(4096)
            if not chunk:
                return
            if not first:
                first.append(time.perf_counter() - t0)
            err.append(chunk)

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()
    stdout = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    reader.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd} failed ({proc.returncode}): {b''.join(err)[-3000:]!r}"
                           f" {stdout[-2000:]!r}")
    report = json.loads((out / "report.json").read_text())
    return {"wall_s": wall, "first_output_s": first[0] if first else None,
            "peak_rss_mb": usage.ru_maxrss / 1024, "timings": report["timings_s"],
            "lods": report["lods"], "thumbnail": report["thumbnail"],
            "surface_faces": report["stats"]["surface_faces"]}


# the same job through a running service -----------------------------------------------

def run_service(tree: Path, mesh: Path, repeats: int = 1) -> dict:
    """POST the mesh with ``{"lods": [0.1]}`` to ``salience serve --workers 1`` and long-poll
    until it succeeds; the first job warms the worker and is not counted."""
    import httpx

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from service_overhead import _free_port

    data = mesh.read_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        port = _free_port()
        log = open(Path(tmp) / "serve.log", "wb")
        proc = subprocess.Popen(
            [PYTHON, "-m", "service.cli", "--log-level", "warning", "serve", "--port", str(port),
             "--workers", "1"], cwd=tree, env=_env(tree, Path(tmp) / "data"), stdout=log,
            stderr=subprocess.STDOUT, start_new_session=True)
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + 120
            while True:
                try:
                    if httpx.get(base + "/readyz").status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("service did not start")
                time.sleep(0.2)
            client = httpx.Client(base_url=base, timeout=600)

            def job(spec: dict, body: bytes, name: str) -> tuple[float, dict]:
                t0 = time.perf_counter()
                r = client.post("/v1/jobs", files={"file": (name, body)},
                                data={"spec": json.dumps(spec)})
                r.raise_for_status()
                job_id = r.json()["id"]
                while True:
                    j = client.get(f"/v1/jobs/{job_id}", params={"wait": 60}).json()
                    if j["status"] not in ("queued", "running"):
                        break
                if j["status"] != "succeeded":
                    raise RuntimeError(f"service job failed: {j}")
                return time.perf_counter() - t0, j

            import trimesh

            small = trimesh.creation.icosphere(subdivisions=4)
            job({"lods": [0.1], "cache": False}, small.export(file_type="ply"), "warm.ply")
            walls, inside, stages = [], [], []
            for _ in range(repeats):
                wall, j = job({"lods": [0.1], "cache": False}, data, mesh.name)
                walls.append(wall)
                inside.append(sum(j["timings"].values()))
                stages.append(j["timings"])
            timings = {k: float(np.median([t.get(k, 0.0) for t in stages]))
                       for k in stages[0]}
            return {"wall_s": float(np.median(walls)), "stages_s": float(np.median(inside)),
                    "timings": timings, "runs": repeats}
        finally:
            import signal

            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
            log.close()


# peer ---------------------------------------------------------------------------------

def peer_fast_simplification(mesh: Path, ratio: float = 0.1, repeats: int = 3) -> dict:
    """fast-simplification alone on the welded surface the job simplifies, same target."""
    import fast_simplification
    import trimesh

    sys.path.insert(0, str(ROOT))
    from workers.mesh.repair import prepare_surface
    from workers.simplify import get
    from workers.simplify.lod import lod_chain

    surface = prepare_surface(trimesh.load(mesh, process=False)).mesh
    v = np.asarray(surface.vertices, dtype=np.float64)
    f = np.asarray(surface.faces, dtype=np.int64)
    target = int(round(ratio * len(f)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fast_simplification.simplify(v, f, target_count=target)
        times.append(time.perf_counter() - t0)
    # The job's simplify stage without the job: the same lod_chain call (saliency-
    # weighted engine, a smooth map), first call in this process (numba kernels
    # loaded from their cache) and warm.
    sal = (v[:, 1] - v[:, 1].min()) / np.ptp(v[:, 1])
    simplifier = get("saliency_weighted")
    engine = []
    for _ in range(2):
        t0 = time.perf_counter()
        lod_chain(surface, sal, [target], simplifier, simplifier.params())
        engine.append(time.perf_counter() - t0)
    return {"seconds": float(min(times)), "faces": int(len(f)), "target": target,
            "engine_first": engine[0], "engine_warm": engine[1]}


# checks -------------------------------------------------------------------------------

_ERROR_SCRIPT = r"""
import json, sys, time
import numpy as np
from workers.metrics import error_report
import trimesh
d = np.load(sys.argv[1])
orig = trimesh.Trimesh(d["v"], d["f"], process=False)
lod = trimesh.Trimesh(d["lv"], d["lf"], process=False)
t0 = time.perf_counter()
r = error_report(orig, d["s"], lod)
r["seconds"] = time.perf_counter() - t0
print(json.dumps(r))
"""


def error_pairs(size: str, ratio: float) -> Path:
    """An original (welded surface), a saliency-like map and its fast-simplification LOD."""
    import fast_simplification
    import trimesh

    sys.path.insert(0, str(ROOT))
    from workers.mesh.repair import prepare_surface

    path = MESHES / f"pair_{size}_{ratio}.npz"
    if path.exists():
        return path
    surface = prepare_surface(trimesh.load(mesh_path(size), process=False)).mesh
    v = np.asarray(surface.vertices, dtype=np.float64)
    f = np.asarray(surface.faces, dtype=np.int64)
    lv, lf = fast_simplification.simplify(v, f, target_count=int(round(ratio * len(f))))
    # A smooth map with a salient region: height along the main axis.
    axis = np.argmax(np.ptp(v, axis=0))
    s = (v[:, axis] - v[:, axis].min()) / np.ptp(v[:, axis])
    np.savez(path, v=v, f=f, lv=lv, lf=lf, s=s)
    return path


def error_check(tree: Path, size: str, ratio: float) -> dict:
    out = subprocess.run([PYTHON, "-c", _ERROR_SCRIPT, str(error_pairs(size, ratio))], cwd=tree,
                         env=_env(tree), check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def thumbnail_score(size: str, views: list[list[float]], job_out: Path) -> list[float]:
    """Visible-saliency scores (the thumbnail's criterion, full-size scoring renders) of
    the given views, on the input mesh with the job's map."""
    import trimesh

    sys.path.insert(0, str(ROOT))
    from workers.render import Renderer
    from workers.render.select import view_saliency

    mesh = trimesh.load(mesh_path(size), process=False)
    s = np.load(job_out / "saliency.npz")[METHOD]
    scores, _ = view_saliency(Renderer(mesh), s, np.asarray(views, dtype=np.float64))
    return [float(x) for x in scores]


# storage and table --------------------------------------------------------------------

def load_runs() -> dict:
    return json.loads(RUNS.read_text()) if RUNS.exists() else {}


def save_runs(runs: dict) -> None:
    """Merge into the stored runs (another invocation may have added its own)."""
    OUT.mkdir(parents=True, exist_ok=True)
    stored = load_runs()

    def merge(into: dict, new: dict) -> None:
        for k, v in new.items():
            if isinstance(v, dict) and isinstance(into.get(k), dict) and k not in SIZES:
                merge(into[k], v)
            else:
                into[k] = v

    merge(stored, runs)
    RUNS.write_text(json.dumps(stored, indent=1))


def _fmt(x, nd=2):
    return "–" if x is None else f"{x:.{nd}f}"


def _table_head(columns: list[str]) -> list[str]:
    """A Markdown table's column row and its separator."""
    return ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]


def table(runs: dict) -> str:
    lines = []
    lines.append("# The default job, stage by stage (benchmarks/job.py)\n")
    lines.append(f"`salience run MESH --lod 0.1 -o out/` (method {METHOD}, simplifier "
                 "saliency_weighted, thumbnails on), a fresh process per run; "
                 f"{machine_load()} when this table was written (other work on the "
                 "machine makes timings noisy). "
                 "Meshes: igea (269K faces), its fast-simplification decimation (100K), "
                 "trimesh subdivision once (1.07M) and twice (4.3M). Seconds from "
                 "report.json; peak RSS of the CLI process. *peer*: fast-simplification alone "
                 "on the same welded surface and target, in the benchmark process. With "
                 "several runs per tree (the section says how many; trees alternate run by "
                 "run), each cell is the fastest of them (per stage; the total is their "
                 "sum) and peak RSS the largest. The process's first numba kernel call "
                 "sets numba up (its typing and target registries, once per process): "
                 "trees after 15afdb8 time it as its own `startup` stage, which only the "
                 "first job of a process reports; in earlier trees it lands in the first "
                 "stage that calls a kernel, `repair` (in trees up to e0baca7, `learned`). "
                 "The simplify stage loads the engine's kernels from numba's cache on its "
                 "first call (see 'the stage's lod_chain alone: first call / warm'). A "
                 "service worker pays both in its warm-up, before any job: the service "
                 "targets below are on the service's own report.json timings (median per "
                 "stage).\n")
    lines.append("Stage accounting: `lod_render_error` includes building the Renderer of "
                 "the surface (Embree's BVH, shared with the thumbnails); in trees up to "
                 "e0baca7 it was built between the stages, in no stage's time "
                 "(only CLI wall shows it).\n")
    jobs = runs.get("jobs", {})
    peers = runs.get("peers", {})
    svc = runs.get("service", {})
    for size in SIZES:
        rows = {label: jobs[label][size] for label in ("before", "after")
                if size in jobs.get(label, {})}
        if not rows:
            continue
        faces = next(iter(rows.values()))["surface_faces"]
        reps = {lb: r.get("repeats", 1) for lb, r in rows.items()}
        lines.append(f"\n## {size}: {faces:,} faces\n")
        lines.append("Runs per tree: " + ", ".join(f"{lb} {n}" for lb, n in reps.items())
                     + "\n")
        labels = list(rows)
        head = "| stage | " + " | ".join(f"{lb} ({rows[lb]['commit']})" for lb in labels)
        lines.append(head + (" | after/before |" if len(labels) == 2 else " |"))
        lines.append("|---" * (len(labels) + 1 + (len(labels) == 2)) + "|")
        stages = ["startup", "load", "repair", METHOD, "export", "simplify",
                  "lod_render_error", "lod_export", "thumbnail"]  # the pipeline's order
        for r in rows.values():
            for k in r["timings"]:
                if k not in stages:
                    stages.append(k)
        for st in stages + ["total", "CLI wall", "first progress output", "service wall",
                            "peak RSS (MB)"]:
            vals = []
            for lb in labels:
                r = rows[lb]
                if st == "total":
                    vals.append(sum(r["timings"].values()))
                elif st == "CLI wall":
                    vals.append(r["wall_s"])
                elif st == "first progress output":
                    vals.append(r["first_output_s"])
                elif st == "service wall":
                    vals.append(svc.get(lb, {}).get(size, {}).get("wall_s"))
                elif st == "peak RSS (MB)":
                    vals.append(r["peak_rss_mb"])
                else:
                    vals.append(r["timings"].get(st))
            nd = 0 if st.startswith("peak") else 2
            cells = " | ".join(_fmt(v, nd) for v in vals)
            ratio = ""
            if len(vals) == 2:
                ratio = f" | {_fmt(vals[1] / vals[0]) if vals[0] and vals[1] is not None else '–'}"
            name = f"**{st}**" if st == "total" else st
            if st == "service wall":
                n = {svc.get(lb, {}).get(size, {}).get("runs", 1) for lb in labels}
                name += f" (median of {max(n)})" if max(n) > 1 else ""
            lines.append(f"| {name} | {cells}{ratio} |")
        peer = peers.get(size)
        if peer:
            lines.append("| peer: fast-simplification alone (fastest of 3) | "
                         f"{peer['seconds']:.2f} "
                         f"(target {peer['target']:,}) |")
            if "engine_warm" in peer:
                lines.append(f"| the stage's lod_chain alone: first call / warm | "
                             f"{peer['engine_first']:.2f} / {peer['engine_warm']:.2f} |")
        lines.append("")
        after = rows.get("after") or rows["before"]
        lines += targets(after, peer, size,
                         svc.get(after["label"], {}).get(size, {}).get("timings"))
    checks = runs.get("checks", {})
    if checks.get("error"):
        lines.append("\n## Error report before vs after (fast-simplification LOD of the welded "
                     "surface, smooth height map)\n")
        lines.append("Each value: the before tree's report → the after tree's (`sampling.mode` "
                     "of each in the last column: *dense* = every vertex plus one area sample "
                     "per original face, *sampled* = the report's default), and whether "
                     "|after − before| ≤ ±: for mean and RMS the after report's 95 % "
                     "half-width and the before report's combined (a dense report's own "
                     "half-width is the after one × sqrt(points after / points before)); for "
                     "max the after report's max gap (both maxima are lower bounds of the "
                     "true one). At 95 % about one mean/RMS row in twenty is expected to miss; "
                     "two sampled reports from the same seed and the same distances agree "
                     "exactly.\n")
        lines += _table_head(["mesh", "ratio", "quantity", "before", "after", "± (95 %)",
                              "agree", "seconds before → after", "report modes"])
        for key, c in sorted(checks["error"].items()):
            size, ratio = key.split("@")
            modes = " → ".join(c.get("modes", ["dense", "sampled"]))
            for q, b, a, h, ok in c["rows"]:
                lines.append(f"| {size} | {ratio} | {q} | {b:.6g} | {a:.6g} | "
                             f"{'–' if h is None else f'{h:.2g}'} | {'yes' if ok else 'NO'} | "
                             f"{c['seconds'][0]:.2f} → {c['seconds'][1]:.2f} | {modes} |")
    if checks.get("artifacts"):
        lines.append("\n## Outputs before vs after (the last run of each tree)\n")
        lines += _table_head(["mesh", "pipeline_version", "byte-identical", "different bytes",
                              "LOD triangles the same", "report.json fields that differ"])
        for size, c in checks["artifacts"].items():
            same = [n for n, ok in c["identical"].items() if ok]
            other = [n for n, ok in c["identical"].items() if not ok]
            tris = ", ".join(f"{n}: {'yes' if ok else 'NO'}"
                             for n, ok in c["lod_triangles_same"].items())
            diffs = "; ".join(d for d in c["report_diffs"] if not d.startswith(".spec")) or "none"
            lines.append(f"| {size} | {' → '.join(map(str, c['versions']))} | "
                         f"{', '.join(same) or '–'} | {', '.join(other) or '–'} | {tris} | "
                         f"{diffs} |")
    if checks.get("thumbnail"):
        lines.append("\n## Thumbnail view before vs after\n")
        lines += _table_head(["mesh", "view before", "view after", "score before",
                              "score after", "after/before", "within 1 %"])
        for size, c in checks["thumbnail"].items():
            ratio = c["scores"][1] / c["scores"][0] if c["scores"][0] else 1.0
            lines.append(f"| {size} | {c['views'][0]} | {c['views'][1]} | "
                         f"{c['scores'][0]:.1f} | {c['scores'][1]:.1f} | {ratio:.4f} | "
                         f"{'yes' if c['views'][0] == c['views'][1] or ratio >= 0.99 else 'NO'}"
                         " |")
    return "\n".join(lines) + "\n"


def targets(r: dict, peer: dict | None, size: str, service: dict | None = None) -> list[str]:
    """The issue's targets for one run (the after run when there is one); with the
    service's stage timings of that tree, the stage ratios of the service's job too."""
    t = r["timings"]
    algo = t.get(METHOD, 0.0) + t.get("simplify", 0.0)
    out = [f"Targets ({r['label']}): algorithmic stages ({METHOD} + simplify) = {algo:.2f} s\n",
           "| target | value | limit | met |", "|---|---|---|---|"]
    aux_sum = 0.0
    for st in AUX:
        v = t.get(st, 0.0)
        aux_sum += v
        out.append(f"| {st} / algorithmic | {v / algo:.1%} | ≤ 25 % | "
                   f"{'yes' if v <= 0.25 * algo else 'NO'} |")
    out.append(f"| auxiliary sum / algorithmic | {aux_sum / algo:.1%} | ≤ 50 % | "
               f"{'yes' if aux_sum <= 0.5 * algo else 'NO'} |")
    if "startup" in t:
        with_startup = aux_sum + t["startup"]
        out.append(f"| (auxiliary sum + startup) / algorithmic, for reference | "
                   f"{with_startup / algo:.1%} | – | – |")
    if service:
        s_algo = service.get(METHOD, 0.0) + service.get("simplify", 0.0)
        s_aux = sum(service.get(st, 0.0) for st in AUX)
        out.append(f"| service job: auxiliary sum / algorithmic | {s_aux / s_algo:.1%} | "
                   f"≤ 50 % | {'yes' if s_aux <= 0.5 * s_algo else 'NO'} |")
        if peer:
            sv = service.get("simplify", 0.0)
            out.append(f"| service job: simplify stage / fast-simplification | "
                       f"{sv / peer['seconds']:.2f}× | ≤ 1.5× (at 1M) | "
                       f"{'yes' if sv <= 1.5 * peer['seconds'] else 'NO'} |")
    if peer:
        total = sum(t.values())
        budget = 2 * (peer["seconds"] + t.get(METHOD, 0.0))
        out.append(f"| whole job / (fast-simplification + {METHOD}) | "
                   f"{total / (budget / 2):.2f}× | ≤ 2× | {'yes' if total <= budget else 'NO'} |")
        out.append(f"| simplify stage / fast-simplification | "
                   f"{t.get('simplify', 0) / peer['seconds']:.2f}× | ≤ 1.5× (at 1M) | "
                   f"{'yes' if t.get('simplify', 0) <= 1.5 * peer['seconds'] else 'NO'} |")
    limit = {"1m": 2048, "4m": 6144}.get(size)
    if limit:
        out.append(f"| peak RSS | {r['peak_rss_mb']:.0f} MB | ≤ {limit} MB | "
                   f"{'yes' if r['peak_rss_mb'] <= limit else 'NO'} |")
    return out + [""]


# main ---------------------------------------------------------------------------------

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="15afdb8", help="commit of the 'before' tree")
    ap.add_argument("--trees", default="before,after")
    ap.add_argument("--after", help="commit of the 'after' tree (default: this tree)")
    ap.add_argument("--sizes", default=",".join(SIZES))
    ap.add_argument("--repeats", type=int, default=1,
                    help="CLI runs per tree and size (alternating trees); each stage's fastest")
    ap.add_argument("--service", default="", help="sizes to run through the service too")
    ap.add_argument("--peers", action="store_true", help="measure fast-simplification alone")
    ap.add_argument("--checks", choices=["all", "thumbnail"],
                    help="error-report and thumbnail agreement, before vs after (thumbnail: "
                    "only the thumbnail views, from the stored jobs)")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    runs = load_runs()
    if args.after:
        args.after = subprocess.run(["git", "rev-parse", "--short", args.after], cwd=ROOT,
                                    check=True, capture_output=True, text=True).stdout.strip()
    trees = {lb: prepare_tree(lb, args.base, args.after) for lb in args.trees.split(",") if lb}
    sizes = [s for s in args.sizes.split(",") if s]
    if not args.report_only:
        for label, tree in trees.items():  # compiles/loads numba caches of that tree
            # 82K faces: the simplifier's partitioned pass (levels removing 50K faces
            # or more) is compiled too, not in the first measured job.
            warm = MESHES / "warm82k.ply"
            if not warm.exists():
                import trimesh

                MESHES.mkdir(parents=True, exist_ok=True)
                trimesh.creation.icosphere(subdivisions=6).export(warm)
            run_cli(tree, warm, OUT / f"job_{label}_warm")
        for size in sizes:
            mesh = mesh_path(size)
            done: dict[str, list[dict]] = {label: [] for label in trees}
            # Trees alternate run by run, so that a change in the machine's load
            # falls on both.
            for rep in range(args.repeats):
                for label, tree in trees.items():
                    print(f"job {label} {size} ({rep + 1}/{args.repeats}) ...", flush=True)
                    r = run_cli(tree, mesh, OUT / f"job_{label}_{size}")
                    done[label].append(r)
                    print(f"  total {sum(r['timings'].values()):.2f} s, wall {r['wall_s']:.2f} s,"
                          f" {r['peak_rss_mb']:.0f} MB: {r['timings']}", flush=True)
            for label, tree in trees.items():
                r = _fastest_run(done[label])
                r.update(label=label, commit=tree_commit(tree))
                runs.setdefault("jobs", {}).setdefault(label, {})[size] = r
            save_runs(runs)
            if args.peers:
                runs.setdefault("peers", {})[size] = peer_fast_simplification(mesh)
                save_runs(runs)
        for size in [s for s in args.service.split(",") if s]:
            for label, tree in trees.items():
                print(f"service {label} {size} ...", flush=True)
                runs.setdefault("service", {}).setdefault(label, {})[size] = run_service(
                    tree, mesh_path(size), args.repeats)
                save_runs(runs)
        if args.checks:
            run_checks(runs, trees, errors=args.checks == "all")
            save_runs(runs)
    RESULT.write_text(table(runs))
    print(RESULT.read_text())


def _triangles(path: Path) -> list:
    """The faces of a GLB as sorted corner-position triples (winding kept: each
    triangle starts at its smallest corner), whatever the vertex order or splitting."""
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    out = []
    for t in tri:
        c = [tuple(x) for x in t]
        k = c.index(min(c))
        out.append(tuple(c[k:] + c[:k]))
    return sorted(out)


def artifact_check(before: Path, after: Path) -> dict:
    """The two trees' outputs of one job: which files are byte-identical, whether each
    LOD has the same triangles (as positions), and the report.json fields (timings and
    host aside) that differ."""
    files = sorted(p.name for p in before.iterdir() if p.name != "report.json")
    same = {name: (after / name).exists()
            and (before / name).read_bytes() == (after / name).read_bytes() for name in files}
    lods = {name: _triangles(before / name) == _triangles(after / name)
            for name in files if name.startswith("lod") and name != "lods.glb"}
    a, b = (json.loads((d / "report.json").read_text()) for d in (before, after))
    diffs: list[str] = []

    def walk(x, y, path):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if path == "" and k in ("timings_s", "host", "pipeline_version"):
                    continue
                walk(x.get(k), y.get(k), f"{path}.{k}")
        elif isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
            for i, (u, v) in enumerate(zip(x, y, strict=True)):
                walk(u, v, f"{path}[{i}]")
        elif x != y:
            diffs.append(f"{path}: {x!r} → {y!r}")

    walk(a, b, "")
    return {"identical": same, "lod_triangles_same": lods, "report_diffs": diffs,
            "versions": [a.get("pipeline_version"), b.get("pipeline_version")]}


def _fastest_run(rs: list[dict]) -> dict:
    """One record of repeated runs: each stage's, the wall's and the first output's
    fastest (the machine's load only ever adds time), the largest peak RSS; the last
    run's report fields."""
    out = dict(rs[-1])
    out["timings"] = {k: float(min(r["timings"][k] for r in rs if k in r["timings"]))
                      for k in rs[-1]["timings"]}
    for k in ("wall_s", "first_output_s"):
        vals = [r[k] for r in rs if r[k] is not None]
        out[k] = float(min(vals)) if vals else None
    out["peak_rss_mb"] = max(r["peak_rss_mb"] for r in rs)
    out["repeats"] = len(rs)
    return out


def _both(h: float | None, conf_b: dict | None, side: str, q: str,
          share: float) -> float | None:
    """The after report's half-width ``h`` combined with the before report's own (a
    dense before report's: ``h × sqrt(share)``, ``share`` = points after / before)."""
    if h is None:
        return None
    hb = conf_b.get(side, {}).get(q) if conf_b is not None else h * float(np.sqrt(share))
    return float(np.hypot(h, hb or 0.0))


def run_checks(runs: dict, trees: dict, errors: bool = True) -> None:
    checks = runs.setdefault("checks", {})
    for size in ("270k", "1m") if errors else ():
        for ratio in (0.1, 0.01):
            print(f"error check {size} {ratio} ...", flush=True)
            b = error_check(trees["before"], size, ratio)
            a = error_check(trees["after"], size, ratio)
            rows = []
            conf, conf_b = a.get("confidence", {}), b.get("confidence")
            # Both reports are samples. A dense before report (every vertex plus one
            # area point per face) has no confidence of its own: its half-width is the
            # after one scaled by sqrt(points measured after / points measured before).
            dense = [a["original_vertices"] + a["original_faces"],
                     a["vertices"] + a["original_faces"]]
            measured = a["sampling"]["measured"]

            for k, side in enumerate(("original_to_lod", "lod_to_original")):
                for q in ("mean", "rms", "max"):
                    h = conf.get(side, {}).get(q)
                    bv, av = b[side][q], a[side][q]
                    if q != "max":
                        h = _both(h, conf_b, side, q, measured[k] / dense[k])
                    # max: both are lower bounds of the true max; they agree when within
                    # the after report's max gap of each other.
                    rows.append((f"{side}.{q}", bv, av, h, h is not None and abs(av - bv) <= h))
            sal_b, sal_a = b["salient_region"], a["salient_region"]
            h = _both(conf.get("salient_region", {}).get("mean"), conf_b, "salient_region",
                      "mean", measured[0] / dense[0])
            rows.append(("salient_region.mean", sal_b["mean"], sal_a["mean"], h,
                         h is not None and abs(sal_a["mean"] - sal_b["mean"]) <= h))
            checks.setdefault("error", {})[f"{size}@{ratio}"] = {
                "rows": rows, "seconds": [b["seconds"], a["seconds"]],
                "modes": [b["sampling"]["mode"], a["sampling"]["mode"]]}
    jobs = runs.get("jobs", {})
    for size in SIZES:
        if size in jobs.get("before", {}) and size in jobs.get("after", {}):
            checks.setdefault("artifacts", {})[size] = artifact_check(
                OUT / f"job_before_{size}", OUT / f"job_after_{size}")
            views = [jobs["before"][size]["thumbnail"]["view"],
                     jobs["after"][size]["thumbnail"]["view"]]
            scores = thumbnail_score(size, views, OUT / f"job_after_{size}")
            checks.setdefault("thumbnail", {})[size] = {"views": views, "scores": scores}


if __name__ == "__main__":
    main()
