"""Learned saliency: per-vertex fixation density predicted from geometric features.

A model trained on human eye fixations (the VR eye-tracking set of A. Fandos, 2022:
17 meshes and 26 point sets seen by 32 people) by ``salience train-saliency``. The
method is the same kind of object as the visual-attention paper's SVM (000, Sec. 3.4)
— a model fitted to human interest — but fitted on whole-mesh features instead of
conspicuity maps:

    features (:mod:`.learned_features`) → gradient-boosted trees (:mod:`.learned_model`,
    fitted to standardised √time and turned back into time) → per-vertex values,
    min–max normalised to [0, 1].

Orientation matters: people look at the top and the front of an object. ``up`` and
``front`` say where they are (default +Y and +Z, glTF's convention and the data's);
a mesh uploaded lying on its side with the default axes gets the saliency of an
object whose "top" is its side (``benchmarks/fidelity.py`` scores that case).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from workers.geometry.normalisation import minmax_normalise
from workers.geometry.proxy import build_proxy, map_to_full
from workers.progress import Progress, null_progress
from workers.saliency import Method, SaliencyResult, referenced_surface, register
from workers.saliency.learned_features import FEATURE_NAMES, axes_rotation, vertex_features
from workers.saliency.learned_model import ModelError, TreeModel, load_model

#: The model committed with the package (trained by ``salience train-saliency``).
SHIPPED_MODEL = Path(__file__).with_name("models") / "learned-v1.npz"
#: Environment variable naming another model file (see :func:`workers.config.saliency_model_path`).
MODEL_ENV = "SALIENCE_SALIENCY_MODEL"


class Params(BaseModel):
    """Parameters of ``learned`` saliency (no paper defaults: the data's convention)."""

    model_config = ConfigDict(extra="forbid")

    up: tuple[float, float, float] = Field(
        (0.0, 1.0, 0.0), description="the object's up direction in mesh coordinates "
        "(default +Y, glTF's convention and the training data's)")
    front: tuple[float, float, float] = Field(
        (0.0, 0.0, 1.0), description="the direction the object's front faces (default +Z); "
        "made orthogonal to up")
    proxy_vertices: int = Field(
        20_000, ge=1_000, le=2_000_000,
        description="meshes with more vertices are analysed on a QEM proxy of about this "
        "many vertices and the map is transferred back (the training meshes have ~20K)")

    @field_validator("front")
    @classmethod
    def _not_parallel(cls, front, info):
        up = info.data.get("up")
        if up is not None:
            try:
                axes_rotation(up, front)
            except ValueError as exc:
                raise ValueError(f"up/front: {exc}") from None
        return front

    @field_validator("up")
    @classmethod
    def _non_zero(cls, up):
        if not np.linalg.norm(np.asarray(up, dtype=float)) > 0:
            raise ValueError("up must be a non-zero vector")
        return up


_cache: dict[tuple[str, float, int], TreeModel] = {}
_lock = threading.Lock()


def model_path() -> Path:
    """The model a job uses: ``SALIENCE_SALIENCY_MODEL`` when set, else the shipped one."""
    from workers.config import saliency_model_path

    return saliency_model_path() or SHIPPED_MODEL


def current_model() -> TreeModel:
    """The model at :func:`model_path`, loaded once per file version.

    Raises
    ------
    workers.mesh.errors.MeshError
        ``saliency_model`` when the file is missing, unreadable or for other features
        (a failed job; the worker goes on).
    """
    from workers.mesh.errors import MeshError

    path = model_path()
    try:
        stat = path.stat()
        key = (str(path), stat.st_mtime, stat.st_size)
    except OSError:
        key = (str(path), 0.0, -1)
    with _lock:
        if key not in _cache:
            try:
                _cache.clear()
                _cache[key] = load_model(path, FEATURE_NAMES)
            except ModelError as exc:
                where = f"{MODEL_ENV}={path}" if path != SHIPPED_MODEL else "the shipped model"
                raise MeshError("saliency_model", f"learned: {where}: {exc}") from None
        return _cache[key]


def predict(vertices: NDArray, faces: NDArray, params: Params, model: TreeModel) -> NDArray:
    """Raw model output on a surface whose vertices are all referenced (no proxy)."""
    return model.predict(vertex_features(vertices, faces, params.up, params.front))


def compute(
    mesh: trimesh.Trimesh, params: Params, progress: Progress = null_progress,
    model: TreeModel | None = None,
) -> SaliencyResult:
    """Predicted fixation density of every vertex, min–max normalised to [0, 1]
    (``SaliencyResult.values``).

    Meshes above ``proxy_vertices`` run on a QEM proxy (:func:`build_proxy`) and the
    map goes back by nearest proxy vertex plus two umbrella smoothing steps
    (:func:`map_to_full`). Unreferenced vertices get 0. ``model`` (library use,
    benchmarks) overrides the configured model.
    """
    progress(0.0, "validate")
    surface = referenced_surface(mesh, "learned")
    model = model or current_model()
    progress(0.05, "proxy")
    proxy = build_proxy(surface.vertices, surface.faces, params.proxy_vertices)
    progress(0.2, "features")
    raw = predict(proxy.vertices, proxy.faces, params, model)
    progress(0.9, "map back")
    full = map_to_full(proxy, raw, surface.faces, smoothing_iterations=2)
    progress(1.0, "done")
    return SaliencyResult(surface.scatter(minmax_normalise(full)))


METHOD = register(
    Method(
        name="learned",
        params=Params,
        compute=compute,
        oriented=True,
        title="Learned from human eye fixations (gradient-boosted trees)",
        reference="Trained on A. Fandos, Deep learning models for 3D mesh saliency "
        "prediction, MSc thesis, Univ. Zaragoza 2022 (VR eye-tracking data)",
    )
)

__all__ = ["MODEL_ENV", "Params", "SHIPPED_MODEL", "compute", "current_model", "model_path",
           "predict"]
