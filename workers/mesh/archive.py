"""Meshes from a zip of mesh files: the frames of an animation or the scans of an
integration job.

The archive's members pass :mod:`workers.zipsafe`'s rules (paths inside it, counts,
sizes, ratios, one format) and come in natural order of their names; each member is
loaded with :func:`workers.mesh.load.load_mesh`. Every failure is a
:class:`~workers.mesh.errors.MeshError` that names the member.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import PurePosixPath

from workers import zipsafe
from workers.mesh.errors import MeshError
from workers.mesh.load import LoadedMesh, load_mesh

#: What the standard library raises for a damaged archive or member: a bad header or CRC
#: (BadZipFile), a corrupt deflate stream (zlib.error), a cut-off one (EOFError), a
#: compression method it lacks (NotImplementedError), a bad seek (OSError, ValueError).
ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError,
              NotImplementedError, ValueError)


class MeshArchive:
    """An open zip of mesh files: ``members`` (safe, ordered), ``names``, ``notes``
    (what was skipped), and :meth:`load` for member k. Use as a context manager."""

    def __init__(self, path: str | os.PathLike[str], what: str = "frame") -> None:
        self.what = what
        try:
            self.archive = zipfile.ZipFile(path)
        except ZIP_ERRORS as exc:
            raise MeshError("unparseable_mesh", f"could not read the zip archive: {exc}") from exc
        try:
            self.members, self.notes = zipsafe.frame_members(self.archive)
        except zipsafe.ArchiveError as exc:
            self.archive.close()
            raise MeshError(exc.code, exc.message) from None
        self.format = PurePosixPath(self.members[0].filename).suffix.lower().lstrip(".")

    @property
    def names(self) -> list[str]:
        return [m.filename for m in self.members]

    def __enter__(self) -> MeshArchive:
        return self

    def __exit__(self, *exc) -> None:
        self.archive.close()

    def load(self, k: int) -> LoadedMesh:
        """Member ``k`` read (within the inflate rules) and loaded."""
        info = self.members[k]
        try:
            data = zipsafe.read_member(self.archive, info)
        except zipsafe.ArchiveError as exc:
            raise MeshError(exc.code, exc.message) from None
        except ZIP_ERRORS as exc:
            raise MeshError("unparseable_mesh", f"could not read {self.what} {k} "
                            f"({info.filename!r}): {exc}") from exc
        try:
            return _load_bytes(data, self.format)
        except MeshError as exc:
            raise MeshError(exc.code, f"{self.what} {k} ({info.filename!r}): {exc.message}"
                            ) from None

    def __iter__(self) -> Iterator[LoadedMesh]:
        return (self.load(k) for k in range(len(self.members)))


def _load_bytes(data: bytes, fmt: str) -> LoadedMesh:
    fd, tmp = tempfile.mkstemp(suffix=f".{fmt}")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        return load_mesh(tmp, fmt)
    finally:
        os.unlink(tmp)
