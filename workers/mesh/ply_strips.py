"""PLY files whose faces are triangle strips (``element tristrips``).

Older scanner and repository PLY files (the Stanford repository's *igea*, for
one) store their surface as triangle strips: one list of vertex indices per
strip, ``-1`` restarting the strip. trimesh reads only ``element face``: it
loads such a file as a point cloud, and fails outright ("PLY is unexpected
length!") on a binary file with strips of different lengths. So before trimesh
sees the bytes, :func:`expand_tristrips` rewrites the strips as an ordinary
``element face`` of triangles and leaves every other element byte for byte as
it was (vertex properties, colours and any later element are still trimesh's
to read).
"""

from __future__ import annotations

import numpy as np

#: PLY scalar types and their numpy codes (PLY 1.0 names and the sized aliases).
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


class _Element:
    def __init__(self, name: str, count: int):
        self.name, self.count = name, count
        self.props: list[tuple] = []  # ("scalar", type) or ("list", count type, item type)


def _header(data: bytes) -> tuple[str, list[_Element], int]:
    end = data.find(b"end_header")
    if end < 0:
        raise ValueError("PLY header has no end_header line")
    body = data.find(b"\n", end) + 1
    if body == 0:
        raise ValueError("PLY header has no line break after end_header")
    fmt, elements = "", []
    for raw in data[:end].splitlines():
        words = raw.split()
        if not words:
            continue
        key = words[0]
        if key == b"format" and len(words) >= 2:
            fmt = words[1].decode("ascii", "replace")
        elif key == b"element" and len(words) == 3:
            elements.append(_Element(words[1].decode("ascii", "replace"), int(words[2])))
        elif key == b"property" and elements:
            if words[1] == b"list" and len(words) == 5:
                elements[-1].props.append(("list", _type(words[2]), _type(words[3])))
            elif len(words) == 3:
                elements[-1].props.append(("scalar", _type(words[1])))
            else:
                raise ValueError(f"PLY property line {raw[:80]!r} is malformed")
    return fmt, elements, body


def _type(word: bytes) -> str:
    name = word.decode("ascii", "replace")
    if name not in _TYPES:
        raise ValueError(f"PLY property type {name!r} is not a PLY type")
    return _TYPES[name]


def strip_triangles(strips: list[np.ndarray]) -> np.ndarray:
    """Triangles of triangle strips, as OpenGL draws them.

    Each strip ``s`` gives the triangles ``(s[k], s[k+1], s[k+2])`` for even k and
    ``(s[k+1], s[k], s[k+2])`` for odd k (so all share the first one's
    orientation); a negative index ends a run and the next run starts again at
    even parity. Triangles with a repeated vertex (the zero-area joins between
    strips) are dropped.
    """
    parts = []
    for strip in strips:
        s = np.asarray(strip, dtype=np.int64).ravel()
        if len(s) < 3:
            continue
        # Index of each entry within its run (runs split at negative entries).
        restart = np.flatnonzero(s < 0)
        run_start = np.zeros(len(s), dtype=np.int64)
        run_start[restart[restart + 1 < len(s)] + 1] = restart[restart + 1 < len(s)] + 1
        run_start = np.maximum.accumulate(run_start)
        k = np.arange(len(s) - 2)
        ok = (s[k] >= 0) & (s[k + 1] >= 0) & (s[k + 2] >= 0)
        k = k[ok]
        odd = ((k - run_start[k]) % 2).astype(bool)
        a = np.where(odd, s[k + 1], s[k])
        b = np.where(odd, s[k], s[k + 1])
        tri = np.stack([a, b, s[k + 2]], axis=1)
        keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
        parts.append(tri[keep])
    return np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)


def _binary_row_size(el: _Element) -> int | None:
    if any(p[0] == "list" for p in el.props):
        return None
    return sum(np.dtype(p[1]).itemsize for p in el.props)


def _read_binary_strips(data: bytes, offset: int, el: _Element, order: str):
    count_t = np.dtype(order + el.props[0][1])
    item_t = np.dtype(order + el.props[0][2])
    strips = []
    for _ in range(el.count):
        if offset + count_t.itemsize > len(data):
            raise ValueError("PLY tristrips element is truncated")
        n = int(np.frombuffer(data, count_t, 1, offset)[0])
        offset += count_t.itemsize
        if n < 0 or offset + n * item_t.itemsize > len(data):
            raise ValueError("PLY tristrips element is truncated")
        strips.append(np.frombuffer(data, item_t, n, offset))
        offset += n * item_t.itemsize
    return strips, offset


def expand_tristrips(data: bytes) -> bytes:
    """``data`` with an ``element tristrips`` rewritten as ``element face``.

    Returns ``data`` itself when it declares no ``tristrips`` element, or when
    it also has a ``face`` element (trimesh reads that one). Raises ValueError
    (reported as an unparseable PLY) for a strip element this cannot read: one
    that is not a single list property, or that follows an element with list
    properties in a binary file.
    """
    if b"tristrips" not in data[: data.find(b"end_header") + 1]:
        return data
    fmt, elements, body = _header(data)
    names = [e.name for e in elements]
    if "tristrips" not in names or "face" in names:
        return data
    at = names.index("tristrips")
    el = elements[at]
    if len(el.props) != 1 or el.props[0][0] != "list":
        raise ValueError("PLY tristrips element must have exactly one list property")
    if np.dtype(el.props[0][2]).kind not in "iu":
        raise ValueError("PLY tristrips vertex indices must be integers")

    if fmt == "ascii":
        lines = data[body:].splitlines(keepends=True)
        before = sum(e.count for e in elements[:at])
        if len(lines) < before + el.count:
            raise ValueError("PLY tristrips element is truncated")
        strips = []
        for line in lines[before : before + el.count]:
            values = np.array(line.split(), dtype=np.int64)
            if len(values) == 0 or len(values) != values[0] + 1:
                raise ValueError(f"PLY tristrips line {line[:80]!r} does not hold its count")
            strips.append(values[1:])
        faces = strip_triangles(strips)
        face_block = b"".join(b"3 %d %d %d\n" % tuple(f) for f in faces.tolist())
        head_block = b"".join(lines[:before])
        tail_block = b"".join(lines[before + el.count :])
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        offset = body
        for prev in elements[:at]:
            size = _binary_row_size(prev)
            if size is None:
                raise ValueError(
                    f"PLY tristrips after element {prev.name!r}, which has list properties, "
                    "is not supported"
                )
            offset += size * prev.count
        strips, end = _read_binary_strips(data, offset, el, order)
        faces = strip_triangles(strips)
        rows = np.empty(len(faces), dtype=[("n", "u1"), ("v", order + "i4", (3,))])
        rows["n"], rows["v"] = 3, faces
        face_block = rows.tobytes()
        head_block = data[body:offset]
        tail_block = data[end:]
    else:
        raise ValueError(f"PLY format {fmt!r} is not ascii or binary")

    return _rewrite_header(data[:body], len(faces)) + head_block + face_block + tail_block


def _rewrite_header(head: bytes, faces: int) -> bytes:
    """The header with the tristrips element's lines replaced by a face element's."""
    out, inside = [], False
    for raw in head.splitlines():
        words = raw.split()
        if words[:1] == [b"element"]:
            inside = len(words) > 1 and words[1] == b"tristrips"
            if inside:
                out += [b"element face %d" % faces, b"property list uchar int vertex_indices"]
                continue
        elif words[:1] != [b"property"]:
            inside = False
        if not inside:
            out.append(raw)
    return b"\n".join(out) + b"\n"
