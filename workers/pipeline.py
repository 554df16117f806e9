"""One job, start to finish: load → validate/repair → saliency methods → export.

The same function runs inside a worker process (reporting progress to the job
record) and inside ``salience run`` (reporting to a progress bar).
"""

from __future__ import annotations

import json
import platform
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from workers.mesh.errors import MeshError
from workers.mesh.export import export_npz, export_saliency_glb
from workers.mesh.load import load_mesh
from workers.mesh.lods import combine_lods
from workers.mesh.repair import prepare_surface
from workers.progress import Progress, null_progress, scaled
from workers.saliency import methods
from workers.spec import PIPELINE_VERSION, LodTarget, ResolvedSpec

ARTIFACTS = ("saliency.glb", "saliency.npz", "report.json")

# Share of the progress bar each stage gets; methods share the remainder equally.
_LOAD, _REPAIR, _EXPORT, _LODS = 0.05, 0.05, 0.05, 0.35


@dataclass
class PipelineResult:
    stats: dict
    timings: dict[str, float] = field(default_factory=dict)
    artifacts: list[str] = field(default_factory=list)


class _Timer:
    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = round(time.perf_counter() - t0, 6)


def run_pipeline(
    input_path: str | Path,
    input_format: str,
    spec: ResolvedSpec,
    out_dir: str | Path,
    progress: Progress = null_progress,
) -> PipelineResult:
    """Compute every requested saliency map of one mesh and write the artifacts.

    Raises :class:`workers.mesh.errors.MeshError` for input that cannot be used; the
    message says what is wrong with it.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timer = _Timer()
    table = methods()

    progress(0.0, "load")
    with timer.stage("load"):
        loaded = load_mesh(input_path, input_format)
    progress(_LOAD, "repair")
    with timer.stage("repair"):
        surface = prepare_surface(loaded.input)
    n_in = len(loaded.input.vertices)
    stats = {
        "input_vertices": int(n_in),
        "input_faces": int(len(loaded.input.faces)),
        "surface_vertices": int(len(surface.mesh.vertices)),
        "surface_faces": int(len(surface.mesh.faces)),
        "bbox_diagonal": float(np.linalg.norm(np.ptp(surface.mesh.vertices, axis=0))),
        **surface.stats,
        "load_notes": loaded.notes,
    }

    on_surface: dict[str, np.ndarray] = {}
    saliency: dict[str, np.ndarray] = {}
    start = _LOAD + _REPAIR
    lod_share = _LODS if spec.lods else 0.0
    share = (1.0 - start - _EXPORT - lod_share) / len(spec.methods)
    for i, name in enumerate(spec.methods):
        method = table[name]
        lo, hi = start + i * share, start + (i + 1) * share
        progress(lo, name)
        with timer.stage(name):
            values = method.compute(
                surface.mesh, spec.params(name), scaled(progress, lo, hi, prefix=f"{name}: ")
            )
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (len(surface.mesh.vertices),):
            raise RuntimeError(
                f"method {name} returned shape {values.shape}, expected "
                f"({len(surface.mesh.vertices)},)"
            )
        if not np.all(np.isfinite(values)):
            raise RuntimeError(f"method {name} returned non-finite saliency values")
        on_surface[name] = np.clip(values, 0.0, 1.0)
        # Back to the input's own vertex order (seam-split vertices share a value).
        saliency[name] = on_surface[name][surface.to_surface]

    artifacts = list(ARTIFACTS)
    progress(1.0 - _EXPORT - lod_share, "export")
    with timer.stage("export"):
        export_saliency_glb(
            loaded.input, saliency, spec.color_by, spec.colormap, out / "saliency.glb"
        )
        export_npz(saliency, out / "saliency.npz")

    lod_reports: list[dict] = []
    if spec.lods:
        lo = 1.0 - _EXPORT - lod_share
        lod_reports = build_lods(
            loaded.input,
            surface,
            on_surface,
            spec,
            out,
            timer,
            scaled(progress, lo, 1.0 - _EXPORT / 2, prefix="lods: "),
        )
        artifacts += [f"lod{i}.glb" for i in range(1, len(lod_reports) + 1)] + ["lods.glb"]
        stats["lods"] = lod_reports

    report = {
        "pipeline_version": PIPELINE_VERSION,
        "input": {"path": Path(input_path).name, "format": input_format},
        "spec": spec.model_dump(mode="json"),
        "stats": stats,
        "saliency": {
            name: {
                "min": float(v.min()),
                "max": float(v.max()),
                "mean": float(v.mean()),
                "p95": float(np.percentile(v, 95)),
                "reference": table[name].reference,
            }
            for name, v in saliency.items()
        },
        "lods": lod_reports,
        "timings_s": timer.timings,
        "host": {"python": platform.python_version(), "numpy": np.__version__},
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    progress(1.0, "done")
    return PipelineResult(stats=stats, timings=timer.timings, artifacts=artifacts)


def warm_up() -> None:
    """Run a small job once so that the modules and caches a job needs are loaded.

    Worker processes fork a child per job; a child inherits what its parent has
    already imported and initialised, and pays again for everything else on every
    job: lazy imports, and the simplifier's numba kernels (~1 s to load from numba's
    on-disk cache, ~40 s to compile on a machine that has never run them).
    """
    import tempfile

    from workers.spec import resolve_spec

    mesh = trimesh.creation.icosphere(subdivisions=3)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "warm.ply"
        mesh.export(path)
        run_pipeline(path, "ply", resolve_spec({"lods": [0.5]}), Path(tmp) / "out")


def lod_targets(spec: ResolvedSpec, surface_faces: int) -> list[int]:
    """Face counts of the requested levels (ratios are of the welded surface's faces)."""
    targets = []
    for i, lod in enumerate(spec.lods):
        faces = lod.faces if isinstance(lod, LodTarget) else int(round(lod * surface_faces))
        if faces >= (targets[-1] if targets else surface_faces):
            raise MeshError(
                "lod_too_large",
                f"LOD {i + 1} asks for {faces} faces but the "
                f"level above it has {targets[-1] if targets else surface_faces}",
            )
        targets.append(max(faces, 4))
    return targets


def build_lods(
    input_mesh,
    surface,
    on_surface: dict[str, np.ndarray],
    spec: ResolvedSpec,
    out: Path,
    timer: _Timer,
    progress: Progress,
) -> list[dict]:
    """Cascaded LODs of the welded surface, one GLB each plus ``lods.glb`` (MSFT_lod)."""
    from scipy.spatial import cKDTree

    from workers.metrics import error_report
    from workers.simplify import get as get_simplifier
    from workers.simplify.attributes import transfer_attributes
    from workers.simplify.lod import lod_chain

    chosen = spec.simplifier
    simplifier = get_simplifier(chosen.name)
    driver = on_surface[chosen.saliency]
    targets = lod_targets(spec, len(surface.mesh.faces))
    with timer.stage("simplify"):
        levels = lod_chain(
            surface.mesh,
            driver,
            targets,
            simplifier,
            simplifier.params(**chosen.params),
            scaled(progress, 0.0, 0.7),
        )
    reports, paths = [], [out / "saliency.glb"]
    with timer.stage("lod_export"):
        for i, level in enumerate(levels, start=1):
            progress(0.7 + 0.3 * (i - 1) / len(levels), f"LOD {i}")
            mesh, carried = transfer_attributes(input_mesh, surface.to_surface, level)
            # Every method's map follows its vertices' lineage; the driving map is the
            # one the simplifier carried through its collapses.
            to_level = cKDTree(level.vertices).query(mesh.vertices)[1]
            maps = {name: values[level.source][to_level] for name, values in on_surface.items()}
            maps[chosen.saliency] = np.clip(carried, 0.0, 1.0)
            path = out / f"lod{i}.glb"
            export_saliency_glb(mesh, maps, spec.color_by, spec.colormap, path)
            paths.append(path)
            lod_mesh = trimesh.Trimesh(level.vertices, level.faces, process=False)
            reports.append(
                {
                    "level": i,
                    "target_faces": targets[i - 1],
                    "simplifier": chosen.name,
                    "saliency": chosen.saliency,
                    **error_report(surface.mesh, driver, lod_mesh),
                }
            )
        combine_lods(
            paths, [len(surface.mesh.faces)] + [len(lv.faces) for lv in levels], out / "lods.glb"
        )
    return reports


__all__ = ["run_pipeline", "PipelineResult", "MeshError", "ARTIFACTS"]
