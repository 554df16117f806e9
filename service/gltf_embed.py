"""A local ``.gltf`` whose buffers and images are files next to it, made self-contained.

The service reads only what was uploaded: a glTF buffer or image URI that names
another file is refused (the worker never opens files beside an upload). On the
command line the user's own files are at hand, so ``salience run`` and
``salience submit`` first embed the files a ``.gltf`` names as ``data:`` URIs,
and the job then sees one self-contained glTF, as if the user had uploaded a GLB.
Standard library only.
"""

from __future__ import annotations

import base64
import json
import mimetypes
from pathlib import Path
from urllib.parse import unquote, urlsplit


class EmbedError(ValueError):
    """A resource the glTF names cannot be embedded (missing, outside its folder, a URL)."""


def external_uris(gltf: dict) -> list[tuple[str, int, str]]:
    """(kind, index, uri) of every buffer and image URI that is not a data: URI."""
    out = []
    for kind in ("buffers", "images"):
        for i, item in enumerate(gltf.get(kind) or []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                out.append((kind, i, uri))
    return out


def embed_resources(path: Path) -> bytes | None:
    """The glTF at ``path`` with its external buffers and images as data: URIs.

    Returns None when it names no external file (use the file as it is). A URI
    is a path relative to the glTF's folder (glTF 2.0, 2.8 "URIs"), percent-decoded;
    it must stay inside that folder.

    Raises
    ------
    EmbedError
        For a URL with a scheme, a path leaving the folder, or a missing file.
    """
    try:
        gltf = json.loads(path.read_bytes().decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None  # not glTF JSON: the format checks say what is wrong with it
    if not isinstance(gltf, dict):
        return None
    uris = external_uris(gltf)
    if not uris:
        return None
    folder = path.resolve().parent
    for kind, i, uri in uris:
        parts = urlsplit(uri)
        if parts.scheme or parts.netloc:
            raise EmbedError(f"{kind}[{i}] is the URL {uri[:200]!r}; only files beside the "
                             "glTF can be embedded")  # fmt: skip
        target = (folder / unquote(parts.path)).resolve()
        if not target.is_relative_to(folder):
            raise EmbedError(f"{kind}[{i}] names {uri[:200]!r}, outside the glTF's folder")
        if not target.is_file():
            raise EmbedError(f"{kind}[{i}] names {uri[:200]!r}, which is not a file beside "
                             f"{path.name}")  # fmt: skip
        item = gltf[kind][i]
        if kind == "images":
            mime = item.get("mimeType") or mimetypes.guess_type(target.name)[0]
            mime = mime or "application/octet-stream"
        else:
            mime = "application/octet-stream"
        payload = base64.b64encode(target.read_bytes()).decode("ascii")
        item["uri"] = f"data:{mime};base64,{payload}"
    return json.dumps(gltf, separators=(",", ":")).encode("utf-8")
