"""Simplifiers: plain and saliency-guided QEM edge collapse, one registry.

A simplifier module exposes a pydantic ``Params`` model whose defaults are the
paper's values and a function::

    simplify(mesh, saliency, target_faces, params, progress) -> SimplifiedMesh

where ``mesh`` is the welded, cleaned surface (``process=False``; it may be open
and have several components), ``saliency`` one float per vertex in [0, 1] (None
is accepted only where ``needs_saliency`` is False) and ``target_faces`` the face
count to reach (callers convert ratios). It registers itself here with
:func:`register`; nothing else lists simplifiers by hand.

Registered: ``qem`` (fast-simplification, the baseline), ``saliency_weighted``
(Lee et al. 2005), ``blended`` (Bulbul et al. 2010, Eq. 7) and ``preserve``
(Rouhafzay and Cretu, Sec. 3.8–3.9). The last three share one collapse engine
(:mod:`workers.simplify.engine`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel

from workers.progress import Progress
from workers.registry import Registry


@dataclass
class SimplifiedMesh:
    """A simplified surface and its ties to the surface it came from.

    Attributes
    ----------
    vertices : (m, 3) float64
    faces : (k, 3) int64
    saliency : (m,) float64 in [0, 1]
        The input saliency carried to each output vertex (zeros when none was given).
    source : (m,) int64
        For each output vertex, the input vertex it descends from: the survivor of
        the collapses that merged into it.
    wedges : (k, 3) int64 or None
        Each output corner's wedge (attribute copy), when wedges were passed in.
    seams_kept : bool or None
        With wedges: whether every attribute seam was kept down to this level.
    notes : list of str
        What the simplifier did that a user should know (reported with the LOD).
    """

    vertices: np.ndarray
    faces: np.ndarray
    saliency: np.ndarray
    source: np.ndarray
    wedges: np.ndarray | None = None
    seams_kept: bool | None = None
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Simplifier:
    name: str
    params: type[BaseModel]
    simplify: Callable[..., SimplifiedMesh]
    title: str
    reference: str
    needs_saliency: bool = True
    #: Optional ``chain(mesh, saliency, targets, params, progress, *, wedges=None) ->
    #: list[SimplifiedMesh]`` building a whole cascaded LOD chain in one run, keeping
    #: attribute seams when given corner wedges; :func:`workers.simplify.lod.lod_chain`
    #: uses it when present and otherwise calls ``simplify`` level after level.
    chain: Callable[..., list[SimplifiedMesh]] | None = None
    #: Its ``Params`` has ``points`` (vertex ids to keep); a job whose driving method
    #: selected salient points fills it in when the spec left it unset.
    takes_points: bool = False


# Modules imported on first use of the registry; each calls register() at import time.
_registry: Registry[Simplifier] = Registry(
    "simplifier", "simplifiers", ("workers.simplify.qem", "workers.simplify.guided")
)
REGISTRY = _registry.entries
register = _registry.register
simplifiers = _registry.all
get = _registry.get


__all__ = [
    "Progress",
    "REGISTRY",
    "SimplifiedMesh",
    "Simplifier",
    "get",
    "register",
    "simplifiers",
]
