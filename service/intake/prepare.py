"""One way in: the files of an upload → the one input a job stores, checked whole.

Both doors use it: the HTTP route (``POST /v1/jobs``, :mod:`service.intake.door`) on
the parts the multipart parser wrote, and ``salience run`` on the files it is given
(:mod:`service.intake.local`). The steps, in order:

1. every ``.gz`` part is unpacked (:mod:`service.intake.gunzip`), within the size limit
   left over by the other parts, and sniffed again;
2. a ``.gltf`` with the ``.bin`` and image parts it names becomes one self-contained
   glTF (:func:`service.intake.gltf.embed_from_parts`); else several parts are the
   frames of an animation, packed into one stored zip
   (:func:`service.intake.frames.pack_frames`); else a lone ``.gltf`` naming files
   beside it, where there is a folder (the CLI), has them embedded;
3. a lone zip holding one ``.gltf`` and its files becomes that glTF, embedded;
4. the result is checked whole (:func:`check_complete`).

A scan integration job (``scans``) takes its parts differently: several files are the
scans, packed into one stored zip as frames are, a lone zip holds them, and each is
checked on its own (scans need not share vertices or faces); fewer than two is refused.

Every refusal is an :class:`~service.intake.errors.IntakeError` naming the field
``file``. The checks that parse JSON or inflate an archive go through ``run`` (the HTTP
door passes :func:`service.intake.offload.run`, a helper process off the server's GIL).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from service.intake import formats, frames
from service.intake.errors import FILE_FIELD, IntakeError, UnsupportedFormat
from service.intake.gltf import (
    RESOURCE_SUFFIXES,
    embed_from_folder,
    embed_from_parts,
    embed_from_zip,
)
from service.intake.gunzip import gunzip, inner_name

#: ``Part.format`` of a part that is not a mesh but may be a glTF's buffer or image.
RESOURCE = "resource"
#: ``Part.format`` of a gzip-compressed part, before it is unpacked.
GZIP = "gzip"
# Formats whose completeness check parses JSON or inflates an archive.
_OFFLOADED_CHECKS = ("glb", "gltf", "zip")


@dataclass
class Part:
    """One file of an upload: the name the client gave, where its bytes are, their size,
    SHA-256 (empty where nobody needs it: the CLI) and format (:func:`part_format`)."""

    filename: str
    path: Path
    size: int = 0
    sha256: str = ""
    format: str = ""


def part_format(filename: str, head: bytes, unpacked: bool = False) -> str:
    """A file's format from its name and first bytes (:func:`formats.detect_format`).

    Besides the mesh formats: :data:`GZIP` for a ``.gz`` file (unpacked in step 1; not
    again inside one, ``unpacked``), and :data:`RESOURCE` for a ``.bin`` or image, which
    may be a file that an uploaded ``.gltf`` names (decided in step 2).
    """
    if filename.lower().endswith(".gz") and not unpacked:
        return GZIP
    try:
        return formats.detect_format(filename, head)
    except UnsupportedFormat:
        if filename.lower().endswith(RESOURCE_SUFFIXES):
            return RESOURCE
        raise


def sniff(part: Part, unpacked: bool = False) -> Part:
    """Set ``part.format`` from its file, as :func:`part_format` says."""
    with open(part.path, "rb") as fh:
        part.format = part_format(part.filename, fh.read(formats.HEAD_SIZE), unpacked)
    return part


def check_complete(path: str | os.PathLike[str], fmt: str, scans: bool = False) -> None:
    """The completeness check of a stored input: a zip's frames, or its scans with
    ``scans`` (:func:`frames.check_archive`), any other file by its format
    (:func:`formats.check_complete`)."""
    if fmt == "zip":
        frames.check_archive(path, scans=scans)
    else:
        formats.check_complete(path, fmt)


def _direct(fn, *args):
    return fn(*args)


class Intake:
    """The steps of one upload. ``new_file(name)`` gives a fresh path for a file the
    steps make (named after ``name`` where the caller cares: the CLI's report shows it);
    :meth:`discard` deletes them all, and the parts, whatever was raised."""

    def __init__(self, new_file: Callable[[str], Path], limit: int,
                 run: Callable = _direct, owns_parts: bool = True) -> None:
        self.new_file, self.limit, self.run = new_file, limit, run
        #: Whether the parts' files are the door's to delete (not the CLI's inputs).
        self.owns_parts = owns_parts
        self.made: list[Path] = []

    def _file(self, name: str) -> Path:
        path = self.new_file(name)
        self.made.append(path)
        return path

    def discard(self, parts: list[Part] = ()) -> None:
        owned = [p.path for p in parts] if self.owns_parts else []
        for path in (*self.made, *owned):
            path.unlink(missing_ok=True)

    def prepare(self, parts: list[Part], folder: Path | None = None,
                fmt: str | None = None, scans: bool = False) -> Part:
        """Steps 1-4 on ``parts`` (in upload order; ``parts`` is updated in place by step
        1); the one part a job stores. ``folder``: where the files a lone ``.gltf``
        names lie (the CLI); ``fmt``: the format of a lone file, overriding the sniffer
        (``salience run --format``); ``scans``: the parts are registered scans."""
        self.gunzip(parts)
        if fmt is not None and len(parts) == 1:
            parts[0].format = fmt
        if scans:
            f = self.scans(parts)
            self.run(check_complete, str(f.path), f.format, True)
            return f
        if any(p.format == RESOURCE for p in parts):
            f = self.embed_parts(parts)
        elif len(parts) > 1:
            f = self.pack(parts)
        else:
            f = parts[0]
            if f.format == "gltf" and folder is not None:
                f = self._embedded(f.filename, embed_from_folder(f.path, folder)) or f
            elif f.format == "zip":  # frames, or a folder with a .gltf
                found = self.run(embed_from_zip, f.path)
                f = f if found is None else self._embedded(*found)
        if f.format in _OFFLOADED_CHECKS:  # JSON parsing, inflating
            self.run(check_complete, str(f.path), f.format)
        else:  # reads headers, counts lines: C calls that are short
            check_complete(f.path, f.format)
        return f

    def gunzip(self, parts: list[Part]) -> None:
        """Replace every gzip part by the file it holds (named without .gz)."""
        budget = self.limit - sum(p.size for p in parts if p.format != GZIP)
        for k, part in enumerate(parts):
            if part.format != GZIP:
                continue
            name = inner_name(part.filename)
            target = self._file(name)
            try:
                size, sha = gunzip(part.path, target, budget, part.filename)
            finally:
                if self.owns_parts:
                    part.path.unlink(missing_ok=True)
            budget -= size
            parts[k] = sniff(Part(filename=name, path=target, size=size, sha256=sha),
                             unpacked=True)

    def pack(self, parts: list[Part]) -> Part:
        """Several frame files → one stored zip (input format ``zip``)."""
        if any(p.format == "zip" for p in parts):
            raise IntakeError(422, "invalid_request", "upload either one zip of frames or "
                              "several frame files, not both", FILE_FIELD)
        packed = self._file("frames.zip")
        size, sha = frames.pack_frames([(p.filename, p.path) for p in parts], packed)
        return Part(filename=f"{parts[0].filename} (+{len(parts) - 1} frames)", path=packed,
                    size=size, sha256=sha, format="zip")

    def scans(self, parts: list[Part]) -> Part:
        """The registered scans of an integration job → one stored zip: several mesh
        files packed (:meth:`pack`), or a lone zip as it is."""
        if len(parts) == 1 and parts[0].format == "zip":
            return parts[0]
        odd = next((p for p in parts if p.format in (RESOURCE, "zip")), None)
        if odd is not None:
            raise IntakeError(422, "invalid_request", f"{odd.filename!r}: a scan integration "
                              "job takes two or more mesh files, or one zip of them; glTF "
                              "scans must be self-contained", FILE_FIELD)
        if len(parts) < 2:
            raise IntakeError(422, "too_few_scans", "scan integration needs two or more "
                              f"registered scans; the upload holds one ({parts[0].filename!r})",
                              FILE_FIELD)
        packed = self.pack(parts)
        packed.filename = f"{parts[0].filename} (+{len(parts) - 1} scans)"
        return packed

    def embed_parts(self, parts: list[Part]) -> Part:
        """A .gltf uploaded with the buffers and images it names → one self-contained
        glTF."""
        resources = [p for p in parts if p.format == RESOURCE]
        meshes = [p for p in parts if p.format != RESOURCE]
        if len(meshes) != 1 or meshes[0].format != "gltf":
            raise UnsupportedFormat(
                f"{resources[0].filename!r} is not a mesh ({', '.join(formats.EXTENSIONS)}); "
                ".bin and image files are accepted only as further parts beside the one "
                ".gltf that names them")
        names = [p.filename for p in resources]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise IntakeError(422, "invalid_request",
                              f"two uploaded files are both named {dup!r}", FILE_FIELD)
        gltf = meshes[0]
        data, unused = self.run(embed_from_parts, gltf.path.read_bytes(),
                                {p.filename: p.path for p in resources})
        if unused:
            raise IntakeError(422, "invalid_request",
                              f"uploaded file(s) {', '.join(map(repr, unused))} are not named "
                              f"by {gltf.filename!r}'s buffers or images", FILE_FIELD)
        return self._embedded(gltf.filename, data)

    def _embedded(self, name: str, data: bytes | None) -> Part | None:
        """A self-contained glTF made here, as a part (None for no data)."""
        if data is None:
            return None
        path = self._file(name)
        path.write_bytes(data)
        return Part(filename=name, path=path, size=len(data),
                    sha256=hashlib.sha256(data).hexdigest(), format="gltf")
