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

from workers.config import job_threads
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
    resources: str | Path | None = None,
) -> PipelineResult:
    """Compute every requested saliency map of one mesh and write the artifacts.

    ``resources`` is the folder an OBJ's material library and textures are read
    from (the command line's; see :func:`workers.mesh.load.load_mesh`).

    Raises :class:`workers.mesh.errors.MeshError` for input that cannot be used; the
    message says what is wrong with it.
    """
    if input_format == "zip" or any(methods()[m].animated for m in spec.methods):
        # Frame archives and animated methods: workers/pipeline_animated.py.
        from workers.pipeline_animated import run_animated_pipeline

        return run_animated_pipeline(input_path, input_format, spec, out_dir, progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timer = _Timer()
    table = methods()

    progress(0.0, "load")
    with timer.stage("load"):
        loaded = load_mesh(input_path, input_format, resources)
    progress(_LOAD, "repair")
    with timer.stage("repair"):
        surface = prepare_surface(loaded.input)
        if any(getattr(table[m].params, "renders_colours", False) for m in spec.methods):
            _colour_surface(loaded.input, surface)
    n_in = len(loaded.input.vertices)
    stats = {
        "input_vertices": int(n_in),
        "input_faces": int(len(loaded.input.faces)),
        "surface_vertices": int(len(surface.mesh.vertices)),
        "surface_faces": int(len(surface.mesh.faces)),
        "bbox_diagonal": float(np.linalg.norm(np.ptp(surface.mesh.vertices, axis=0))),
        **surface.stats,
        "load_notes": loaded.notes,
        "threads": job_threads(),
    }

    on_surface: dict[str, np.ndarray] = {}
    saliency: dict[str, np.ndarray] = {}
    salient: dict = {}  # method → SalientPoints, for the methods that select points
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
        # A method may attach salient points to its map (visual_attention's SalientMap):
        # they go to salient_points.json and to the `preserve` simplifier.
        points = getattr(values, "salient_points", None)
        if points is not None:
            salient[name] = points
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
        if salient:
            write_salient_points(salient, surface.to_surface, out / "salient_points.json")
            artifacts.append("salient_points.json")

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
            salient,
        )
        artifacts += [f"lod{i}.glb" for i in range(1, len(lod_reports) + 1)] + ["lods.glb"]
        stats["lods"] = lod_reports

    thumbnail = None
    if spec.thumbnail is not None:
        progress(1.0 - _EXPORT / 2, "thumbnail")
        with timer.stage("thumbnail"):
            thumbnail = write_thumbnails(loaded.input, saliency[spec.color_by], spec, out)
        artifacts += list(thumbnail["files"])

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
        "thumbnail": thumbnail,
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
    on-disk cache, ~40 s to compile on a machine that has never run them) and the
    proxy smoothing's.
    """
    import tempfile

    from workers.geometry.connectivity import vertex_adjacency
    from workers.geometry.proxy import laplacian_smooth
    from workers.spec import resolve_spec

    mesh = trimesh.creation.icosphere(subdivisions=3)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "warm.ply"
        mesh.export(path)
        run_pipeline(path, "ply", resolve_spec({"lods": [0.5]}), Path(tmp) / "out")
    # The smoothing kernel of the proxy-mapped methods (spectral, local_global,
    # global_rarity), ~0.2–0.3 s to load per process; one thread on a small mesh, so
    # no thread outlives the call into a fork.
    laplacian_smooth(np.zeros(len(mesh.vertices)), vertex_adjacency(mesh.faces), 1)


def write_thumbnails(mesh, saliency: np.ndarray, spec: ResolvedSpec, out: Path) -> dict:
    """``thumbnail.png`` and ``thumbnail_saliency.png`` from the best view of the map."""
    from workers.render import Renderer, thumbnails

    shape = spec.thumbnail
    view, files = thumbnails(
        mesh, saliency, shape.width, shape.height, spec.colormap, Renderer(mesh, up=shape.up)
    )
    for name, data in files.items():
        (out / name).write_bytes(data)
    return {
        "view": [round(view[0], 3), round(view[1], 3)],
        "width": shape.width,
        "height": shape.height,
        "up": shape.up,
        "files": sorted(files),
    }


def _colour_surface(input_mesh, surface) -> None:
    """Give the welded surface the input's colours (texture sampled at each vertex's UV,
    vertex or face colours) as vertex colours, for methods that render the mesh in its
    own colours (visual_attention). Each surface vertex takes the colour of the first
    input vertex welded into it; an input without colours leaves the surface grey."""
    vis = input_mesh.visual
    kind = getattr(vis, "kind", None)
    if kind not in ("texture", "vertex", "face"):
        return
    colours = np.asarray((vis.to_color() if kind == "texture" else vis).vertex_colors)
    n_in, n = len(input_mesh.vertices), len(surface.mesh.vertices)
    if colours.shape[0] != n_in:
        return
    first = np.zeros(n, dtype=np.int64)
    first[surface.to_surface[::-1]] = np.arange(n_in)[::-1]
    surface.mesh.visual = trimesh.visual.ColorVisuals(surface.mesh, vertex_colors=colours[first])


def write_salient_points(salient: dict, to_surface: np.ndarray, path: Path) -> None:
    """``salient_points.json``: per method, its salient points (Rouhafzay & Cretu,
    Sec. 3.6–3.7) with ``vertex`` (id in the welded surface, the LODs' input),
    ``input_vertex`` (first input vertex welded into it), ``position``, ``view``
    (azimuth, elevation), ``pixel`` (row, col) and ``saliency``."""
    body = {name: points.to_json(to_surface) for name, points in salient.items()}
    path.write_text(json.dumps(body, indent=1))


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
    salient: dict | None = None,
) -> list[dict]:
    """Cascaded LODs of the welded surface, one GLB each plus ``lods.glb`` (MSFT_lod).

    When the driving method selected salient points (``salient``) and the simplifier's
    params have a ``points`` field left unset (``preserve``), those vertex ids are
    passed in: ``preserve`` then locks them (and Eq. 10's rings) instead of picking
    local maxima of the map.
    """
    from workers.geometry.proxy import nearest_vertices
    from workers.metrics import error_report
    from workers.metrics.image import ImageError, comparison_views
    from workers.render import Renderer
    from workers.simplify import get as get_simplifier
    from workers.simplify.attributes import surface_wedges, transfer_attributes
    from workers.simplify.lod import lod_chain

    chosen = spec.simplifier
    simplifier = get_simplifier(chosen.name)
    driver = on_surface[chosen.saliency]
    targets = lod_targets(spec, len(surface.mesh.faces))
    simplifier_params = simplifier.params(**chosen.params)
    points = (salient or {}).get(chosen.saliency)
    if (points is not None and "points" in type(simplifier_params).model_fields
            and getattr(simplifier_params, "points", None) is None):
        simplifier_params = simplifier_params.model_copy(
            update={"points": [int(v) for v in points.vertices]}
        )
    with timer.stage("simplify"):
        levels = lod_chain(
            surface.mesh,
            driver,
            targets,
            simplifier,
            simplifier_params,
            scaled(progress, 0.0, 0.7),
            wedges=surface_wedges(input_mesh, surface),
        )
    reports, paths = [], [out / "saliency.glb"]
    with timer.stage("lod_render_error"):
        # 000, Section 4.2: 1 − SSIM of renders over the best set's views + top/bottom.
        renderer = Renderer(surface.mesh)
        image_error = ImageError(
            surface.mesh, comparison_views(renderer, driver), renderer=renderer
        )
    with timer.stage("lod_export"):
        for i, level in enumerate(levels, start=1):
            progress(0.7 + 0.3 * (i - 1) / len(levels), f"LOD {i}")
            mesh, carried = transfer_attributes(input_mesh, surface.to_surface, level)
            # Every method's map follows its vertices' lineage; the driving map is the
            # one the simplifier carried through its collapses.
            to_level = nearest_vertices(level.vertices, mesh.vertices)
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
                    "render_ssim": image_error(lod_mesh),
                    # None: no attribute seams to keep, or a simplifier that cannot
                    "seams_kept": level.seams_kept,
                    "notes": list(level.notes),
                }
            )
        combine_lods(
            paths, [len(surface.mesh.faces)] + [len(lv.faces) for lv in levels], out / "lods.glb"
        )
    return reports


__all__ = ["run_pipeline", "PipelineResult", "MeshError", "ARTIFACTS"]
