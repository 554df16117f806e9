"""The job pipeline's LOD stage: cascaded levels of the welded surface, and their reports.

:func:`build_lods` simplifies a static job's surface with the requested simplifier
(``lod<N>.glb`` and ``lods.glb``); :func:`build_animated_lods` simplifies every frame
of an animation with one face list (``lod<N>_animation.glb``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from workers.animation.export import export_animation_glb
from workers.mesh.errors import MeshError
from workers.mesh.export import export_saliency_glb
from workers.mesh.lods import combine_lods
from workers.progress import Progress, StageTimer, scaled
from workers.spec import LodTooLarge, ResolvedSpec

if TYPE_CHECKING:
    from workers.render import Renderer

#: At most this many frames (evenly spaced) are measured for each LOD's error report.
ERROR_FRAMES = 12


def lod_targets(spec: ResolvedSpec, surface_faces: int) -> list[int]:
    """Face counts of the requested levels of the welded surface
    (:meth:`ResolvedSpec.lod_targets`); a level too large fails the job
    (``lod_too_large``)."""
    try:
        return spec.lod_targets(surface_faces)
    except LodTooLarge as exc:
        raise MeshError(exc.code, exc.message) from None


def build_lods(
    input_mesh,
    surface,
    on_surface: dict[str, np.ndarray],
    spec: ResolvedSpec,
    out: Path,
    timer: StageTimer,
    progress: Progress,
    salient: dict | None = None,
    renderer: Callable[[], Renderer | None] | None = None,
) -> list[dict]:
    """Cascaded LODs of the welded surface, one GLB each plus ``lods.glb`` (MSFT_lod).

    ``renderer``: called (inside the ``lod_render_error`` stage, whose time then
    includes building it) for a :class:`workers.render.Renderer` of ``surface.mesh``
    to reuse, or None; its BVH is built once per job and shared with the thumbnails.

    When the driving method selected salient points (``salient``) and the simplifier
    takes points (``Simplifier.takes_points``, ``preserve``) whose ``points`` the spec
    left unset, those vertex ids are passed in: ``preserve`` then locks them (and
    000 Eq. 10's rings) instead of picking local maxima of the map.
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
    simplifier_params = spec.simplifier_params()
    points = (salient or {}).get(chosen.saliency)
    if points is not None and simplifier.takes_points and simplifier_params.points is None:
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
        shared = renderer() if renderer is not None else None
        renderer = shared if shared is not None else Renderer(surface.mesh, welded=True)
        image_error = ImageError(
            surface.mesh, comparison_views(renderer, driver), renderer=renderer
        )
    with timer.stage("lod_export"):
        for i, level in enumerate(levels, start=1):
            progress(0.7 + 0.3 * (i - 1) / len(levels), f"LOD {i}")
            mesh, carried = transfer_attributes(input_mesh, surface.to_surface, level)
            # Every method's map follows its vertices' lineage; the driving map is the
            # one the simplifier carried through its collapses.
            # An output with the level's own vertices (nothing split at seams) maps
            # onto itself without a k-d tree.
            same = (len(mesh.vertices) == len(level.vertices)
                    and np.array_equal(np.asarray(mesh.vertices), level.vertices))
            to_level = (np.arange(len(level.vertices)) if same
                        else nearest_vertices(level.vertices, mesh.vertices))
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


def lod_frame_errors(frames: np.ndarray, faces: np.ndarray, lod_frames: np.ndarray,
                     lod_faces: np.ndarray, max_frames: int = ERROR_FRAMES,
                     samples: int | None = None) -> dict:
    """Symmetric Hausdorff (÷ each frame's diagonal) at up to ``max_frames`` frames."""
    from workers.metrics import hausdorff

    pick = np.unique(np.round(np.linspace(0, len(frames) - 1,
                                          min(max_frames, len(frames)))).astype(int))
    worst, means, rms = [], [], []
    for f in pick:
        a = trimesh.Trimesh(frames[f], faces, process=False)
        b = trimesh.Trimesh(lod_frames[f], lod_faces, process=False)
        h = hausdorff(a, b, samples=samples)["symmetric"]
        worst.append(h["max"])
        means.append(h["mean"])
        rms.append(h["rms"])
    worst_a = np.asarray(worst)
    return {
        "frames_measured": [int(x) for x in pick],
        "hausdorff_worst_frame": {"max": float(worst_a.max()), "frame": int(pick[worst_a.argmax()]),
                                  "mean": float(np.max(means))},
        "hausdorff_mean_over_frames": {"max": float(worst_a.mean()), "mean": float(np.mean(means)),
                                       "rms": float(np.mean(rms))},
    }


def build_animated_lods(frames_s, faces_s, on_surface, spec, out, timer, anim,
                        progress) -> list[dict]:
    """Cascaded LODs of every frame with one face list (``lod<N>_animation.glb``):
    :func:`workers.simplify.animated.consistent_lods` driven by the aggregate map."""
    from workers.simplify.animated import consistent_lods

    chosen = spec.simplifier
    driver = on_surface[chosen.saliency]
    targets = lod_targets(spec, len(faces_s))
    params = chosen.params or {}
    with timer.stage("simplify"):
        levels = consistent_lods(frames_s, faces_s, driver, targets,
                                 alpha=float(params.get("alpha", 0.5)),
                                 mu=float(params.get("mu", 1e-4)),
                                 progress=scaled(progress, 0.0, 0.6))
    reports = []
    with timer.stage("lod_export"):
        for i, level in enumerate(levels, start=1):
            progress(0.6 + 0.4 * (i - 1) / len(levels), f"LOD {i}")
            export_animation_glb(level.frames, level.faces, level.saliency,
                                 out / f"lod{i}_animation.glb", colormap=spec.colormap,
                                 times=anim.times, method=chosen.saliency,
                                 target_names=anim.names[1:])
            errors = lod_frame_errors(frames_s, faces_s, level.frames, level.faces)
            reports.append({
                "level": i, "target_faces": targets[i - 1], "faces": int(len(level.faces)),
                "vertices": int(level.frames.shape[1]), "frames": int(len(level.frames)),
                "simplifier": "consistent (quadrics summed over frames, 001 Eq. 7 key)",
                "saliency": chosen.saliency, "placement_fallbacks": int(level.fallbacks),
                **errors,
            })
    return reports
