"""Door-side checks of an animation upload: a zip of frames or several frame files.

Standard library only, like :mod:`service.intake.formats`. Several files uploaded together
are packed into one stored (uncompressed) zip, so a job's input is always one blob;
the archive's members are checked with the same rules the worker applies
(:mod:`workers.zipsafe`) and every frame's vertex and face counts — and for
OBJ the face lists themselves — are compared with frame 0's, so frames that cannot
share one connectivity are refused with a 422 naming the frame.
"""

from __future__ import annotations

import hashlib
import os
import re
import zipfile
from pathlib import Path

from service.intake import formats
from service.intake.errors import IntakeError, MalformedUpload, archive_error
from workers import zipsafe

_OBJ_V = re.compile(rb"(?m)^[ \t]*v[ \t]")
_OBJ_F = re.compile(rb"(?m)^[ \t]*f[ \t]+([^\r\n#]*)")
_OBJ_SLASH = re.compile(rb"/[^ \t]*")
_OBJ_SPACE = re.compile(rb"[ \t]+")
_PLY_ELEMENT = re.compile(rb"(?m)^element[ \t]+(vertex|face)[ \t]+(\d+)")


def _line_pieces(data: bytes, size: int = 1 << 16):
    """``data`` in pieces of about ``size`` bytes that start and end at line starts.

    Each regular-expression call holds the GIL until it returns, and on a whole frame
    the door's event loop could not answer anything meanwhile; a piece is short."""
    start = 0
    while start < len(data):
        end = data.find(b"\n", start + size)
        end = len(data) if end < 0 else end + 1
        yield data[start:end]
        start = end


def signature(fmt: str, data: bytes) -> tuple[int | None, int | None, str | None]:
    """(vertices, faces, hash of the face lists) of one frame, as far as cheaply known."""
    if fmt == "obj":
        digest = hashlib.sha1()
        n_vertices = n_faces = 0
        for piece in _line_pieces(data):
            n_vertices += len(_OBJ_V.findall(piece))
            for f in _OBJ_F.findall(piece):
                # the face lines joined by newlines, as one text, fed in pieces
                digest.update((b"\n" if n_faces else b"") +
                              _OBJ_SPACE.sub(b" ", _OBJ_SLASH.sub(b"", f)).strip())
                n_faces += 1
        return n_vertices, n_faces, digest.hexdigest()
    if fmt == "ply":
        head = data[: 64 * 1024].split(b"end_header", 1)[0]
        counts = {k.decode(): int(v) for k, v in _PLY_ELEMENT.findall(head)}
        return counts.get("vertex"), counts.get("face"), None
    if fmt == "off":
        tokens = []
        for line in data[: 64 * 1024].splitlines():
            line = line.split(b"#", 1)[0].strip()
            if line:
                tokens += line.split()
            if len(tokens) >= 3:
                break
        if tokens and tokens[0].upper().endswith(b"OFF"):
            tokens = tokens[1:]
        try:
            return int(tokens[0]), int(tokens[1]), None
        except (IndexError, ValueError):
            return None, None, None
    if fmt == "stl":
        binary = formats.binary_stl_triangles(data[:84], len(data))
        return None, data.count(b"endfacet") if binary is None else binary, None
    return None, None, None


def check_archive(path: str | os.PathLike[str], scans: bool = False) -> int:
    """Check a zip of frames, or with ``scans`` of registered scans (each read on its
    own: scans share no connectivity; at least two, at most
    :data:`workers.zipsafe.MAX_SCANS`); return the number of members.

    Raises
    ------
    MalformedUpload
        ``unsafe_archive``, ``archive_too_large``, ``no_frames``, ``mixed_frames``
        (see :func:`workers.zipsafe.frame_members`), ``malformed_mesh`` (a frame
        that is not its format) or ``frame_mismatch`` (a frame whose vertex count, face
        count or OBJ face list differs from frame 0's), naming the frame;
        ``too_few_scans`` / ``too_many_scans`` for scans.
    """
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise MalformedUpload(f"the upload is not a readable zip archive: {exc}") from None
    with archive:
        try:
            members, _ = zipsafe.frame_members(archive)
        except zipsafe.ArchiveError as exc:
            raise archive_error(exc) from None
        if scans:
            _check_scan_count(len(members))
        ref = None
        what = "scan" if scans else "frame"
        budget = zipsafe.InflateBudget(os.path.getsize(path))
        for k, info in enumerate(members):
            try:
                data = zipsafe.read_member(archive, info, budget)
            except zipsafe.ArchiveError as exc:
                raise archive_error(exc) from None
            except (zipfile.BadZipFile, OSError, EOFError) as exc:
                raise MalformedUpload(f"{what} {k} ({info.filename!r}) could not be read from "
                                      f"the archive: {exc}") from None
            try:
                fmt = formats.detect_format(info.filename, data[: formats.HEAD_SIZE])
            except IntakeError as exc:
                raise MalformedUpload(f"{what} {k}: {exc.message}") from None
            if scans:
                continue
            sig = signature(fmt, data)
            if ref is None:
                ref = (info.filename, sig)
                continue
            _compare(k, info.filename, sig, *ref)
    return len(members)


def _check_scan_count(n: int) -> None:
    if n < 2:
        raise MalformedUpload(f"scan integration needs two or more registered scans; the "
                              f"archive holds {n}", "too_few_scans")
    if n > zipsafe.MAX_SCANS:
        raise MalformedUpload(f"the upload holds {n} scans; the limit is {zipsafe.MAX_SCANS}",
                              "too_many_scans")


def _compare(k: int, name: str, sig: tuple, ref_name: str, ref: tuple) -> None:
    what = None
    if sig[0] is not None and ref[0] is not None and sig[0] != ref[0]:
        what = f"has {sig[0]} vertices but frame 0 ({ref_name!r}) has {ref[0]}"
    elif sig[1] is not None and ref[1] is not None and sig[1] != ref[1]:
        what = f"has {sig[1]} faces but frame 0 ({ref_name!r}) has {ref[1]}"
    elif sig[2] is not None and ref[2] is not None and sig[2] != ref[2]:
        what = f"has the same counts but different faces than frame 0 ({ref_name!r})"
    if what:
        raise MalformedUpload(
            f"frame {k} ({name!r}; frames count from 0) {what}: every frame of an animation "
            "must have the same vertices and faces (to integrate registered scans instead, "
            "set integrate in the spec)", "frame_mismatch")


def pack_frames(files: list[tuple[str, Path]], target: Path) -> tuple[int, str]:
    """Store several uploaded frame files as one uncompressed zip; return (size, sha256).

    Member names are the files' base names; the archive is deterministic (fixed
    timestamps, the upload's order), so an identical upload hashes identically.
    """
    names = [Path(n).name for n, _ in files]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise MalformedUpload(f"two uploaded frames are both named {dup!r}", "invalid_request")
    if len(files) > zipsafe.MAX_FRAME_FILES:
        raise MalformedUpload(f"{len(files)} frame files uploaded; the limit is "
                              f"{zipsafe.MAX_FRAME_FILES}", "archive_too_large")
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, src in zip(names, (p for _, p in files), strict=True):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            with open(src, "rb") as fh, zf.open(info, "w", force_zip64=True) as out:
                while chunk := fh.read(1 << 20):
                    out.write(chunk)
    digest = hashlib.sha256()
    with open(target, "rb") as fh:
        while chunk := fh.read(1 << 20):
            digest.update(chunk)
    return target.stat().st_size, digest.hexdigest()
