"""One job, start to finish: load → validate/repair → saliency methods → export → LODs.

The same function runs inside a worker process (reporting progress to the job
record) and inside ``salience run`` (reporting to a progress bar).

A static mesh is a one-frame animation: one flow serves both. A job is an
*animation job* when its input is a frame archive (a zip, or several files uploaded
together) or a requested method is animated (``Method.animated``); it then reads the
input as frames, runs animated methods on every frame and the others on frame 0, and
writes ``animation.glb``, per-frame maps and consistent LODs. Every method's result
passes the same checks (shape, finite values), gets the surface colours it declares it
renders, and writes its salient points, whichever the job.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from workers.config import job_threads
from workers.mesh.errors import MeshError
from workers.mesh.export import export_arrays_npz, export_npz, export_saliency_glb
from workers.mesh.load import load_mesh
from workers.mesh.repair import prepare_surface
from workers.pipeline_lods import build_animated_lods, build_lods
from workers.progress import Progress, StageTimer, null_progress, scaled
from workers.saliency import ContractError, Method, SaliencyResult, map_summary
from workers.saliency import get as get_method
from workers.spec import PIPELINE_VERSION, ResolvedSpec
from workers.startup import start_numba

ARTIFACTS = ("saliency.glb", "saliency.npz", "report.json")
ANIMATION_ARTIFACTS = ("saliency.glb", "animation.glb", "saliency.npz", "report.json")

# Share of the progress bar each stage gets; methods share the remainder equally.
_LOAD, _REPAIR, _EXPORT, _LODS, _SEGMENT = 0.05, 0.05, 0.05, 0.35, 0.05
_SMOOTH, _SAMPLE = 0.05, 0.05


@dataclass
class PipelineResult:
    stats: dict
    timings: dict[str, float] = field(default_factory=dict)
    artifacts: list[str] = field(default_factory=list)


def run_pipeline(
    input_path: str | Path,
    input_format: str,
    spec: ResolvedSpec,
    out_dir: str | Path,
    progress: Progress = null_progress,
    resources: str | Path | None = None,
) -> PipelineResult:
    """Compute every requested saliency map of one mesh or animation and write the
    artifacts.

    Artifacts: ``saliency.glb`` (the input, or frame 0, with its visuals, coloured by
    ``color_by``), ``saliency.npz`` (``<method>``: one value per input vertex; in an
    animation job an animated method's is frames × vertices, with ``<method>_aggregate``
    beside it), ``report.json``, ``salient_points.json`` when a method selected points;
    an animation job adds ``animation.glb`` (every frame, morph targets + weights
    animation); with ``lods``: ``lod<N>.glb`` and ``lods.glb``, or for an animation
    ``lod<N>_animation.glb`` (one face list for every frame); with ``thumbnail``: the
    thumbnails.

    A scan integration job (``spec.integrate``) is
    :func:`workers.pipeline_scans.run_integration`'s.

    ``resources`` is the folder an OBJ's material library and textures are read
    from (the command line's; see :func:`workers.mesh.load.load_mesh`).

    Raises :class:`workers.mesh.errors.MeshError` for input that cannot be used; the
    message says what is wrong with it.
    """
    if spec.integrate is not None:  # registered scans in, one point set out
        from workers.pipeline_scans import run_integration

        stats, timings, artifacts = run_integration(input_path, input_format, spec, out_dir,
                                                    progress)
        return PipelineResult(stats=stats, timings=timings, artifacts=artifacts)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timer = StageTimer()
    chosen: dict[str, Method] = {name: get_method(name) for name in spec.methods}
    animation = input_format == "zip" or any(m.animated for m in chosen.values())

    start_numba(timer, progress)
    progress(0.0, "load")
    with timer.stage("load"):
        if animation:
            from workers.animation.frames import load_animation

            # The first method that samples frames says how a glTF animation is sampled
            # (else load_animation's defaults).
            sampling = next((spec.params(n) for n, m in chosen.items() if m.samples_frames),
                            None)
            anim = load_animation(input_path, input_format, **(
                {"fps": sampling.fps, "keyframes": sampling.keyframes,
                 "max_frames": sampling.max_frames} if sampling else {}))
            base, load_notes = anim.base, anim.notes
        else:
            loaded = load_mesh(input_path, input_format, resources)
            anim, base, load_notes = None, loaded.input, loaded.notes
    progress(_LOAD, "repair")
    with timer.stage("repair"):
        surface = prepare_surface(base)
        if any(m.renders_colours for m in chosen.values()):
            _colour_surface(base, surface)
        if anim is not None:
            rep = _representatives(anim, surface)
            frames_s = anim.frames[:, rep]
            colours_s = anim.colours[rep] if anim.colours is not None else None
            faces_s = np.asarray(surface.mesh.faces, dtype=np.int64)
    n_surface = len(surface.mesh.vertices)
    stats = {
        "input_vertices": int(len(base.vertices)),
        "input_faces": int(len(base.faces)),
        "surface_vertices": int(n_surface),
        "surface_faces": int(len(surface.mesh.faces)),
        **({"frames": int(len(anim.frames)), "animation_source": anim.source} if anim else {}),
        "bbox_diagonal": float(np.linalg.norm(np.ptp(surface.mesh.vertices, axis=0))),
        **surface.stats,
        "load_notes": load_notes,
        # (An animation job's stats have never listed the threads; kept as they were.)
        **({} if anim else {"threads": job_threads()}),
    }

    results: dict[str, SaliencyResult] = {}
    on_surface: dict[str, np.ndarray] = {}
    salient: dict = {}  # method → its salient points, for the methods that select points
    start = _LOAD + _REPAIR
    lod_share = _LODS if spec.lods else 0.0
    stage_shares = {name: share for name, share, option in
                    (("smooth", _SMOOTH, spec.smooth), ("sample", _SAMPLE, spec.sample))
                    if option is not None}
    processing_share = sum(stage_shares.values())
    segment_share = _SEGMENT if spec.segment else 0.0
    share = (1.0 - start - _EXPORT - lod_share - processing_share - segment_share) / len(
        spec.methods)
    for i, (name, method) in enumerate(chosen.items()):
        lo, hi = start + i * share, start + (i + 1) * share
        progress(lo, name)
        sub = scaled(progress, lo, hi, prefix=f"{name}: ")
        with timer.stage(name):
            if method.animated:
                result = method.compute_animation(frames_s, faces_s, colours_s,
                                                  spec.params(name), sub)
            elif spec.segment is not None and spec.segment.saliency == name:
                # The same values as compute, with the per-scale maps the MRF needs.
                result = method.compute_scales(surface.mesh, spec.params(name), sub)
            else:
                result = method.compute(surface.mesh, spec.params(name), sub)
        on_surface[name] = np.clip(_checked_values(name, result, n_surface), 0.0, 1.0)
        results[name] = result
        # Salient points go to salient_points.json and to the `preserve` simplifier.
        if result.salient_points is not None:
            salient[name] = result.salient_points
    # Back to the input's own vertex order (seam-split vertices share a value).
    to_s = surface.to_surface
    saliency = {name: v[to_s] for name, v in on_surface.items()}

    artifacts = list(ANIMATION_ARTIFACTS if anim else ARTIFACTS)
    segmentation = None
    if spec.segment is not None:
        progress(1.0 - _EXPORT - lod_share - processing_share - segment_share, "segmentation")
        with timer.stage("segmentation"):
            segmentation = write_segmentation(base, surface, results[spec.segment.saliency],
                                              spec, out)
        artifacts += ["segments.npz", "segmentation.glb"]
    processing = _run_processing(base, surface, on_surface, saliency, spec, out, timer,
                                 progress, 1.0 - _EXPORT - lod_share - processing_share,
                                 stage_shares)
    for entry in processing.values():
        artifacts += entry.pop("artifacts")
    progress(1.0 - _EXPORT - lod_share, "export")
    with timer.stage("export"):
        # A segment job's mask rides along as one more attribute, so that the demo's
        # "Colour by" can show it on the same model (_SALIENCY_SALIENT_REGIONS, 0 / 1).
        shown = saliency if segmentation is None else {
            **saliency, "salient_regions": segmentation.pop("_mask").astype(np.float64)}
        export_saliency_glb(base, shown, spec.color_by, spec.colormap, out / "saliency.glb")
        if anim is not None:
            _write_animation_glb(anim, saliency[spec.color_by], spec, out / "animation.glb")
        arrays: dict[str, np.ndarray] = {}
        for name, v in saliency.items():
            per_frame = results[name].per_frame
            if per_frame is None:
                arrays[name] = v
            else:  # frames × input vertices, and the aggregate beside it
                arrays[name] = per_frame[:, to_s]
                arrays[f"{name}_aggregate"] = v
        export_npz(arrays, out / "saliency.npz")
        if salient:
            write_salient_points(salient, to_s, out / "salient_points.json")
            artifacts.append("salient_points.json")

    # One BVH of the surface for the LODs' render error and the thumbnails, when the
    # input is its own welded surface (no seams, nothing repaired).
    shared = _SharedRenderer(base, surface) if anim is None else _SharedRenderer(None, None)
    lod_reports: list[dict] = []
    if spec.lods:
        lods_progress = scaled(progress, 1.0 - _EXPORT - lod_share, 1.0 - _EXPORT / 2,
                               prefix="lods: ")
        if anim is not None:
            lod_reports = build_animated_lods(frames_s, faces_s, on_surface, spec, out, timer,
                                              anim, lods_progress)
            artifacts += [f"lod{i}_animation.glb" for i in range(1, len(lod_reports) + 1)]
        else:
            lod_reports = build_lods(base, surface, on_surface, spec, out, timer,
                                     lods_progress, salient, renderer=lambda: shared.get("y"))
            artifacts += [f"lod{i}.glb" for i in range(1, len(lod_reports) + 1)] + ["lods.glb"]
        stats["lods"] = lod_reports

    thumbnail = None
    if spec.thumbnail is not None:
        # An animation's is frame 0 from the view that shows the most of color_by's map.
        progress(1.0 - _EXPORT / 2, "thumbnail")
        with timer.stage("thumbnail"):
            thumbnail = write_thumbnails(base, saliency[spec.color_by], spec, out,
                                         shared.get(spec.thumbnail.up))
        artifacts += list(thumbnail["files"])

    report = {
        "pipeline_version": PIPELINE_VERSION,
        "input": {"path": Path(input_path).name, "format": input_format,
                  **({"frames": anim.names if len(anim.names) <= 2000 else len(anim.names)}
                     if anim else {})},
        "spec": spec.model_dump(mode="json", exclude={"callback"}),  # not the job's output
        "stats": stats,
        "saliency": {
            name: {
                # (An animation job's are of the welded surface's vertices, a static
                # job's of the input's, as they have always been.)
                **map_summary(on_surface[name] if anim else saliency[name]),
                "reference": chosen[name].reference,
                **results[name].notes,
                **({"computed_on": "frame 0"} if anim and not chosen[name].animated else {}),
            }
            for name in chosen
        },
        "lods": lod_reports,
        **{("smoothing" if name == "smooth" else "sampling"): entry
           for name, entry in processing.items()},
        **({"segmentation": segmentation} if segmentation is not None else {}),
        "thumbnail": thumbnail,
        "timings_s": timer.timings,
        "host": {"python": platform.python_version(), "numpy": np.__version__},
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    progress(1.0, "done")
    return PipelineResult(stats=stats, timings=timer.timings, artifacts=artifacts)


def _run_processing(base, surface, on_surface, saliency, spec: ResolvedSpec, out: Path,
                    timer: StageTimer, progress: Progress, start: float,
                    shares: dict[str, float]) -> dict[str, dict]:
    """The ``smooth`` and ``sample`` stages that the spec asks for, in that order, each
    on its share of the progress bar from ``start``; their report entries, each with the
    ``artifacts`` it wrote. Sampling input that cannot be sampled fails the job."""
    from workers.pipeline_processing import (
        SAMPLE_ARTIFACTS,
        SMOOTH_ARTIFACTS,
        write_samples,
        write_smoothed,
    )

    entries: dict[str, dict] = {}
    at = start
    for name, part in shares.items():
        progress(at, name)
        sub = scaled(progress, at, at + part, prefix=f"{name}: ")
        with timer.stage(name):
            if name == "smooth":
                entry = write_smoothed(base, surface, on_surface, saliency, spec, out, sub)
                entry["artifacts"] = list(SMOOTH_ARTIFACTS)
            else:
                try:
                    entry = write_samples(surface, on_surface, spec, out, sub)
                except ValueError as exc:
                    raise MeshError("degenerate_mesh", str(exc)) from None
                entry["artifacts"] = list(SAMPLE_ARTIFACTS)
        entries[name] = entry
        at += part
    return entries


def write_segmentation(base, surface, result: SaliencyResult, spec: ResolvedSpec,
                       out: Path) -> dict:
    """Salient-region segmentation (002 Sec. 5.2) of the surface from ``result``'s
    per-scale maps: ``segments.npz`` (``labels``: int32, 0 non-salient, s the scale of
    a salient vertex, −1 unreferenced; ``salient``: bool; input vertex order),
    ``segmentation.glb`` (the input coloured salient / non-salient, ``_SEGMENT`` the
    label); returns the statistics report.json lists under ``segmentation``, and under
    ``_mask`` the input-order salient mask (for saliency.glb; popped before the report)."""
    from workers.mesh.export import export_segmentation_glb
    from workers.segmentation import mrf
    from workers.segmentation.regions import region_statistics

    chosen = spec.segment
    v = np.asarray(surface.mesh.vertices, dtype=np.float64)
    f = np.asarray(surface.mesh.faces, dtype=np.int64)
    scales = np.asarray(result.scales, dtype=np.float64)
    if scales.ndim != 2 or scales.shape[1] != len(v) or not np.all(np.isfinite(scales)):
        raise ContractError(f"method {chosen.saliency} returned per-scale maps of shape "
                            f"{scales.shape} (or non-finite), expected (scales, {len(v)})")
    seg = mrf.segment(v, f, scales,
                      mrf.Params(beta=chosen.beta, level=chosen.level))
    stats = region_statistics(seg.salient, np.asarray(result.values, dtype=np.float64), v, f)
    to_s = surface.to_surface
    labels, salient = seg.labels[to_s], seg.salient[to_s]
    export_arrays_npz({"labels": labels.astype(np.int32), "salient": salient},
                      out / "segments.npz")
    export_segmentation_glb(base, labels, salient, out / "segmentation.glb",
                            extras={"segmentation": {"saliency": chosen.saliency}})
    counts = np.bincount(seg.labels[seg.labels >= 0], minlength=len(result.scales) + 1)
    return {"saliency": chosen.saliency, "beta": chosen.beta, "level": chosen.level,
            "label_counts": [int(c) for c in counts], "cycles": seg.cycles,
            "energy": seg.energy, **stats, "_mask": salient}


def _checked_values(name: str, result: SaliencyResult, n: int) -> np.ndarray:
    """``result.values`` as float64, after the contract's checks: one finite value per
    surface vertex (and, for an animated method, per frame and vertex). A method that
    breaks them has a bug, so the job fails as an internal error."""
    values = np.asarray(result.values, dtype=np.float64)
    if values.shape != (n,):
        raise ContractError(f"method {name} returned shape {values.shape}, expected ({n},)")
    if not np.all(np.isfinite(values)):
        raise ContractError(f"method {name} returned non-finite saliency values")
    if result.per_frame is not None:
        frames = np.asarray(result.per_frame)
        if frames.ndim != 2 or frames.shape[1] != n:
            raise ContractError(f"method {name} returned per-frame maps of shape "
                                f"{frames.shape}, expected (frames, {n})")
        if not np.all(np.isfinite(frames)):
            raise ContractError(f"method {name} returned non-finite per-frame saliency values")
    return values


def _write_animation_glb(anim, colour_values: np.ndarray, spec: ResolvedSpec, path: Path) -> None:
    """``animation.glb``: every frame as morph targets, coloured by ``color_by``'s map."""
    from workers.animation.export import export_animation_glb
    from workers.animation.frames import DEFAULT_FPS

    export_animation_glb(anim.frames, anim.faces, colour_values, path, colormap=spec.colormap,
           times=anim.times, fps=DEFAULT_FPS, method=spec.color_by,
           target_names=anim.names[1:],
           extras={"frames": anim.names if len(anim.names) <= 2000 else None})


def _representatives(anim, surface) -> np.ndarray:
    """For each surface vertex, the first input vertex welded into it (frame 0)."""
    n_in = len(anim.base.vertices)
    to_s = surface.to_surface
    exact = np.all(np.asarray(anim.base.vertices) == np.asarray(surface.mesh.vertices)[to_s],
                   axis=1)
    rep = np.full(len(surface.mesh.vertices), -1, dtype=np.int64)
    idx = np.flatnonzero(exact)[::-1]
    rep[to_s[idx]] = idx  # the lowest index wins (assigned last)
    missing = rep < 0
    if missing.any():  # not expected: every surface vertex is some input vertex
        rep[missing] = np.searchsorted(to_s, np.flatnonzero(missing)).clip(0, n_in - 1)
    return rep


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
    # The sampling stage's elimination kernels (numba), loaded once here, not per job.
    from workers.processing.sampling import sample_surface

    sample_surface(mesh.vertices, mesh.faces, np.ones(len(mesh.vertices)), 50)


class _SharedRenderer:
    """A :class:`workers.render.Renderer` of the welded surface, built on first use,
    for the input as well when the two are the same mesh (same vertices in the same
    order, same faces); ``get(up)`` gives it with that up axis, or None when the input
    differs from its surface."""

    def __init__(self, base, surface):
        self.same = (
            base is not None
            and len(base.vertices) == len(surface.mesh.vertices)
            and len(base.faces) == len(surface.mesh.faces)
            and np.array_equal(surface.to_surface, np.arange(len(base.vertices)))
            and np.array_equal(np.asarray(base.faces), np.asarray(surface.mesh.faces))
            and np.array_equal(np.asarray(base.vertices), np.asarray(surface.mesh.vertices))
        )
        self.surface = surface
        self.renderer = None

    def get(self, up: str):
        if not self.same:
            return None
        if self.renderer is None:
            from workers.render import Renderer

            self.renderer = Renderer(self.surface.mesh, welded=True)
        if self.renderer.up == up:
            return self.renderer
        import copy

        other = copy.copy(self.renderer)  # the same BVH and caches, another up axis
        other.up = up
        return other


def write_thumbnails(mesh, saliency: np.ndarray, spec: ResolvedSpec, out: Path,
                     renderer=None) -> dict:
    """``thumbnail.png`` and ``thumbnail_saliency.png`` from the best view of the map
    (``renderer``: an existing one of ``mesh``, else one is built)."""
    from workers.render import Renderer, thumbnails

    shape = spec.thumbnail
    view, files = thumbnails(
        mesh, saliency, shape.width, shape.height, spec.colormap,
        renderer if renderer is not None else Renderer(mesh, up=shape.up),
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
    kind = vis.kind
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


__all__ = ["run_pipeline", "PipelineResult", "MeshError", "ARTIFACTS", "ANIMATION_ARTIFACTS"]
