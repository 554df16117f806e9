"""The HTTP door's intake: a received multipart body → the resolved spec and the stored
upload of a new job (``POST /v1/jobs``, :mod:`service.routes.jobs`).

Runs in the thread pool: it parses the spec, runs the intake steps
(:mod:`service.intake.prepare`) with the parsing ones in the helper process
(:mod:`service.intake.offload`), refuses a level of detail the upload cannot have, and
adopts the upload into the blob store; every temporary file is gone afterwards,
whatever is raised.
"""

from __future__ import annotations

from pathlib import Path

from service.intake import formats, offload
from service.intake.errors import IntakeError
from service.intake.multipart import Received, safe_name
from service.intake.prepare import Intake, Part
from workers.context import Context
from workers.spec import LodTooLarge, ResolvedSpec, SpecError, resolve_spec

#: Deepest nesting of arrays and objects in a spec (a real one nests four or five).
MAX_SPEC_DEPTH = 32
# A spec longer than this is parsed in the helper process.
_OFFLOAD_SPEC_CHARS = 64 * 1024


def accept(ctx: Context, got: Received, temp: Path) -> tuple[ResolvedSpec, Part, Path, bool]:
    """(resolved spec, the part a job stores, its blob, whether this call created that
    blob)."""
    intake = Intake(lambda _name: ctx.blobs.new_temp(".part"), ctx.settings.max_upload_bytes,
                    offload.run)
    try:
        spec = parse_spec(got.fields.get("spec"))
        f = intake.prepare(got.files, scans=spec.integrate is not None)
        check_lods(spec, formats.triangle_count(f.path, f.format) if spec.lods else None)
        f.filename = safe_name(f.filename)
        created = not ctx.blobs.upload_path(f.sha256, f.format).exists()
        path = ctx.blobs.adopt_upload(f.path, f.sha256, f.format)
        return spec, f, path, created
    finally:
        temp.unlink(missing_ok=True)
        intake.discard(got.files)


def parse_spec(text: str | None) -> ResolvedSpec:
    """The ``spec`` part → a resolved spec, or 422 ``invalid_spec`` naming the field
    (JSON that is not an object, NaN or Infinity, nested over :data:`MAX_SPEC_DEPTH`,
    or a spec error)."""
    raw: object = {}
    if text:
        try:
            if len(text) > _OFFLOAD_SPEC_CHARS:  # a long parse would hold the GIL
                raw, deep = offload.run(offload.load_json, text, MAX_SPEC_DEPTH)
            else:
                raw, deep = offload.load_json(text, MAX_SPEC_DEPTH)
        except ValueError as exc:  # JSONDecodeError, NaN, Infinity
            raise IntakeError(422, "invalid_spec", f"spec is not valid JSON: {exc}",
                              field="spec") from None
        if deep:
            raise IntakeError(422, "invalid_spec", "spec nests arrays and objects more than "
                              f"{MAX_SPEC_DEPTH} levels deep", field="spec")
    if not isinstance(raw, dict):
        raise IntakeError(422, "invalid_spec", "spec must be a JSON object", field="spec")
    try:
        return resolve_spec(raw)
    except SpecError as exc:
        raise IntakeError(422, "invalid_spec", str(exc),
                          field=f"spec.{exc.field}" if exc.field else "spec") from None


def check_lods(spec: ResolvedSpec, triangles: int | None) -> None:
    """Refuse (422 ``lod_too_large``) a level asking for as many faces as the level above
    it or the upload has triangles, or more, where the door knows that count (STL; else
    the worker fails the job with the same code and rule,
    :meth:`~workers.spec.ResolvedSpec.lod_targets`). The welded surface has at most that
    many faces, so such a level can never be built."""
    if triangles is None:
        return
    try:
        spec.lod_targets(triangles)
    except LodTooLarge as exc:
        raise IntakeError(422, exc.code, exc.message, field=f"spec.{exc.field}") from None
