"""Minimal reader and writer of the GLB container (glTF 2.0 binary).

Used to inspect a glTF's JSON before trimesh parses it (external URIs, node
cycles), to post-process trimesh's GLB export, and by the door's completeness check
(``service.intake.formats``), which walks the chunks of a stored upload with
:func:`iter_chunks` without reading it whole. Standard library only. A GLB is a 12-byte header
(magic ``glTF``, version 2, total length) then chunks of ``(length, type,
data)``: a JSON chunk padded with spaces and an optional BIN chunk padded with
zeros, each to 4 bytes.

References
----------
glTF 2.0 specification, section 4.4 "Binary glTF Layout",
https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html#binary-gltf-layout
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942


class GlbChunk(NamedTuple):
    index: int
    type: int
    start: int  # byte offset of the payload
    length: int

    @property
    def name(self) -> str:
        return chunk_name(self.type)


def chunk_name(chunk_type: int) -> str:
    return {CHUNK_JSON: "JSON", CHUNK_BIN: "BIN"}.get(chunk_type, f"type 0x{chunk_type:08x}")


def iter_chunks(read: Callable[[int, int], bytes], length: int) -> Iterator[GlbChunk]:
    """The chunks of a GLB whose header declares ``length`` bytes, in file order.

    ``read(offset, size)`` returns up to ``size`` bytes from ``offset`` (a slice of the
    bytes in memory, or a read of a file). Chunks of unknown type are yielded too (the
    spec says to ignore them; callers skip them).

    Raises
    ------
    ValueError
        For a chunk header cut off by the end, or a chunk longer than what remains,
        naming the chunk.
    """
    offset, index = 12, 0
    while offset < length:
        head = read(offset, 8)
        if len(head) < 8 or offset + 8 > length:
            raise ValueError(f"GLB chunk {index} header at byte {offset} is cut off: "
                             f"{length - offset} of 8 bytes")
        chunk_length, chunk_type = struct.unpack("<II", head)
        end = offset + 8 + chunk_length
        if end > length:
            raise ValueError(
                f"GLB chunk {index} ({chunk_name(chunk_type)}) declares {chunk_length} bytes "
                f"but only {length - offset - 8} remain after byte {offset + 8}"
            )
        yield GlbChunk(index, chunk_type, offset + 8, chunk_length)
        offset, index = end, index + 1


def read_glb(data: bytes | memoryview) -> tuple[dict[str, Any], bytes | memoryview | None]:
    """Split GLB bytes into the parsed JSON and the BIN chunk.

    Parameters
    ----------
    data : bytes or memoryview
        The whole GLB file.

    Returns
    -------
    gltf : dict
        The parsed JSON chunk.
    bin : bytes, memoryview or None
        The BIN chunk's payload (with its padding), or None when absent; a slice of
        ``data`` (no copy when ``data`` is a memoryview).

    Raises
    ------
    ValueError
        When the header, a chunk length or the JSON is malformed; the message
        says which.
    """
    if len(data) < 20:
        raise ValueError(f"GLB is {len(data)} bytes, shorter than its 20-byte header")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise ValueError(f"GLB magic is {magic!r}, expected b'glTF'")
    if version != 2:
        raise ValueError(f"GLB version is {version}; only glTF 2.0 is supported")
    if length > len(data):
        raise ValueError(f"GLB header declares {length} bytes but the file has {len(data)}")
    gltf: dict[str, Any] | None = None
    binary: bytes | None = None
    for chunk in iter_chunks(lambda offset, size: data[offset:offset + size], length):
        payload = data[chunk.start:chunk.start + chunk.length]
        if gltf is None:
            if chunk.type != CHUNK_JSON:
                raise ValueError(f"GLB's first chunk is {chunk.name}, not JSON")
            gltf = json.loads(bytes(payload).decode("utf-8"))
            if not isinstance(gltf, dict):
                raise ValueError("GLB JSON chunk is not an object")
        elif chunk.type == CHUNK_BIN and binary is None:
            binary = payload
        # The spec says to ignore chunks of unknown type.
    if gltf is None:
        raise ValueError("GLB has no JSON chunk")
    return gltf, binary


def glb_parts(gltf: dict[str, Any], binary) -> list:
    """The buffers of a GLB, in file order, for writing one after the other.

    ``binary`` is the BIN payload as one buffer (bytes, bytearray, memoryview) or a
    list of them (written back to back, e.g. the BIN chunks of several files), or
    None for no BIN chunk; the payloads are not copied. ``gltf``'s
    ``buffers[0].byteLength`` must already describe them.
    """
    text = json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    parts: list = [struct.pack("<II", len(text), CHUNK_JSON), text]
    if binary is not None:
        pieces = list(binary) if isinstance(binary, list) else [binary]
        size = sum(memoryview(b).nbytes for b in pieces)
        pad = -size % 4
        parts += [struct.pack("<II", size + pad, CHUNK_BIN), *pieces, b"\0" * pad]
    total = 12 + sum(memoryview(b).nbytes for b in parts)
    return [struct.pack("<4sII", GLB_MAGIC, 2, total), *parts]


def write_glb(gltf: dict[str, Any], binary) -> bytes:
    """Assemble a GLB from its JSON and BIN payload, padding both to 4 bytes
    (:func:`glb_parts` joined).

    Parameters
    ----------
    gltf : dict
        The glTF JSON; ``buffers[0].byteLength`` must already describe ``binary``.
    binary : bytes-like, list of them, or None
        The BIN chunk payload; None writes no BIN chunk.

    Returns
    -------
    bytes
        The GLB file.
    """
    return b"".join(glb_parts(gltf, binary))
