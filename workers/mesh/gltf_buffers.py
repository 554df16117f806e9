"""Build a glTF's one binary buffer from numpy arrays: buffer views and accessors
(glTF 2.0 sec. 3.6: each view 4-byte aligned; FLOAT or UNSIGNED_INT components), for
the GLBs written without trimesh (``animation.glb``, ``integrated.glb``)."""

from __future__ import annotations

from typing import Any

import numpy as np

FLOAT, UNSIGNED_INT = 5126, 5125
#: bufferView.target values (glTF 2.0 sec. 5.11).
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class BufferBuilder:
    """``add`` appends one array as a view + accessor and returns the accessor index;
    ``blob``, ``views`` and ``accessors`` then go into the glTF (:meth:`finish`)."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add(self, array: np.ndarray, kind: str, target: int | None = None,
            bounds: bool = False) -> int:
        """``array`` (float32 or uint32) as an accessor of ``kind`` (``"SCALAR"``,
        ``"VEC3"``, ...), with min/max where ``bounds`` (POSITION requires them)."""
        data = np.ascontiguousarray(array)
        self.blob += b"\0" * (-len(self.blob) % 4)
        view: dict[str, Any] = {"buffer": 0, "byteOffset": len(self.blob),
                                "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += data.tobytes()
        self.views.append(view)
        acc: dict[str, Any] = {
            "bufferView": len(self.views) - 1,
            "componentType": UNSIGNED_INT if data.dtype == np.uint32 else FLOAT,
            "count": int(len(data)),
            "type": kind,
        }
        if bounds:
            flat = data.reshape(len(data), -1)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def finish(self, gltf: dict[str, Any]) -> bytes:
        """Put the accessors, views and buffer into ``gltf``; the BIN payload."""
        gltf["accessors"] = self.accessors
        gltf["bufferViews"] = self.views
        gltf["buffers"] = [{"byteLength": len(self.blob)}]
        return bytes(self.blob)
