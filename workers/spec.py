"""The job spec: what a caller asks for, shared verbatim by the HTTP API and the CLI.

:func:`resolve_spec` validates a :class:`JobSpec` once and resolves every method's
parameters against its ``Params`` model, so the stored spec always carries the full set
of values a job ran with, and two specs that mean the same thing serialise identically
(the content-addressed cache keys on it). The :class:`ResolvedSpec` it returns is what
the door stores, the runner reads (:meth:`ResolvedSpec.time_limit`) and the job's child
runs: it holds the typed ``Params`` of each method and of the simplifier
(:meth:`ResolvedSpec.params`, :meth:`ResolvedSpec.simplifier_params`), validated when it
is made (also when read back from the job store), and turns the LOD list into face
counts by one rule (:meth:`ResolvedSpec.lod_targets`, used by the door and the worker).

Adding an optional field to the spec is additive, in three places:

1. a field on :class:`JobSpec` with a default (what the caller may send, its JSON Schema);
2. the same field on :class:`ResolvedSpec`, with the same default (what the job stores);
3. one line ``name=spec.name,`` in the ``ResolvedSpec(...)`` call of :func:`resolve_spec`
   (or a checked value, raising :class:`SpecError` naming the field).

and, so that the cache keys of existing jobs do not change, its name in
:data:`KEY_OMITS_DEFAULT` (the key and the stored JSON leave the field out while it has
its default).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from workers import colormaps
from workers.processing.options import SampleSpec, SmoothSpec
from workers.saliency import find as find_method
from workers.saliency import methods
from workers.segmentation.options import IntegrateSpec

#: Bumped when the pipeline's output for the same spec changes, to invalidate the cache
#: (2: thumbnails, render SSIM and topology in LOD reports, reordered engine output;
#: 3: LODs keep attribute seams, local_global's graph-coarsening proxy, spectral in
#: float32 on the tridiagonal path; 4: the engine's collapse order (8-ary heap,
#: partitioned pass on SALIENCE_THREADS), BLAS threads in spectral, stats.threads;
#: 5: spectral reads Eq. 9 elementwise and smooths its bank along normals;
#: 6: the engine sweeps the cheap collapses of levels that start with >= 500K faces;
#: 7: spectral's proxy size is chosen by the mesh; 8: spectral decomposes 1,000-vertex
#: proxies in float32; 9: a static method on an animation sees the surface in the
#: input's colours and writes salient_points.json, as on a static mesh; 10: the LOD
#: error report samples until its 95 % intervals are within 3 % (values move by sampling
#: noise, ``sampling``/``confidence`` added), visual_attention's luminance by rgb2gray,
#: the learned model retrained on 56 features and the point-only fixation sets;
#: 11: LODs carry an input's normals only when its file had them (writing saliency.glb
#: had cached computed normals that the LOD then split at every corner): an LOD of
#: an input without normals is welded, with normals of its own, ``seams_kept`` None;
#: the segmentation's α-expansion stops when a cycle gains < 10⁻⁴ of the energy;
#: learned's point-splat visibility and point thickness features, model retrained);
#: 12: learned's model retrained on standardised √(fixation time) per mesh and its
#: output turned back into time, max(0, s + c)² (its maps change).
PIPELINE_VERSION = "12"


#: Fields the cache key never includes: they do not change a job's output.
KEY_EXCLUDES = frozenset({"cache", "time_limit_s", "callback"})  # callback: where events go
#: Fields added after cache keys were first made: the key includes one only when it is
#: not at its default, so that the keys of existing jobs stay as they were.
KEY_OMITS_DEFAULT: frozenset[str] = frozenset({"smooth", "sample", "segment", "integrate"})


class SpecError(ValueError):
    """An invalid spec; ``field`` is a dotted path to the offending value."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


class LodTooLarge(SpecError):
    """A level of detail with as many faces as the level above it (or the mesh), or more:
    code ``lod_too_large`` at the door and in a failed job."""

    code = "lod_too_large"


class SimplifierSpec(BaseModel):
    """Which simplifier builds the LODs, driven by which saliency map."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(
        default="saliency_weighted", description="A simplifier (see GET /v1/simplifiers)."
    )
    saliency: str | None = Field(
        default=None,
        description="The requested method whose map drives the simplifier (default: "
        "color_by, else the first method).",
    )
    params: dict[str, Any] = Field(default_factory=dict, description="The simplifier's parameters.")


class SegmentSpec(BaseModel):
    """Salient-region segmentation (002 Sec. 5.2) of one requested method's map."""

    model_config = ConfigDict(extra="forbid", strict=True)

    saliency: str | None = Field(
        default=None,
        description="The requested method whose per-scale maps are segmented (default: "
        "color_by, else the first method); it must be a multi-scale method (spectral, "
        "lee2005).",
    )
    beta: float = Field(default=3.0, ge=0.0, le=1000.0,
                        description="β of 002 Eq. 20, the weight of label consistency.")
    level: float = Field(default=1.5, ge=0.0, le=100.0,
                         description="τ: a vertex leans salient where its largest scale "
                         "saliency exceeds τ times the mesh's mean of it.")


class LodTarget(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    faces: int = Field(ge=4, description="Target face count of this level.")


class ThumbnailSpec(BaseModel):
    """Size of the ``thumbnail.png`` / ``thumbnail_saliency.png`` artifacts."""

    model_config = ConfigDict(extra="forbid", strict=True)

    width: int = Field(default=256, ge=16, le=2048, description="Width in pixels.")
    height: int = Field(default=192, ge=16, le=2048, description="Height in pixels.")
    up: Literal["y", "z"] = Field(
        default="y",
        description="The mesh's up axis: y (glTF's convention and most scans') or z "
        "(CAD, Matlab, many scanned busts).",
    )


class CallbackSpec(BaseModel):
    """Where to POST the job's events (signed and retried; see ``workers/webhooks``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    url: str = Field(max_length=2048, description="An http(s) URL the service POSTs each "
                     "event to; its host must be allowed by SALIENCE_CALLBACK_ALLOW "
                     "(by default: public addresses only).")
    events: list[Literal["succeeded", "failed", "cancelled", "progress"]] = Field(
        default_factory=lambda: ["succeeded", "failed", "cancelled"], min_length=1,
        description="Events to deliver: the job ended (succeeded, failed, cancelled), or "
        "it entered a new stage (progress; a newer stage supersedes an undelivered one).")

    @field_validator("url")
    @classmethod
    def _http_url(cls, value: str) -> str:
        from workers.webhooks.policy import CallbackRefused, parse_url

        try:
            parse_url(value)
        except CallbackRefused as exc:
            raise ValueError(str(exc)) from None
        return value

    @field_validator("events")
    @classmethod
    def _distinct(cls, value: list[str]) -> list[str]:
        return list(dict.fromkeys(value))


class JobSpec(BaseModel):
    """A saliency job. Unknown fields are rejected so typos do not pass silently, and
    values are not coerced (strict: ``"cache": "no"`` or ``"lods": ["0.5"]`` are errors,
    not ``False`` and ``0.5``; an integer is still a number)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    methods: dict[str, dict[str, Any]] | list[str] = Field(
        default_factory=lambda: {"learned": {}},
        description="Saliency methods to compute: a list of names, or an object mapping "
        "each name to its parameters (see GET /v1/methods; omitted parameters take the "
        "paper's defaults). Default: learned, the method trained on human eye fixations "
        "(the best predictor of where people look in benchmarks/results/fidelity.md).",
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
    simplifier: SimplifierSpec | None = Field(
        default=None, description="How to build the LODs (used when lods is given)."
    )
    lods: list[float | LodTarget] = Field(
        default_factory=list,
        description="Levels of detail, each a ratio of the surface's faces in (0, 1) or "
        '{"faces": N}. Cascaded: each level is simplified from the previous one, so '
        "they must shrink.",
    )
    segment: SegmentSpec | None = Field(
        default=None,
        description="Split the mesh into salient and non-salient regions with the MRF of "
        "002 Sec. 5.2 (segments.npz, segmentation.glb, report.json's segmentation).",
    )
    integrate: IntegrateSpec | None = Field(
        default=None,
        description="Read the upload as two or more registered range scans (several "
        "files, or one zip of them, in natural order of their names; the first is the "
        "reference) and integrate them guided by each scan's salient regions (002 Sec. "
        "5.3): integrated.ply and integrated.glb. The job computes one multi-scale method "
        "(segment.saliency, else color_by: spectral or lee2005) on every scan and "
        "segments it with segment's β and τ; no lods, smooth or sample, no thumbnails.",
    )
    time_limit_s: float | None = Field(
        default=None,
        gt=0,
        description="Per-job time limit in seconds (capped by the server's limit).",
    )
    smooth: SmoothSpec | None = Field(
        default=None,
        description="Write smoothed.glb: the mesh smoothed by saliency-guided "
        "least-squares Laplacian smoothing (003 Eq. 11–12).",
    )
    sample: SampleSpec | None = Field(
        default=None,
        description="Write samples.ply and samples.npz: blue-noise surface samples, "
        "denser where the map is higher.",
    )
    thumbnail: ThumbnailSpec | None = Field(
        default_factory=ThumbnailSpec,
        description="Render thumbnail.png (the mesh's own colours) and "
        "thumbnail_saliency.png (color_by's map) from the view that shows the most "
        "of color_by's saliency; null to skip.",
    )
    callback: CallbackSpec | None = Field(
        default=None,
        description="POST the job's events to this URL, signed with the API key's webhook "
        "secret (GET /v1/webhook-secret) and retried; not part of the cache key.",
    )

    @field_validator("colormap")
    @classmethod
    def _known_colormap(cls, value: str) -> str:
        if value not in colormaps.names():
            raise ValueError(f"unknown colour map {value!r}; known: {', '.join(colormaps.names())}")
        return value


class ResolvedSimplifier(BaseModel):
    name: str
    saliency: str | None
    params: dict[str, Any]


class ResolvedSegment(BaseModel):
    saliency: str
    beta: float
    level: float


class ResolvedSpec(BaseModel):
    """A spec with every method's parameters filled in and validated, holding them typed."""

    methods: dict[str, dict[str, Any]]
    color_by: str
    colormap: str
    cache: bool
    time_limit_s: float | None
    simplifier: ResolvedSimplifier | None = None
    lods: list[float | LodTarget] = Field(default_factory=list)
    thumbnail: ThumbnailSpec | None = Field(default_factory=ThumbnailSpec)
    smooth: SmoothSpec | None = None
    sample: SampleSpec | None = None
    segment: ResolvedSegment | None = None
    integrate: IntegrateSpec | None = None
    # Left out of a dump when unset, so a spec without one serialises as it always has.
    callback: CallbackSpec | None = Field(default=None, exclude_if=lambda v: v is None)

    _params: dict[str, BaseModel] = PrivateAttr(default_factory=dict)
    _simplifier_params: BaseModel | None = PrivateAttr(default=None)

    @model_serializer(mode="wrap")
    def _omit_new_defaults(self, handler):
        """The stored JSON, like the cache key, leaves out a field of
        :data:`KEY_OMITS_DEFAULT` at its default, so existing jobs' records read as
        they did."""
        data = handler(self)
        if isinstance(data, dict):
            for k in KEY_OMITS_DEFAULT:
                if k in data and getattr(self, k) == type(self).model_fields[k].get_default(
                        call_default_factory=True):
                    del data[k]
        return data

    @model_validator(mode="after")
    def _typed(self) -> ResolvedSpec:
        """Validate each method's and the simplifier's parameters once, and keep them."""
        for name, given in self.methods.items():
            entry = find_method(name)  # imports only that method's module
            if entry is None:
                raise ValueError(f"unknown saliency method {name!r}")
            self._params[name] = entry.params(**given)
        if self.simplifier is not None:
            from workers.simplify import simplifiers

            entry = simplifiers().get(self.simplifier.name)
            if entry is None:
                raise ValueError(f"unknown simplifier {self.simplifier.name!r}")
            self._simplifier_params = entry.params(**self.simplifier.params)
        return self

    def cache_key(self, input_sha256: str, input_format: str) -> str:
        # The serializer already leaves out KEY_OMITS_DEFAULT fields at their default.
        body = self.model_dump(exclude=KEY_EXCLUDES)
        blob = json.dumps(
            [PIPELINE_VERSION, input_sha256, input_format, body],
            sort_keys=True,
            separators=(",", ":"),
        )
        return hashlib.sha256(blob.encode()).hexdigest()

    def params(self, name: str) -> BaseModel:
        """Method ``name``'s typed parameters."""
        return self._params[name]

    def simplifier_params(self) -> BaseModel:
        """The simplifier's typed parameters (a spec with LODs has a simplifier)."""
        assert self._simplifier_params is not None, "a spec without LODs has no simplifier"
        return self._simplifier_params

    def time_limit(self, server_limit_s: float) -> float:
        """Seconds this job may run: its own limit, capped by the server's."""
        if self.time_limit_s:
            return min(server_limit_s, self.time_limit_s)
        return server_limit_s

    def lod_targets(self, faces: int) -> list[int]:
        """Face counts of the requested levels of a mesh of ``faces`` faces, each below
        the one above it (the first below ``faces``); ratios are of ``faces``, a level
        has at least 4 faces. The door applies it to the triangles it counts (STL), the
        worker to the welded surface's faces.

        Raises
        ------
        LodTooLarge
            Naming the level (``lods.<i>``) that asks for as many faces as the one above
            it, or more.
        """
        targets: list[int] = []
        for i, lod in enumerate(self.lods):
            asked = lod.faces if isinstance(lod, LodTarget) else int(round(lod * faces))
            above = targets[-1] if targets else faces
            if asked >= above:
                shown = f"{asked} faces" + (
                    "" if isinstance(lod, LodTarget) else f" ({lod:g} × {faces})")
                has = "the level above it has" if targets else "the mesh has only"
                raise LodTooLarge(f"lods.{i}", f"LOD {i + 1} asks for {shown} but {has} "
                                  f"{above} faces; a level must have fewer faces than the one "
                                  "above it")
            targets.append(max(asked, 4))
        return targets


def _loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc)


#: JobSpec's two unions: where the branch tag sits in an error's ``loc``, the branch each
#: JSON type of the value selects, and what to say when no branch fits its type.
_UNIONS = {
    "methods": (1, {list: "list", dict: "dict"},
                "must be a list of method names or an object mapping each method name to "
                "its parameters"),
    "lods": (2, {dict: "LodTarget", float: "float", int: "float"},
             'a level is a ratio in (0, 1) or {"faces": N}'),
}
#: Clearer words for the commonest errors inside a union member.
_MEMBER_MESSAGES = {
    ("methods", "list", "string_type"):
        'a method name must be a string (give parameters as an object: {"name": {...}})',
    ("methods", "dict", "dict_type"): "a method's parameters must be an object",
}


def _spec_error(exc: ValidationError, raw: Any) -> SpecError:
    """The first error of a JobSpec validation, named by the field as the caller wrote it.

    Pydantic reports a value that fits no member of a union once per member, with the
    member's type in the path (``lods.0.float``, ``methods.dict[str,dict[str,any]]``);
    here only the member that the value's JSON type selects is reported, without that
    path segment, and a value of a type no member takes gets one plain sentence.
    """
    errors = exc.errors()
    err = errors[0]
    loc = tuple(err["loc"])
    union = _UNIONS.get(loc[0]) if loc and isinstance(loc[0], str) else None
    if union is None or len(loc) <= union[0]:
        return SpecError(_loc(loc), err["msg"])
    at, branches, plain = union
    value: Any = raw if isinstance(raw, dict) else {}
    for part in loc[:at]:
        try:
            value = value[part]
        except (KeyError, IndexError, TypeError):
            value = None
            break
    branch = None if isinstance(value, bool) else branches.get(type(value))
    if branch is not None:
        for e in errors:
            eloc = tuple(e["loc"])
            if eloc[:at] == loc[:at] and len(eloc) > at and str(eloc[at]).startswith(branch):
                msg = _MEMBER_MESSAGES.get((loc[0], branch, e["type"]), e["msg"])
                return SpecError(_loc(eloc[:at] + eloc[at + 1:]), msg)
    shown = json.dumps(value)[:60] if value is not None else "null"
    return SpecError(_loc(loc[:at]), f"{plain}; got {shown}")


def resolve_spec(raw: dict[str, Any] | JobSpec | None) -> ResolvedSpec:
    """Validate a spec and resolve defaults. Raises :class:`SpecError` naming the field."""
    try:
        spec = raw if isinstance(raw, JobSpec) else JobSpec.model_validate(raw or {})
    except ValidationError as exc:
        raise _spec_error(exc, raw) from None
    requested = spec.methods
    if isinstance(requested, list):
        requested = {name: {} for name in requested}
    if not requested:
        raise SpecError("methods", "at least one saliency method is required")
    resolved: dict[str, dict[str, Any]] = {}
    for name, given in requested.items():
        entry = find_method(name)  # imports only that method's module
        if entry is None:
            raise SpecError(
                f"methods.{name}",
                f"unknown saliency method {name!r}; known methods: {', '.join(sorted(methods()))}",
            )
        try:
            params = entry.params.model_validate(given or {})
        except ValidationError as exc:
            err = exc.errors()[0]
            raise SpecError(f"methods.{name}.{_loc(err['loc'])}", err["msg"]) from None
        resolved[name] = params.model_dump(mode="json")
    color_by = spec.color_by or next(iter(resolved))
    if color_by not in resolved:
        raise SpecError(
            "color_by", f"{color_by!r} is not one of the requested methods ({', '.join(resolved)})"
        )
    simplifier = _resolve_simplifier(spec, resolved, color_by)
    if spec.integrate is not None:
        _check_integrate(spec, resolved, color_by)
        if spec.segment is None:  # each scan is segmented, with the default β and τ
            spec = spec.model_copy(update={"segment": SegmentSpec()})
    segment = _resolve_segment(spec, resolved, color_by)
    return ResolvedSpec(
        methods=resolved,
        color_by=color_by,
        colormap=spec.colormap,
        cache=spec.cache,
        time_limit_s=spec.time_limit_s,
        simplifier=simplifier,
        lods=spec.lods,
        thumbnail=None if spec.integrate is not None else spec.thumbnail,
        smooth=_resolve_driver("smooth", spec.smooth, resolved, color_by),
        sample=_resolve_driver("sample", spec.sample, resolved, color_by),
        segment=segment,
        integrate=spec.integrate,
        callback=spec.callback,
    )


def _check_integrate(spec: JobSpec, resolved: dict[str, dict[str, Any]], color_by: str) -> None:
    """An integration job's output is a point set, made from one multi-scale method's
    segmentation of each scan: refuse what it cannot honour, naming the field."""
    for name in ("lods", "smooth", "sample"):
        if getattr(spec, name):
            raise SpecError(name, f"{name} does not apply to a scan integration job "
                            "(integrate), whose output is a point set")
    driver = (spec.segment.saliency if spec.segment is not None else None) or color_by
    if len(resolved) > 1:
        raise SpecError("methods", "a scan integration job computes one multi-scale "
                        f"method on every scan ({driver!r} here); methods lists "
                        f"{', '.join(resolved)}")
    if driver in resolved and find_method(driver).compute_scales is None:
        # (a driver that is not requested is refused by _resolve_segment)
        raise SpecError("integrate", f"scan integration segments each scan by a multi-scale "
                        f"method's per-scale maps, and {driver!r} has none; ask for one of "
                        f"{', '.join(_multi_scale_methods())} in methods")


def _multi_scale_methods() -> list[str]:
    """The registered methods with per-scale maps (``compute_scales``), by name."""
    return sorted(n for n, m in methods().items() if m.compute_scales is not None)


def _resolve_driver(field: str, option: SmoothSpec | SampleSpec | None,
                    resolved: dict[str, dict[str, Any]], color_by: str):
    """``smooth``/``sample`` with ``saliency`` filled in (default color_by), checked to
    be a known method that the job computes (else :class:`SpecError` on
    ``<field>.saliency``); ``None`` stays ``None``."""
    if option is None:
        return None
    driver = option.saliency or color_by
    if find_method(driver) is None:
        raise SpecError(f"{field}.saliency", f"unknown saliency method {driver!r}; known "
                        f"methods: {', '.join(sorted(methods()))}")
    if driver not in resolved:
        raise SpecError(f"{field}.saliency", f"{driver!r} is not one of the requested "
                        f"methods ({', '.join(resolved)}); add it to methods")
    return option.model_copy(update={"saliency": driver})


def _resolve_segment(
    spec: JobSpec, resolved: dict[str, dict[str, Any]], color_by: str
) -> ResolvedSegment | None:
    if spec.segment is None:
        return None
    driver = spec.segment.saliency or color_by
    if driver not in resolved:
        raise SpecError(
            "segment.saliency",
            f"{driver!r} is not one of the requested methods ({', '.join(resolved)}); "
            "add it to methods",
        )
    if find_method(driver).compute_scales is None:
        raise SpecError(
            "segment.saliency",
            f"{driver!r} has no per-scale maps to segment; multi-scale methods: "
            f"{', '.join(_multi_scale_methods())}",
        )
    return ResolvedSegment(saliency=driver, beta=spec.segment.beta, level=spec.segment.level)


def _resolve_simplifier(
    spec: JobSpec, resolved: dict[str, dict[str, Any]], color_by: str
) -> ResolvedSimplifier | None:
    if not spec.lods:
        if spec.simplifier is not None:
            raise SpecError("lods", "a simplifier was given but no lods to build")
        return None
    previous_ratio, previous_faces = 1.0, None
    for i, lod in enumerate(spec.lods):
        if isinstance(lod, LodTarget):
            if previous_faces is not None and lod.faces >= previous_faces:
                raise SpecError(f"lods.{i}", "levels are cascaded: face counts must shrink")
            previous_faces = lod.faces
        else:
            if not 0.0 < lod < previous_ratio:
                raise SpecError(
                    f"lods.{i}", "a ratio must lie in (0, 1) and below the previous level's"
                )
            previous_ratio = lod
    from workers.simplify import simplifiers

    chosen = spec.simplifier or SimplifierSpec()
    table = simplifiers()
    if chosen.name not in table:
        raise SpecError(
            "simplifier.name",
            f"unknown simplifier {chosen.name!r}; known simplifiers: {', '.join(sorted(table))}",
        )
    entry = table[chosen.name]
    driver = chosen.saliency or color_by
    if driver not in resolved:
        raise SpecError(
            "simplifier.saliency",
            f"{driver!r} is not one of the requested "
            f"methods ({', '.join(resolved)}); add it to methods",
        )
    try:
        params = entry.params.model_validate(chosen.params or {})
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SpecError(f"simplifier.params.{_loc(err['loc'])}", err["msg"]) from None
    return ResolvedSimplifier(
        name=chosen.name, saliency=driver, params=params.model_dump(mode="json")
    )
