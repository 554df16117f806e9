"""Saliency methods: one module per paper, one registry.

A method module exposes a pydantic ``Params`` model whose defaults are the paper's
values and ``compute(mesh, params, progress) -> np.ndarray`` returning one float per
vertex of ``mesh`` (the welded surface the pipeline hands it), normalised to [0, 1].
It registers itself here with :func:`register`. ``GET /v1/methods`` and the CLI are
generated from :data:`REGISTRY`; nothing else lists methods by hand.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from workers.progress import Progress


@dataclass(frozen=True)
class Method:
    name: str
    params: type[BaseModel]
    compute: Callable[..., np.ndarray]
    title: str
    reference: str
    animated: bool = False


REGISTRY: dict[str, Method] = {}

# Modules imported on first use of the registry; each calls register() at import time.
_METHOD_MODULES = ("workers.saliency.lee2005",)


def register(method: Method) -> Method:
    if method.name in REGISTRY and REGISTRY[method.name] is not method:
        raise ValueError(f"saliency method {method.name!r} registered twice")
    REGISTRY[method.name] = method
    return method


def methods() -> dict[str, Method]:
    """Every registered method, importing the method modules on first call."""
    for module in _METHOD_MODULES:
        importlib.import_module(module)
    return REGISTRY


def get(name: str) -> Method:
    table = methods()
    if name not in table:
        known = ", ".join(sorted(table))
        raise KeyError(f"unknown saliency method {name!r}; known methods: {known}")
    return table[name]


__all__ = ["Method", "Progress", "REGISTRY", "register", "methods", "get"]
