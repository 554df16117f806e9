"""Archive safety: natural order, limits and bounded reads of a zip (standard library only).

The one set of rules for every zip an upload may be: the HTTP door and the CLI
(``service.intake``: frames, a zipped glTF folder) and the worker's frame loader
(``workers.animation.frames``) apply them to the same archive.
"""

from __future__ import annotations

import re
import zipfile
import zlib
from pathlib import PurePosixPath

from workers.formats import MESH_EXTENSIONS

#: Most frame files an archive or a multi-file upload may hold.
MAX_FRAME_FILES = 2000
#: Most registered scans one integration job takes (each is segmented, then folded in).
MAX_SCANS = 64
#: Largest total uncompressed size of an archive's frame files.
MAX_UNCOMPRESSED_BYTES = 1 << 30
#: Largest compression ratio of one member (a "zip bomb" has ratios of 1000+).
MAX_RATIO = 200
#: Extensions of mesh frame files (the formats ``workers.mesh.load`` reads).
FRAME_EXTENSIONS = MESH_EXTENSIONS

_DIGITS = re.compile(r"(\d+)")


class ArchiveError(ValueError):
    """An archive that breaks a rule; ``code`` names which."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message

    def __reduce__(self):  # pickles whole (the door checks archives in a helper process)
        return type(self), (self.code, self.message)


def natural_key(name: str) -> list:
    """Sort key ordering ``frame_2`` before ``frame_10`` (digit runs compare as numbers)."""
    parts = _DIGITS.split(name.lower())
    return [(0, int(p), p) if i % 2 else (1, 0, p) for i, p in enumerate(parts)]


def natural_sorted(names):
    return sorted(names, key=natural_key)


def _unsafe(name: str) -> bool:
    if "\\" in name or name.startswith("/") or re.match(r"^[A-Za-z]:", name) or "\0" in name:
        return True
    return any(part == ".." for part in PurePosixPath(name).parts)


def _ignored(name: str) -> bool:
    path = PurePosixPath(name)
    return (
        name.endswith("/")
        or any(p.startswith(".") or p == "__MACOSX" for p in path.parts)
        or path.suffix.lower() not in FRAME_EXTENSIONS
    )


def frame_members(archive: zipfile.ZipFile) -> tuple[list[zipfile.ZipInfo], list[str]]:
    """The archive's frame files in natural order of their names, after the safety checks.

    Returns
    -------
    members : list of ZipInfo
    notes : list of str
        What was skipped (directories, hidden files, material and texture files).

    Raises
    ------
    ArchiveError
        ``unsafe_archive`` (a member name with ``..``, an absolute path or a drive
        letter; encrypted members), ``archive_too_large`` (too many frame files, too
        much uncompressed data, a member compressed more than :data:`MAX_RATIO` : 1),
        ``no_frames`` (no mesh file inside), ``mixed_frames`` (frames in different
        formats).
    """
    infos = archive.infolist()
    if len(infos) > 4 * MAX_FRAME_FILES:
        raise ArchiveError(
            "archive_too_large",
            f"the archive has {len(infos)} entries (limit {4 * MAX_FRAME_FILES})",
        )
    members, skipped = [], 0
    for info in infos:
        if _unsafe(info.filename):
            raise ArchiveError(
                "unsafe_archive",
                f"archive member {info.filename[:200]!r} has an absolute path, a drive letter "
                "or '..': refused",
            )
        if _ignored(info.filename):
            skipped += not info.filename.endswith("/")
            continue
        members.append(info)
    if not members:
        raise ArchiveError(
            "no_frames",
            f"the archive holds no mesh frame files (looked for {', '.join(FRAME_EXTENSIONS)})",
        )
    if len(members) > MAX_FRAME_FILES:
        raise ArchiveError(
            "archive_too_large",
            f"the archive holds {len(members)} frame files; the limit is {MAX_FRAME_FILES}",
        )
    total = sum(i.file_size for i in members)
    if total > MAX_UNCOMPRESSED_BYTES:
        raise ArchiveError(
            "archive_too_large",
            f"the archive's frames uncompress to {total / 2**20:.0f} MiB; the limit is "
            f"{MAX_UNCOMPRESSED_BYTES / 2**20:.0f} MiB",
        )
    for i in members:
        check_member(i)
    check_total(members)
    suffixes = {PurePosixPath(i.filename).suffix.lower() for i in members}
    if len(suffixes) > 1:
        raise ArchiveError(
            "mixed_frames", f"frames must share one format; the archive mixes {sorted(suffixes)}"
        )
    members.sort(key=lambda i: natural_key(i.filename))
    names = [PurePosixPath(i.filename).name for i in members]
    notes = [f"{skipped} non-mesh files in the archive were ignored"] if skipped else []
    if len(set(names)) != len(names):
        notes.append("frame files with the same name in different folders are ordered by path")
    return members, notes


def check_member(info: zipfile.ZipInfo) -> None:
    """Refuse an encrypted member (``unsafe_archive``) or one compressed more than
    :data:`MAX_RATIO` : 1 (``archive_too_large``; members under 1 MiB are let be)."""
    if info.flag_bits & 0x1:
        raise ArchiveError("unsafe_archive", f"archive member {info.filename!r} is encrypted")
    if info.file_size > MAX_RATIO * max(info.compress_size, 1) and info.file_size > 1 << 20:
        raise ArchiveError(
            "archive_too_large",
            f"archive member {info.filename!r} is compressed "
            f"{info.file_size / max(info.compress_size, 1):.0f}:1 (limit {MAX_RATIO}:1)",
        )


def check_total(members: list[zipfile.ZipInfo]) -> None:
    """Refuse members that together are compressed more than :data:`MAX_RATIO` : 1
    (``archive_too_large``), once they uncompress to more than 1 MiB: the per-member
    rule lets small members be, and a hundred 1 MB members of zeros pack into 157 KB."""
    size = sum(i.file_size for i in members)
    packed = sum(i.compress_size for i in members)
    if size > 1 << 20 and size > MAX_RATIO * max(packed, 1):
        raise ArchiveError(
            "archive_too_large",
            f"the archive's {len(members)} files are compressed {size / max(packed, 1):.0f}:1 "
            f"in all ({size / 2**20:.0f} MiB from {packed / 2**10:.0f} KiB; limit "
            f"{MAX_RATIO}:1)",
        )


class InflateBudget:
    """Bytes an archive's reads may still inflate, counted as they stream
    (:func:`read_member`): at most :data:`MAX_RATIO` times the archive's size and
    never more than :data:`MAX_UNCOMPRESSED_BYTES`, whatever the headers declare."""

    def __init__(self, archive_size: int) -> None:
        self.left = min(MAX_UNCOMPRESSED_BYTES, MAX_RATIO * max(archive_size, 1 << 20))

    def take(self, n: int, name: str) -> None:
        self.left -= n
        if self.left < 0:
            raise ArchiveError(
                "archive_too_large",
                f"reading archive member {name!r} inflates the archive beyond its budget "
                f"({MAX_RATIO}:1 of its size, at most "
                f"{MAX_UNCOMPRESSED_BYTES / 2**20:.0f} MiB in all)",
            )


def read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo,
                budget: InflateBudget | None = None) -> bytes:
    """A member's bytes, never more than its declared size (a lying header cannot
    inflate), nor more than ``budget`` has left (for all reads of one archive).

    A damaged member is ``zipfile.BadZipFile`` whatever the standard library tripped on
    (a corrupt deflate stream is ``zlib.error``, a cut-off one ``EOFError``, an unknown
    compression method ``NotImplementedError``), so callers handle one exception type.
    """
    out = bytearray()
    try:
        with archive.open(info) as fh:
            while chunk := fh.read(1 << 20):
                out += chunk
                if len(out) > info.file_size:
                    raise ArchiveError(
                        "unsafe_archive",
                        f"archive member {info.filename!r} inflates beyond its declared size",
                    )
                if budget is not None:
                    budget.take(len(chunk), info.filename)
    except (zlib.error, EOFError, NotImplementedError) as exc:
        raise zipfile.BadZipFile(
            f"archive member {info.filename!r} is damaged: {exc}") from exc
    return bytes(out)
