"""Hostile inputs for the loader fuzz harness (tests/test_loader_fuzz.py and
benchmarks/fuzz_loaders.py): small valid files of every upload format, and hypothesis
strategies that mutate them the way broken exporters, truncated transfers and attackers
do (truncation, byte flips, huge or negative counts in headers, NaN/inf, out-of-range
indices, deeply nested or mistyped glTF JSON, zip archives that lie, bombs in miniature).

Each case is a :class:`Upload`: the file parts of one ``POST /v1/jobs``. The harness
sends it to the door and, separately, feeds each part to the worker's loaders.
"""

from __future__ import annotations

import base64
import contextlib
import gzip
import io
import json
import logging
import re
import resource
import signal
import struct
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from hypothesis import strategies as st

from tests.meshes import encode, sphere

ROOT = Path(__file__).resolve().parents[1]

#: Seconds one case may take before it counts as a hang (tiny inputs take milliseconds;
#: generous because the CI machine is shared).
CASE_TIMEOUT_S = 20.0


@dataclass
class Upload:
    """The file parts of one upload and what was done to them (for the report)."""

    parts: list[tuple[str, bytes]]
    kind: str
    mutation: str = "none"
    notes: list[str] = field(default_factory=list)

    def describe(self) -> str:
        sizes = ", ".join(f"{n} ({len(d)} B)" for n, d in self.parts)
        return f"{self.kind}/{self.mutation}: {sizes}"


# --- valid seeds ----------------------------------------------------------------------


def _gltf_embedded(mesh: trimesh.Trimesh) -> bytes:
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)
    return files["model.gltf"]


def _gltf_with_bin(mesh: trimesh.Trimesh) -> tuple[bytes, bytes]:
    """A .gltf naming an external buffer file, and that file (a folder upload)."""
    gltf = json.loads(_gltf_embedded(mesh))
    uri = gltf["buffers"][0]["uri"]
    data = base64.b64decode(uri.split(",", 1)[1])
    gltf["buffers"][0]["uri"] = "mesh.bin"
    return json.dumps(gltf).encode(), data


def _zip(members: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _animated_glb(mesh: trimesh.Trimesh) -> bytes:
    import tempfile

    from workers.animation.export import export_animation_glb

    v = np.asarray(mesh.vertices)
    frames = np.stack([v, v * 1.1, v * 0.9])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "anim.glb"
        export_animation_glb(frames, np.asarray(mesh.faces), np.linspace(0, 1, len(v)), path)
        return path.read_bytes()


def _strips_ply() -> bytes:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0], [1, 2, 0]], float)
    head = ("ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
            "property float z\nelement tristrips 1\nproperty list int int vertex_indices\n"
            "end_header\n")  # fmt: skip
    rows = [" ".join(f"{c:g}" for c in p) for p in v] + ["7 0 1 2 3 -1 4 5"]
    return (head + "\n".join(rows) + "\n").encode()


def seeds() -> dict[str, list[tuple[str, bytes]]]:
    """Small valid uploads, by kind: every format the door accepts, in its variants."""
    m = sphere(0)  # 12 vertices, 20 faces
    m2 = trimesh.Trimesh(np.asarray(m.vertices) * 1.5, m.faces, process=False)
    obj = encode(m, "obj")
    gltf, binary = _gltf_with_bin(m)
    return {
        "obj": [("mesh.obj", obj)],
        "ply_ascii": [("mesh.ply", trimesh.exchange.ply.export_ply(m, encoding="ascii"))],
        "ply_binary": [("mesh.ply", trimesh.exchange.ply.export_ply(m, encoding="binary"))],
        "ply_strips": [("strips.ply", _strips_ply())],
        "stl_ascii": [("mesh.stl", trimesh.exchange.stl.export_stl_ascii(m).encode())],
        "stl_binary": [("mesh.stl", trimesh.exchange.stl.export_stl(m))],
        "off": [("mesh.off", encode(m, "off"))],
        "glb": [("mesh.glb", encode(m, "glb"))],
        "glb_animated": [("anim.glb", _animated_glb(m))],
        "gltf": [("mesh.gltf", _gltf_embedded(m))],
        "gltf_parts": [("mesh.gltf", gltf), ("mesh.bin", binary)],
        "gltf_zip": [("folder.zip", _zip({"model/mesh.gltf": gltf, "model/mesh.bin": binary}))],
        "zip_frames": [("frames.zip", _zip({"f_1.obj": obj, "f_2.obj": encode(m2, "obj")}))],
        "frame_parts": [("f_1.obj", obj), ("f_2.obj", encode(m2, "obj"))],
        "gz": [("mesh.obj.gz", gzip.compress(obj))],
    }


# --- mutations ------------------------------------------------------------------------

#: Numbers that break parsers: huge counts, negative and out-of-range indices, NaN/inf,
#: overflow to inf, denormals, non-integers where integers belong.
EVIL_NUMBERS = ["-1", "0", "-2147483649", "4294967295", "18446744073709551617",
                "99999999999999999999999", "nan", "inf", "-inf", "1e308", "-1e308", "1e309",
                "1e-320", "3.5", "0x10", "", "1e6", "2000000000"]  # fmt: skip
EVIL_U32 = [0, 1, 0xFFFFFFFF, 0x7FFFFFFF, 0x80000000, 1 << 20, 1 << 28, 3]
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _truncate(draw, data: bytes) -> tuple[bytes, str]:
    cut = draw(st.integers(0, max(len(data) - 1, 0)))
    return data[:cut], f"truncated at {cut}"


def _flip(draw, data: bytes) -> tuple[bytes, str]:
    if not data:
        return data, "flip (empty)"
    b = bytearray(data)
    n = draw(st.integers(1, 8))
    for _ in range(n):
        i = draw(st.integers(0, len(b) - 1))
        b[i] = draw(st.integers(0, 255))
    return bytes(b), f"{n} bytes overwritten"


def _splice(draw, data: bytes) -> tuple[bytes, str]:
    i = draw(st.integers(0, len(data)))
    junk = draw(st.sampled_from([b"\0" * 64, b"\xff" * 64, b"\n" * 200, b"-1 ", b" nan",
                                 b"\r", b"}", b"{", b"end_header\n", b"solid x\n",
                                 b"facet normal 0 0 0\n", b"f 1 2 99999\n", b"v 1e999 0 0\n"]))
    dup = draw(st.booleans())
    out = data[:i] + junk + data[i:] if not dup else data[:i] + data[i:] * 2
    return out, f"spliced {len(junk) if not dup else 'duplicate tail'} at {i}"


def _numbers(draw, data: bytes) -> tuple[bytes, str]:
    """Replace a number in the text (a count, a coordinate, an index) with an evil one."""
    hits = list(_NUMBER.finditer(data[:65536]))
    if not hits:
        return _flip(draw, data)
    k = draw(st.integers(1, 3))
    out, what = data, []
    for _ in range(k):
        hits = list(_NUMBER.finditer(out[:65536]))
        if not hits:
            break
        h = hits[draw(st.integers(0, min(len(hits), 400) - 1))]
        evil = draw(st.sampled_from(EVIL_NUMBERS)).encode()
        out = out[: h.start()] + evil + out[h.end():]
        what.append(f"{h.group().decode()}→{evil.decode() or '∅'}")
    return out, "numbers " + ", ".join(what)


def _binary_fields(draw, data: bytes) -> tuple[bytes, str]:
    """Overwrite a little-endian u32 at a header offset (counts, lengths) or a float."""
    if len(data) < 24:
        return _flip(draw, data)
    off = draw(st.sampled_from([8, 12, 16, 80, 84, 88, 0]) | st.integers(0, len(data) - 4))
    off = min(off, len(data) - 4)
    if draw(st.booleans()):
        val = struct.pack("<I", draw(st.sampled_from(EVIL_U32)))
        what = f"u32 at {off} = {struct.unpack('<I', val)[0]}"
    else:
        f = draw(st.sampled_from([float("nan"), float("inf"), -float("inf"), 3e38, -0.0]))
        val, what = struct.pack("<f", f), f"f32 at {off} = {f}"
    return data[:off] + val + data[off + 4:], what


def _deep(depth: int, leaf="[]") -> str:
    return "[" * depth + leaf + "]" * depth


def _gltf_json_mutation(draw, gltf: dict) -> tuple[dict | str, str]:
    """Structural damage to a glTF JSON document (returns JSON text for deep nesting)."""
    choice = draw(st.sampled_from([
        "deep", "count", "offset", "index", "component", "drop", "type", "cycle", "uri",
        "mode", "version", "accessor_type", "sparse", "huge_buffer", "nodes_matrix",
        *(["animation"] * 4 if gltf.get("animations") else []),
    ]))
    g = json.loads(json.dumps(gltf))
    acc = g.get("accessors") or [{}]
    a = acc[draw(st.integers(0, len(acc) - 1))]
    if choice == "deep":
        depth = draw(st.sampled_from([200, 2000, 20000, 100000]))
        key = draw(st.sampled_from(["extras", "extensions", "nodes", "meshes", "asset"]))
        text = json.dumps(g)
        return text[:-1] + f', "{key}x": ' + _deep(depth) + "}", f"nesting {depth} at {key}"
    if choice == "count":
        a["count"] = draw(st.sampled_from([0, -1, 10**9, 2**31, 2**64, 1.5, "3"]))
    elif choice == "offset":
        bv = (g.get("bufferViews") or [{}])[0]
        bv[draw(st.sampled_from(["byteOffset", "byteLength", "byteStride"]))] = draw(
            st.sampled_from([-4, 0, 3, 10**12, 2**63, None]))
    elif choice == "index":
        prim = g["meshes"][0]["primitives"][0]
        key = draw(st.sampled_from(["indices", "material"]))
        prim[key] = draw(st.sampled_from([-1, 99, 2**40]))
        prim["attributes"]["POSITION"] = draw(st.sampled_from([0, 1, -1, 99]))
    elif choice == "component":
        a["componentType"] = draw(st.sampled_from([0, 5120, 5121, 5122, 5125, 5126, 5130, 9999]))
    elif choice == "drop":
        key = draw(st.sampled_from(["accessors", "bufferViews", "buffers", "meshes", "nodes",
                                    "scenes", "asset", "scene"]))
        g.pop(key, None)
    elif choice == "type":
        key = draw(st.sampled_from(["accessors", "bufferViews", "meshes", "nodes", "scenes",
                                    "buffers"]))
        g[key] = draw(st.sampled_from([{}, "x", 7, [None], [[]], [{"a": 1}]]))
    elif choice == "cycle":
        g["nodes"] = [{"children": [1], "mesh": 0}, {"children": [0]}]
    elif choice == "uri":
        g.setdefault("buffers", [{}])[0]["uri"] = draw(st.sampled_from([
            "data:application/octet-stream;base64,!!!", "data:,", "../../etc/passwd",
            "file:///etc/passwd", "http://example.com/x.bin", "data:application/gltf-buffer;"
            "base64," + "A" * 7]))
    elif choice == "mode":
        g["meshes"][0]["primitives"][0]["mode"] = draw(st.sampled_from([0, 1, 3, 5, 6, 7, -1]))
    elif choice == "version":
        g["asset"] = draw(st.sampled_from([{"version": "1.0"}, {"version": 2}, {}, "2.0", None]))
    elif choice == "accessor_type":
        a["type"] = draw(st.sampled_from(["SCALAR", "VEC2", "MAT4", "VEC9", 3]))
    elif choice == "sparse":
        a["sparse"] = {"count": draw(st.sampled_from([1, 10**8])),
                       "indices": {"bufferView": 0, "componentType": 5125},
                       "values": {"bufferView": 0}}
    elif choice == "huge_buffer":
        g["buffers"][0]["byteLength"] = draw(st.sampled_from([2**40, -1, 0]))
    elif choice == "animation":
        # Samplers, channels and morph targets: what gltf_anim.sample_animation reads.
        anim = g["animations"][0]
        sampler, channel = anim["samplers"][0], anim["channels"][0]
        prim = g["meshes"][0]["primitives"][0]
        what = draw(st.sampled_from(["input", "output", "interpolation", "sampler", "node",
                                     "path", "targets", "weights", "times", "empty"]))
        if what in ("input", "output"):
            sampler[what] = draw(st.sampled_from([-1, 0, 4, 99, "7", None]))
        elif what == "interpolation":
            sampler[what] = draw(st.sampled_from(["STEP", "CUBICSPLINE", "BOGUS", 3]))
        elif what == "sampler":
            channel["sampler"] = draw(st.sampled_from([-1, 1, 99, None]))
        elif what == "node":
            channel["target"]["node"] = draw(st.sampled_from([-1, 5, 99, "0"]))
        elif what == "path":
            channel["target"]["path"] = draw(st.sampled_from(
                ["translation", "rotation", "scale", "bogus", None]))
        elif what == "targets":
            prim["targets"] = draw(st.sampled_from(
                [[], [{}], [{"POSITION": 99}], [{"POSITION": 4}], "x", [{"POSITION": 0}] * 9]))
        elif what == "weights":
            g["meshes"][0]["weights"] = draw(st.sampled_from([[], [1.0] * 9, ["a"], None]))
        elif what == "times":
            a_in = g["accessors"][sampler["input"]]
            a_in["count"] = draw(st.sampled_from([0, 1, 2, 10**6]))
        else:
            g["animations"] = draw(st.sampled_from([[], [{}], [{"samplers": [], "channels": []}]]))
        choice = f"animation {what}"
    elif choice == "nodes_matrix":
        g.setdefault("nodes", [{"mesh": 0}])[0]["matrix"] = draw(st.sampled_from(
            [[0] * 16, [float("nan")] * 16, [1e308] * 16, [1, 2, 3]]))
    return g, choice


def _glb_pack(gltf: dict | str, binary: bytes | None) -> bytes:
    text = gltf if isinstance(gltf, str) else json.dumps(gltf)
    js = text.encode()
    js += b" " * (-len(js) % 4)
    out = struct.pack("<II", len(js), 0x4E4F534A) + js
    if binary is not None:
        binary += b"\0" * (-len(binary) % 4)
        out += struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(out)) + out


def _mutate_gltf(draw, name: str, data: bytes) -> tuple[bytes, str]:
    from workers.mesh.gltf_container import read_glb

    if name.endswith(".glb"):
        gltf, binary = read_glb(data)
        g, what = _gltf_json_mutation(draw, gltf)
        return _glb_pack(g, binary), "glTF JSON " + what
    g, what = _gltf_json_mutation(draw, json.loads(data))
    return (g if isinstance(g, str) else json.dumps(g)).encode(), "glTF JSON " + what


def _mutate_zip(draw, members: dict[str, bytes]) -> tuple[bytes, str]:
    """Archives that break the rules: paths, bombs in miniature, lying headers, mixes."""
    choice = draw(st.sampled_from(["traversal", "bomb", "many", "mixed", "mismatch",
                                   "garbage_member", "lying_size", "encrypted", "empty",
                                   "stored_bomb", "nested_zip", "dirs_only"]))
    m = dict(members)
    first = next(iter(m))
    if choice == "traversal":
        m[draw(st.sampled_from(["../evil.obj", "/abs.obj", "C:/x.obj", "a\\b.obj",
                                "x\0.obj"]))] = m[first]
    elif choice == "bomb":
        m["f_3.obj"] = b"#" * draw(st.sampled_from([2 << 20, 8 << 20]))  # 1000:1 and more
    elif choice == "stored_bomb":
        return _zip({**m, "f_3.obj": b"v 0 0 0\n" * (1 << 15)}, zipfile.ZIP_STORED), choice
    elif choice == "many":
        for i in range(draw(st.sampled_from([50, 2001, 8001]))):
            m[f"x/{i}.txt"] = b""
    elif choice == "mixed":
        m["f_9.ply"] = trimesh.exchange.ply.export_ply(sphere(0), encoding="ascii")
    elif choice == "mismatch":
        m["f_3.obj"] = encode(sphere(1), "obj")
    elif choice == "garbage_member":
        m["f_0.obj"] = bytes(range(256))
    elif choice == "empty":
        m = {"readme.txt": b"hi"}
    elif choice == "nested_zip":
        m = {"inner.zip": _zip(m), "f.obj": b""}
    elif choice == "dirs_only":
        m = {"a/": b"", "a/b/": b""}
    data = _zip(m)
    if choice == "lying_size":
        # Declare a smaller uncompressed size in the central directory than the member has.
        cd = data.rfind(b"PK\x01\x02")
        if cd >= 0:
            data = data[: cd + 24] + struct.pack("<I", 5) + data[cd + 28:]
    elif choice == "encrypted":
        cd = data.find(b"PK\x01\x02")
        if cd >= 0:
            flags = struct.unpack_from("<H", data, cd + 8)[0] | 1
            data = data[: cd + 8] + struct.pack("<H", flags) + data[cd + 10:]
    return data, "zip " + choice


_BYTE_MUTATIONS = {"truncate": _truncate, "flip": _flip, "splice": _splice,
                   "numbers": _numbers, "binary": _binary_fields}


@st.composite
def synthetic_obj(draw) -> Upload:
    """An OBJ written from drawn arrays: NaN/inf/huge/collinear vertices, any face indices."""
    n = draw(st.integers(0, 12))
    coords = st.one_of(st.floats(-10, 10), st.sampled_from(
        [0.0, 1e308, -1e308, 1e-308, 1e300, float("nan"), float("inf")]))
    verts = draw(st.lists(st.tuples(coords, coords, coords), min_size=n, max_size=n))
    idx = st.integers(-n - 2, n + 2)
    faces = draw(st.lists(st.lists(idx, min_size=3, max_size=5), max_size=16))
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in verts]
    lines += ["f " + " ".join(str(i) for i in f) for f in faces]
    return Upload([("synthetic.obj", ("\n".join(lines) + "\n").encode())], "obj_synthetic",
                  f"{n} vertices, {len(faces)} faces")


@st.composite
def uploads(draw, seed_table: dict[str, list[tuple[str, bytes]]]) -> Upload:
    """One hostile upload: a seed of some kind, one part mutated in one way (or none)."""
    kinds = sorted(seed_table)
    kind = draw(st.sampled_from([*kinds, "obj_synthetic"]))
    if kind == "obj_synthetic":
        return draw(synthetic_obj())
    parts = list(seed_table[kind])
    k = draw(st.integers(0, len(parts) - 1))
    name, data = parts[k]
    options = ["none", *_BYTE_MUTATIONS]
    if name.endswith((".glb", ".gltf")):
        options += ["gltf", "gltf", "gltf"]
    if kind in ("zip_frames", "gltf_zip"):
        options += ["zip", "zip"]
    if kind == "gz":
        options += ["gz_bomb", "gz_garbage", "gz_double"]
    mutation = draw(st.sampled_from(options))
    if mutation == "none":
        what = "none"
    elif mutation == "gltf":
        data, what = _mutate_gltf(draw, name, data)
    elif mutation == "zip":
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = {i.filename: zf.read(i) for i in zf.infolist()}
        data, what = _mutate_zip(draw, members)
    elif mutation == "gz_bomb":
        data, what = gzip.compress(b"v 0 0 0\n" * (draw(st.sampled_from([1, 3])) << 20)), "gz bomb"
    elif mutation == "gz_garbage":
        data, what = gzip.compress(bytes(range(256)) * 16), "gz of garbage"
    elif mutation == "gz_double":
        data, what = gzip.compress(data), "gz of gz"
    else:
        data, what = _BYTE_MUTATIONS[mutation](draw, data)
    parts[k] = (name, data)
    return Upload(parts, kind, what)


# --- bounds on one case ---------------------------------------------------------------


class CaseTimeout(BaseException):
    """A case ran past :data:`CASE_TIMEOUT_S` (a hang). BaseException so that no loader's
    ``except Exception`` swallows it."""


@contextlib.contextmanager
def bounded(seconds: float = CASE_TIMEOUT_S):
    """Raise :class:`CaseTimeout` in the main thread after ``seconds`` (SIGALRM; the
    previous handler, e.g. pytest-timeout's, is restored)."""
    def _fire(signum, frame):
        raise CaseTimeout(f"case ran longer than {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, _fire)
    old_timer = signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if old_timer[0]:
            signal.setitimer(signal.ITIMER_REAL, *old_timer)


@contextlib.contextmanager
def memory_cap(extra_bytes: int = 4 << 30):
    """Cap the address space at its current size plus ``extra_bytes``, so that a tiny file
    whose header asks for gigabytes fails with MemoryError (a finding) instead of
    swapping a shared machine."""
    with open("/proc/self/statm") as fh:
        current = int(fh.read().split()[0]) * resource.getpagesize()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = current + extra_bytes
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# --- running one case -----------------------------------------------------------------

#: What each side may raise or answer for bad input; anything else is a finding.
DOOR_STATUSES = {202, 400, 413, 415, 422}


@dataclass
class Finding:
    where: str  # "door" or "worker"
    case: str
    symptom: str


class _ServerErrors(logging.Handler):
    """Collects the exceptions the service logs (its 500 body names none, rightly)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.seen: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            self.seen.append(f"{type(exc).__name__} at {_where(exc)}: {str(exc)[:200]}")


_SERVER_ERRORS = _ServerErrors()
logging.getLogger("salience.service").addHandler(_SERVER_ERRORS)


def door_outcome(client, upload: Upload) -> tuple[int, dict | None, Finding | None]:
    """POST the upload (with a fixed small spec); a 5xx, an undocumented status or a 4xx
    without the error body is a finding."""
    files = [("file", (n, d)) for n, d in upload.parts]
    _SERVER_ERRORS.seen.clear()
    with bounded():
        r = client.post("/v1/jobs", files=files, data={"spec": '{"cache": false}'})
    try:
        body = r.json()
    except ValueError:
        body = None
    problem = None
    if r.status_code not in DOOR_STATUSES:
        logged = "; ".join(_SERVER_ERRORS.seen) or "nothing logged"
        problem = f"HTTP {r.status_code} ({logged}): {r.text[:160]}"
    elif r.status_code != 202 and not (
            isinstance(body, dict) and set(body) == {"error"}
            and {"code", "message"} <= set(body["error"])):
        problem = f"HTTP {r.status_code} without the error body: {r.text[:300]}"
    finding = Finding("door", upload.describe(), problem) if problem else None
    return r.status_code, body, finding


def _format_of(name: str) -> str | None:
    suffix = name.rsplit(".", 1)[-1].lower() if "." in name else ""
    return suffix if suffix in ("obj", "ply", "stl", "off", "glb", "gltf", "zip") else None


def _where(exc: BaseException) -> str:
    """The innermost project frame of the traceback (file:line)."""
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if f.filename.startswith(str(ROOT)) and "/tests/" not in f.filename]
    f = (ours or frames)[-1]
    return f"{Path(f.filename).relative_to(ROOT) if ours else Path(f.filename).name}:{f.lineno}"


def worker_load(path, fmt: str) -> str:
    """What a worker does with an input before any saliency method: load (as a mesh and,
    for glTF and zip, as an animation) and prepare the surface. Returns the outcome."""
    from workers.animation.frames import load_animation
    from workers.mesh.load import load_mesh
    from workers.mesh.repair import prepare_surface

    if fmt == "zip":
        base = load_animation(path, "zip").base
    else:
        base = load_mesh(path, fmt).input
        if fmt in ("glb", "gltf"):
            load_animation(path, fmt, keyframes=True)
    prepare_surface(base)
    return "loaded"


def worker_outcome(path, fmt: str, case: str) -> tuple[str, Finding | None]:
    """Run :func:`worker_load`; MeshError is the only acceptable failure."""
    from workers.mesh.errors import MeshError

    try:
        with bounded():
            return worker_load(path, fmt), None
    except MeshError as exc:
        return exc.code, None
    except CaseTimeout as exc:
        return "hang", Finding("worker", f"{case} as {fmt}", str(exc))
    except MemoryError as exc:  # a tiny file asking for gigabytes (see memory_cap)
        return "memory", Finding("worker", f"{case} as {fmt}", f"MemoryError: {exc}")
    except Exception as exc:  # noqa: BLE001 - what the harness looks for
        return "crash", Finding("worker", f"{case} as {fmt}",
                                f"{type(exc).__name__} at {_where(exc)}: {str(exc)[:300]}")


def run_case(client, store, upload: Upload, tmp) -> tuple[list[str], list[Finding]]:
    """The door, then the worker on what the door stored (if it took the upload) and on
    every raw mesh part (as ``salience run`` would read it). Returns outcomes, findings."""
    status, body, finding = door_outcome(client, upload)
    outcomes, findings = [f"door {status}"], [finding] if finding else []
    targets = []
    if status == 202:
        rec = store.get(body["id"], None)
        targets.append((Path(rec["input_path"]), rec["input_format"], "stored"))
    for i, (name, data) in enumerate(upload.parts):
        fmt = _format_of(name)
        if fmt is not None:
            p = Path(tmp) / f"part{i}.{fmt}"
            p.write_bytes(data)
            targets.append((p, fmt, "part"))
    for path, fmt, what in targets:
        outcome, finding = worker_outcome(path, fmt, f"{upload.describe()} [{what}]")
        outcomes.append(f"worker {outcome}")
        if finding:
            findings.append(finding)
    return outcomes, findings
