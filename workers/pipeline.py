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

from workers.mesh.errors import MeshError
from workers.mesh.export import export_npz, export_saliency_glb
from workers.mesh.load import load_mesh
from workers.mesh.repair import prepare_surface
from workers.progress import Progress, null_progress, scaled
from workers.saliency import methods
from workers.spec import PIPELINE_VERSION, ResolvedSpec

ARTIFACTS = ("saliency.glb", "saliency.npz", "report.json")

# Share of the progress bar each stage gets; methods share the remainder equally.
_LOAD, _REPAIR, _EXPORT = 0.05, 0.05, 0.05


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

    saliency: dict[str, np.ndarray] = {}
    start = _LOAD + _REPAIR
    share = (1.0 - start - _EXPORT) / len(spec.methods)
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
        # Back to the input's own vertex order (seam-split vertices share a value).
        saliency[name] = np.clip(values, 0.0, 1.0)[surface.to_surface]

    progress(1.0 - _EXPORT, "export")
    with timer.stage("export"):
        export_saliency_glb(
            loaded.input, saliency, spec.color_by, spec.colormap, out / "saliency.glb"
        )
        export_npz(saliency, out / "saliency.npz")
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
            "timings_s": timer.timings,
            "host": {"python": platform.python_version(), "numpy": np.__version__},
        }
        (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    progress(1.0, "done")
    return PipelineResult(stats=stats, timings=timer.timings, artifacts=list(ARTIFACTS))


__all__ = ["run_pipeline", "PipelineResult", "MeshError", "ARTIFACTS"]
