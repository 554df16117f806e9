"""Minimal reader and writer of the GLB container (glTF 2.0 binary).

Used to inspect a glTF's JSON before trimesh parses it (external URIs, node
cycles) and to post-process trimesh's GLB export. A GLB is a 12-byte header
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
from typing import Any

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942


def read_glb(data: bytes) -> tuple[dict[str, Any], bytes | None]:
    """Split GLB bytes into the parsed JSON and the BIN chunk.

    Parameters
    ----------
    data : bytes
        The whole GLB file.

    Returns
    -------
    gltf : dict
        The parsed JSON chunk.
    bin : bytes or None
        The BIN chunk's payload (with its padding), or None when absent.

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
    offset = 12
    gltf: dict[str, Any] | None = None
    binary: bytes | None = None
    while offset + 8 <= length:
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        start, end = offset + 8, offset + 8 + chunk_length
        if end > length:
            raise ValueError(
                f"GLB chunk at byte {offset} declares {chunk_length} bytes but only "
                f"{length - start} remain"
            )
        if gltf is None:
            if chunk_type != CHUNK_JSON:
                raise ValueError("GLB's first chunk is not JSON")
            gltf = json.loads(data[start:end].decode("utf-8"))
            if not isinstance(gltf, dict):
                raise ValueError("GLB JSON chunk is not an object")
        elif chunk_type == CHUNK_BIN and binary is None:
            binary = data[start:end]
        # The spec says to ignore chunks of unknown type.
        offset = end
    if gltf is None:
        raise ValueError("GLB has no JSON chunk")
    return gltf, binary


def write_glb(gltf: dict[str, Any], binary: bytes | None) -> bytes:
    """Assemble a GLB from its JSON and BIN payload, padding both to 4 bytes.

    Parameters
    ----------
    gltf : dict
        The glTF JSON; ``buffers[0].byteLength`` must already describe ``binary``.
    binary : bytes or None
        The BIN chunk payload; None writes no BIN chunk.

    Returns
    -------
    bytes
        The GLB file.
    """
    text = json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks = [struct.pack("<II", len(text), CHUNK_JSON), text]
    if binary is not None:
        payload = bytes(binary) + b"\0" * (-len(binary) % 4)
        chunks += [struct.pack("<II", len(payload), CHUNK_BIN), payload]
    body = b"".join(chunks)
    return struct.pack("<4sII", GLB_MAGIC, 2, 12 + len(body)) + body
