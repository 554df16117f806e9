"""A scan integration job (``spec.integrate``), start to finish: load the registered
scans → validate/repair each → its multi-scale saliency and MRF segmentation (002
Sec. 5.2) → saliency-guided integration (002 Sec. 5.3) → ``integrated.ply``,
``integrated.glb`` and ``report.json``.

The input is one zip of mesh files (the door packs a multi-file upload into one, as it
does frames; :mod:`service.intake.prepare`), in natural order of their names: the first
scan is the reference frame of the result. Every scan runs through the same repair as a
mesh job (:func:`workers.mesh.repair.prepare_surface`) and the same per-scale maps as a
``segment`` job (the method's ``compute_scales``, :func:`workers.segmentation.mrf.segment`
with the job's β and τ). The integrated points carry that method's saliency, averaged
as the points are (:mod:`workers.segmentation.scans`).
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from workers import zipsafe
from workers.mesh.errors import MeshError
from workers.progress import Progress, StageTimer, null_progress, scaled
from workers.saliency import ContractError, map_summary
from workers.saliency import get as get_method
from workers.spec import PIPELINE_VERSION, ResolvedSpec
from workers.startup import start_numba

ARTIFACTS = ("integrated.ply", "integrated.glb", "report.json")

# Share of the progress bar: the scans' saliency and segmentation take the rest.
_INTEGRATE, _EXPORT = 0.15, 0.05
# Scans whose mean edge lengths differ by more than this factor get a note in the report.
_SAMPLING_SPREAD = 2.0


def run_integration(input_path: str | Path, input_format: str, spec: ResolvedSpec,
                    out_dir: str | Path, progress: Progress = null_progress
                    ) -> tuple[dict, dict[str, float], list[str]]:
    """Integrate the registered scans of ``input_path`` (a zip) and write the artifacts;
    returns the job's stats, stage timings and artifact names.

    Artifacts: ``integrated.ply`` (binary PLY points: x y z, nx ny nz, ``saliency``,
    ``salient`` 0 / 1), ``integrated.glb`` (the same points as a POINTS primitive,
    ``COLOR_0`` the saliency through the job's colour map, ``_SALIENCY_<METHOD>`` and
    ``_SALIENT``) and ``report.json`` (per scan: sizes, salient share and regions; per
    integration step: the overlap's size; the timings).

    Raises :class:`workers.mesh.errors.MeshError`: a scan that cannot be used (its
    message names the scan), fewer than two scans, or a scan that overlaps none of the
    points integrated before it (``scan_integration``).
    """
    from workers.geometry.measures import mean_edge_length
    from workers.mesh.archive import MeshArchive
    from workers.mesh.export import export_points_glb
    from workers.mesh.repair import prepare_surface
    from workers.segmentation import mrf
    from workers.segmentation import scans as integration
    from workers.segmentation.regions import region_statistics

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if input_format != "zip":
        raise MeshError("scan_integration", "scan integration needs two or more registered "
                        "scans (several files, or one zip of them); the input is one mesh")
    name = spec.segment.saliency
    method = get_method(name)
    timer = StageTimer()
    start_numba(timer, progress)
    progress(0.0, "load")
    scans, per_scan = [], []
    with MeshArchive(input_path, "scan") as archive:
        names, notes = archive.names, list(archive.notes)
        if not 2 <= len(names) <= zipsafe.MAX_SCANS:
            raise MeshError("scan_integration", "scan integration needs two to "
                            f"{zipsafe.MAX_SCANS} registered scans; the archive holds "
                            f"{len(names)}")
        share = (1.0 - _INTEGRATE - _EXPORT) / len(names)
        for k in range(len(names)):
            lo = k * share
            progress(lo, f"scan {k + 1}/{len(names)}")
            with timer.stage("load"):
                loaded = archive.load(k)
            try:
                with timer.stage("repair"):
                    surface = prepare_surface(loaded.input)
            except MeshError as exc:
                raise MeshError(exc.code, f"scan {k} ({names[k]!r}): {exc.message}") from None
            mesh = surface.mesh
            sub = scaled(progress, lo, lo + 0.8 * share, prefix=f"scan {k + 1}: {name}: ")
            with timer.stage(name):
                result = method.compute_scales(mesh, spec.params(name), sub)
            v = np.asarray(mesh.vertices, dtype=np.float64)
            f = np.asarray(mesh.faces, dtype=np.int64)
            values = np.clip(np.asarray(result.values, dtype=np.float64), 0.0, 1.0)
            scales = np.asarray(result.scales, dtype=np.float64)
            if values.shape != (len(v),) or not np.isfinite(values).all() or \
                    scales.ndim != 2 or scales.shape[1] != len(v):
                raise ContractError(f"method {name} returned maps of shapes {values.shape} / "
                                    f"{scales.shape} (or non-finite) for {len(v)} vertices")
            progress(lo + 0.8 * share, f"scan {k + 1}/{len(names)}: segmentation")
            with timer.stage("segmentation"):
                seg = mrf.segment(v, f, scales,
                                  mrf.Params(beta=spec.segment.beta, level=spec.segment.level))
            regions = region_statistics(seg.salient, values, v, f, max_listed=0)
            scans.append(integration.Scan(v, f, seg.salient, values))
            per_scan.append({
                "name": names[k],
                "mean_edge_length": float(mean_edge_length(v, f)),
                "input_vertices": int(len(loaded.input.vertices)),
                "input_faces": int(len(loaded.input.faces)),
                "surface_vertices": int(len(v)),
                "surface_faces": int(len(f)),
                "salient_share": float(seg.salient.mean()),
                "salient_regions": regions["count"],
                "salient_area_share": regions["area_share"],
                **({"load_notes": loaded.notes} if loaded.notes else {}),
            })
    edges = [s["mean_edge_length"] for s in per_scan]
    if max(edges) > _SAMPLING_SPREAD * min(edges):
        notes.append(f"the scans' mean edge lengths range from {min(edges):.4g} to "
                     f"{max(edges):.4g}: the integration uses their mean as the one sampling "
                     "resolution R (002 Sec. 5.3), so the overlap and the averaging spheres "
                     "are too wide for the finer scans and too narrow for the coarser")
    progress(1.0 - _INTEGRATE - _EXPORT, "integration")
    steps: list[dict] = []
    try:
        with timer.stage("integration"):
            merged = integration.integrate(scans, spec.integrate, steps)
    except integration.IntegrationError as exc:
        raise MeshError("scan_integration", str(exc)) from None
    progress(1.0 - _EXPORT, "export")
    with timer.stage("export"):
        integration.write_ply(merged, out / "integrated.ply")
        export_points_glb(merged.points, merged.normals, {name: merged.saliency}, name,
                          spec.colormap, out / "integrated.glb",
                          flags={"_SALIENT": merged.salient},
                          extras={"integration": {"saliency": name, "scans": names}})
    timings = timer.timings
    stats = {
        "scans": per_scan,
        "points": int(len(merged.points)),
        "salient_points": int(merged.salient.sum()),
        "bbox_diagonal": float(np.linalg.norm(np.ptp(merged.points, axis=0))),
        "load_notes": notes,
    }
    report = {
        "pipeline_version": PIPELINE_VERSION,
        "input": {"path": Path(input_path).name, "format": input_format, "scans": names},
        "spec": spec.model_dump(mode="json", exclude={"callback"}),
        "stats": stats,
        "saliency": {name: {**map_summary(merged.saliency), "reference": method.reference}},
        "integration": {"saliency": name, "params": spec.integrate.model_dump(),
                        "segment": spec.segment.model_dump(), "steps": steps},
        "lods": [],
        "thumbnail": None,
        "timings_s": timings,
        "host": {"python": platform.python_version(), "numpy": np.__version__},
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    progress(1.0, "done")
    return stats, timings, list(ARTIFACTS)
