"""The job spec: what a caller asks for, shared verbatim by the HTTP API and the CLI.

Parsing resolves every method's parameters against its ``Params`` model, so the
stored spec always carries the full set of values a job ran with, and two specs that
mean the same thing serialise identically (the content-addressed cache keys on it).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from workers import colormaps
from workers.saliency import methods

#: Bumped when the pipeline's output for the same spec changes, to invalidate the cache.
PIPELINE_VERSION = "1"


class SpecError(ValueError):
    """An invalid spec; ``field`` is a dotted path to the offending value."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


class JobSpec(BaseModel):
    """A saliency job. Unknown fields are rejected so typos do not pass silently."""

    model_config = ConfigDict(extra="forbid")

    methods: dict[str, dict[str, Any]] | list[str] = Field(
        default_factory=lambda: {"lee2005": {}},
        description="Saliency methods to compute: a list of names, or an object mapping "
        "each name to its parameters (see GET /v1/methods; omitted parameters take the "
        "paper's defaults).",
    )
    color_by: str | None = Field(
        default=None, description="Method whose map colours the GLB (default: the first)."
    )
    colormap: str = Field(default=colormaps.DEFAULT, description="Colour map for COLOR_0.")
    cache: bool = Field(
        default=True,
        description="Reuse an earlier succeeded job's artifacts for an identical upload "
        "and spec instead of recomputing.",
    )
    time_limit_s: float | None = Field(
        default=None,
        gt=0,
        description="Per-job time limit in seconds (capped by the server's limit).",
    )

    @field_validator("colormap")
    @classmethod
    def _known_colormap(cls, value: str) -> str:
        if value not in colormaps.names():
            raise ValueError(f"unknown colour map {value!r}; known: {', '.join(colormaps.names())}")
        return value


class ResolvedSpec(BaseModel):
    """A spec with every method's parameters filled in and validated."""

    methods: dict[str, dict[str, Any]]
    color_by: str
    colormap: str
    cache: bool
    time_limit_s: float | None

    def cache_key(self, input_sha256: str, input_format: str) -> str:
        body = self.model_dump(exclude={"cache", "time_limit_s"})
        blob = json.dumps(
            [PIPELINE_VERSION, input_sha256, input_format, body],
            sort_keys=True,
            separators=(",", ":"),
        )
        return hashlib.sha256(blob.encode()).hexdigest()

    def params(self, name: str) -> BaseModel:
        return methods()[name].params(**self.methods[name])


def _loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc)


def resolve_spec(raw: dict[str, Any] | JobSpec | None) -> ResolvedSpec:
    """Validate a spec and resolve defaults. Raises :class:`SpecError` naming the field."""
    try:
        spec = raw if isinstance(raw, JobSpec) else JobSpec.model_validate(raw or {})
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SpecError(_loc(err["loc"]), err["msg"]) from None
    requested = spec.methods
    if isinstance(requested, list):
        requested = {name: {} for name in requested}
    if not requested:
        raise SpecError("methods", "at least one saliency method is required")
    table = methods()
    resolved: dict[str, dict[str, Any]] = {}
    for name, given in requested.items():
        if name not in table:
            raise SpecError(
                f"methods.{name}",
                f"unknown saliency method {name!r}; known methods: {', '.join(sorted(table))}",
            )
        try:
            params = table[name].params.model_validate(given or {})
        except ValidationError as exc:
            err = exc.errors()[0]
            raise SpecError(f"methods.{name}.{_loc(err['loc'])}", err["msg"]) from None
        resolved[name] = params.model_dump(mode="json")
    color_by = spec.color_by or next(iter(resolved))
    if color_by not in resolved:
        raise SpecError(
            "color_by", f"{color_by!r} is not one of the requested methods ({', '.join(resolved)})"
        )
    return ResolvedSpec(
        methods=resolved,
        color_by=color_by,
        colormap=spec.colormap,
        cache=spec.cache,
        time_limit_s=spec.time_limit_s,
    )
