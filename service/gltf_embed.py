"""A ``.gltf`` whose buffers and images are other files, made self-contained.

A worker reads only the one input a job stores: a glTF buffer or image URI
naming another file is refused there, and the worker never opens files beside
an upload. So the files a ``.gltf`` names are embedded as ``data:`` URIs before
the job is made, and the job then sees one self-contained glTF, as if a GLB had
been uploaded:

- on the command line (``salience run`` / ``submit``), from the folder the
  ``.gltf`` is in (:func:`embed_from_folder`);
- at the HTTP door, from the other file parts of the same upload, matched by
  file name (:func:`embed_from_parts`).

Standard library only.
"""

from __future__ import annotations

import base64
import json
import mimetypes
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlsplit

#: File name endings of the parts an upload may carry beside a .gltf.
RESOURCE_SUFFIXES = (".bin", ".png", ".jpg", ".jpeg", ".webp", ".ktx2")


class EmbedError(ValueError):
    """A file the glTF names cannot be embedded (missing, outside its folder, a URL)."""


def _external(gltf: dict) -> list[tuple[str, int, str]]:
    """(kind, index, uri) of every buffer and image URI that is not a data: URI."""
    out = []
    for kind in ("buffers", "images"):
        for i, item in enumerate(gltf.get(kind) or []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                out.append((kind, i, uri))
    return out


def _relative_path(kind: str, i: int, uri: str) -> str:
    """The URI as a relative file path (glTF 2.0, 2.8: relative URIs, percent-encoded)."""
    parts = urlsplit(uri)
    if parts.scheme or parts.netloc:
        raise EmbedError(f"{kind}[{i}] is the URL {uri[:200]!r}; only files that come with "
                         "the glTF can be embedded")  # fmt: skip
    return unquote(parts.path)


def _parse(data: bytes) -> dict | None:
    try:
        gltf = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None  # not glTF JSON: the format checks say what is wrong with it
    return gltf if isinstance(gltf, dict) else None


def _embed(gltf: dict, read: Callable[[str, int, str], bytes], only=None) -> bytes:
    """Replace each external URI (those in ``only``, a set of (kind, index), if given)
    by a data: URI of ``read(kind, index, uri)``; the glTF JSON, compact."""
    for kind, i, uri in _external(gltf):
        if only is not None and (kind, i) not in only:
            continue
        item = gltf[kind][i]
        mime = "application/octet-stream"
        if kind == "images":
            mime = item.get("mimeType") or mimetypes.guess_type(uri)[0] or mime
        payload = base64.b64encode(read(kind, i, uri)).decode("ascii")
        item["uri"] = f"data:{mime};base64,{payload}"
    return json.dumps(gltf, separators=(",", ":")).encode("utf-8")


def embed_from_folder(path: Path, folder: Path | None = None) -> bytes | None:
    """The glTF at ``path`` with the files it names beside it as data: URIs.

    Returns None when it names no external file (use the file as it is). Every
    URI must be a relative path that stays inside the glTF's folder (``folder``
    when given: where a glTF unpacked from ``.gltf.gz`` came from).

    Raises
    ------
    EmbedError
        For a URL with a scheme, a path leaving the folder, or a missing file.
    """
    gltf = _parse(path.read_bytes())
    if gltf is None or not _external(gltf):
        return None
    folder = (folder or path.parent).resolve()

    def read(kind, i, uri):
        target = (folder / _relative_path(kind, i, uri)).resolve()
        if not target.is_relative_to(folder):
            raise EmbedError(f"{kind}[{i}] names {uri[:200]!r}, outside the glTF's folder")
        if not target.is_file():
            raise EmbedError(f"{kind}[{i}] names {uri[:200]!r}, which is not a file beside "
                             f"{path.name}")  # fmt: skip
        return target.read_bytes()

    return _embed(gltf, read)


def embed_from_parts(data: bytes, parts: dict[str, Path]) -> tuple[bytes, list[str]]:
    """A glTF's external files taken from the other parts of its upload.

    ``parts`` maps each part's file name (a browser sends names without folders)
    to its file. A URI is matched by its last path segment; a URI whose file is
    not among the parts keeps its URI (the door's checks then say it is not part
    of the upload).

    Returns
    -------
    (gltf bytes, names of the parts no URI named)

    Raises
    ------
    EmbedError
        For a URL with a scheme, or two URIs with the same file name.
    """
    gltf = _parse(data)
    if gltf is None:
        return data, sorted(parts)
    named: dict[str, str] = {}  # file name -> the URI that names it
    present = set()
    for kind, i, uri in _external(gltf):
        name = PurePosixPath(_relative_path(kind, i, uri)).name
        if named.setdefault(name, uri) != uri:
            raise EmbedError(f"{kind}[{i}] names {uri[:200]!r} and another URI names "
                             f"{named[name][:200]!r}: two files called {name!r} cannot both "
                             "come as parts of one upload")  # fmt: skip
        if name in parts:
            present.add((kind, i))

    def read(kind, i, uri):
        return parts[PurePosixPath(_relative_path(kind, i, uri)).name].read_bytes()

    return _embed(gltf, read, present), sorted(set(parts) - set(named))
