"""Saliency methods: one module per paper, one registry.

The contract
------------
A method module exposes a pydantic ``Params`` model whose defaults are the paper's
values and ``compute(mesh, params, progress) -> SaliencyResult``: ``values`` holds
one float per vertex of ``mesh`` (the welded surface the pipeline hands it),
normalised to [0, 1]; a method that selects salient points returns them as
``salient_points`` (they go to ``salient_points.json`` and to the ``preserve``
simplifier); ``notes`` are JSON-ready facts about the run that the job's
``report.json`` lists under the method.

It registers a :class:`Method` here with :func:`register`, declaring what the job
pipeline must do for it (nothing is probed on ``Params``):

- ``compute_animation`` (makes ``animated`` true): the method reads every frame.
  ``compute_animation(frames, faces, colours, params, progress) -> SaliencyResult``
  gets the frames (F × n × 3) of the welded surface, its faces and per-vertex RGB in
  [0, 1] (or None); ``values`` is the per-vertex aggregate over frames and
  ``per_frame`` (F × n) the map of each frame. ``compute`` stays the one-frame case.
- ``renders_colours``: the method renders the mesh in its own colours, so the
  pipeline gives the welded surface the input's colours (vertex colours).
- ``samples_frames``: its ``Params`` carry ``fps``, ``keyframes`` and ``max_frames``,
  which say how an animated glTF is sampled into frames.
- ``oriented``: the map depends on which way is up (its ``Params`` carry ``up``).
- ``compute_scales`` (multi-scale methods): ``compute_scales(mesh, params, progress)
  -> SaliencyResult`` returns the same ``values`` as ``compute`` plus ``scales``
  (S × n: the per-scale maps whose sum is the map before its final transform). The
  salient-region segmentation (``workers.segmentation``) needs them; ``compute``
  stays the cheap path for every other job.

``GET /v1/methods`` and the CLI are generated from :data:`REGISTRY`; nothing else
lists methods by hand.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel

from workers.progress import Progress
from workers.registry import Registry


class ContractError(RuntimeError):
    """A method broke the contract of :class:`Method` (a result of the wrong shape,
    non-finite values): a bug, so the job fails as ``internal_error``, but with this
    message (it names the method and what was wrong, nothing of the server)."""


class SalientPointSet(Protocol):
    """Salient points a method selected (visual_attention's ``SalientPoints``)."""

    #: Vertex ids of the mesh the method ran on.
    vertices: np.ndarray

    def to_json(self, to_input: np.ndarray | None = None) -> dict:
        """JSON-ready body; ``to_input`` (input vertex → surface vertex) adds input ids."""
        ...


@dataclass(frozen=True)
class SaliencyResult:
    """What a method's ``compute`` returns (see the module docstring).

    Attributes
    ----------
    values : (n,) float64
        Per-vertex saliency in [0, 1] (for an animated method: the aggregate).
    salient_points : SalientPointSet or None
        Points the method selected, if it selects any.
    notes : dict
        JSON-ready facts for ``report.json`` (e.g. which features were used).
    per_frame : (F, n) array or None
        An animated method's map of every frame.
    scales : (S, n) array or None
        A multi-scale method's per-scale maps (from ``compute_scales`` only).
    """

    values: np.ndarray
    salient_points: SalientPointSet | None = None
    notes: dict[str, Any] = field(default_factory=dict)
    per_frame: np.ndarray | None = None
    scales: np.ndarray | None = None


@dataclass(frozen=True)
class Method:
    """A registry entry: the method's parameters, entry points and capabilities."""

    name: str
    params: type[BaseModel]
    compute: Callable[..., SaliencyResult]
    title: str
    reference: str
    compute_animation: Callable[..., SaliencyResult] | None = None
    renders_colours: bool = False
    samples_frames: bool = False
    oriented: bool = False
    compute_scales: Callable[..., SaliencyResult] | None = None

    @property
    def animated(self) -> bool:
        """Whether the method reads every frame of an animation."""
        return self.compute_animation is not None


# Modules imported on first use of the registry; each calls register() at import time.
_registry: Registry[Method] = Registry("saliency method", "methods",
                                      ("workers.saliency.lee2005",
                                       "workers.saliency.local_global",
                                       "workers.saliency.global_rarity",
                                       "workers.saliency.animated",
                                       "workers.saliency.spectral",
                                       "workers.saliency.visual_attention",
                                       "workers.saliency.learned"))
REGISTRY = _registry.entries
register = _registry.register
methods = _registry.all
get = _registry.get
find = _registry.find


def map_summary(values: np.ndarray) -> dict:
    """A map's min, max, mean and 95th percentile, as ``report.json`` lists them."""
    return {"min": float(values.min()), "max": float(values.max()),
            "mean": float(values.mean()), "p95": float(np.percentile(values, 95))}


def surface_arrays(mesh, method: str) -> tuple[np.ndarray, np.ndarray]:
    """``mesh``'s vertices (float64) and triangles (int64), or a coded error saying why
    the method cannot run on it.

    The pipeline hands methods a repaired surface, so these only fire for direct
    library use; every method checks the same things the same way.

    Raises
    ------
    workers.mesh.errors.MeshError
        ``empty_mesh``, ``no_faces``, ``degenerate_mesh`` (not triangles),
        ``bad_face_index`` or ``non_finite``; the message names the method.
    """
    from workers.mesh.errors import MeshError

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise MeshError("empty_mesh", f"{method}: the mesh has no vertices")
    if faces.size == 0:
        raise MeshError("no_faces", f"{method}: the mesh has no faces; saliency needs a "
                        "triangulated surface")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError("degenerate_mesh",
                        f"{method}: faces must be triangles, got shape {faces.shape}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("bad_face_index", f"{method}: faces reference vertices that do not exist")
    if not np.all(np.isfinite(vertices)):
        raise MeshError("non_finite", f"{method}: the mesh has NaN or infinite vertex coordinates")
    return vertices, faces


@dataclass(frozen=True)
class ReferencedSurface:
    """The part of a mesh that faces reference, and the way back to all its vertices.

    Methods run on ``vertices``/``faces`` (unreferenced vertices carry no surface: as
    sources they would only pull averages towards 0) and return :meth:`scatter` of
    their result, so unreferenced vertices get 0.
    """

    vertices: np.ndarray
    faces: np.ndarray
    used: np.ndarray
    diagonal: float

    def scatter(self, values: np.ndarray) -> np.ndarray:
        out = np.zeros(len(self.used))
        out[self.used] = values
        return out


def referenced_surface(mesh, method: str) -> ReferencedSurface:
    """:func:`surface_arrays`, restricted to referenced vertices (faces renumbered).

    Raises
    ------
    workers.mesh.errors.MeshError
        As :func:`surface_arrays`, and ``degenerate_mesh`` when every referenced
        vertex is at one point.
    """
    from workers.geometry.measures import bounding_box_diagonal
    from workers.mesh.errors import MeshError

    vertices, faces = surface_arrays(mesh, method)
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    v, f = vertices[used], remap[faces]
    diagonal = bounding_box_diagonal(v)
    if not diagonal > 0:
        raise MeshError("degenerate_mesh", f"{method}: all vertices are at one point")
    return ReferencedSurface(v, f, used, diagonal)


__all__ = ["Method", "Progress", "REGISTRY", "ReferencedSurface", "SaliencyResult",
           "SalientPointSet", "register", "methods", "get", "find", "referenced_surface",
           "surface_arrays"]
