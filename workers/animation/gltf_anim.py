"""Sample a glTF 2.0 animation (morph targets and/or skins) into vertex positions per frame.

trimesh reads a glTF's meshes but not its animations, so this module evaluates them
itself, following the glTF 2.0 specification: node TRS animation (sec. 3.11, LINEAR
with quaternion slerp, STEP, CUBICSPLINE), morph targets (sec. 3.7.2.2: position =
base + Σ weight_i · target_i) and skins (sec. 3.7.3: position = Σ_j w_j · (world(joint_j)
· inverseBind_j) · p; the skinned mesh node's own transform is ignored).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field

import numpy as np

from workers.mesh.errors import MeshError

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
               5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM_DIV = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


@dataclass
class SampledAnimation:
    frames: np.ndarray  # (F, n, 3) float64
    faces: np.ndarray  # (m, 3) int64
    times: np.ndarray  # (F,) seconds
    colours: np.ndarray | None  # (n, 3) in [0, 1] (sRGB as stored) or None
    notes: list[str] = field(default_factory=list)


class _Reader:
    def __init__(self, gltf: dict, binary: bytes | None):
        self.gltf = gltf
        self.buffers = []
        for i, buf in enumerate(gltf.get("buffers") or []):
            uri = buf.get("uri")
            if uri is None:
                self.buffers.append(binary or b"")
            elif isinstance(uri, str) and uri.startswith("data:") and "," in uri:
                self.buffers.append(base64.b64decode(uri.split(",", 1)[1]))
            else:
                raise MeshError("external_resource", f"glTF buffers[{i}] is not embedded")

    def accessor(self, index: int) -> np.ndarray:
        acc = self.gltf["accessors"][index]
        dtype = np.dtype(_COMPONENTS[acc["componentType"]])
        width, count = _WIDTH[acc["type"]], int(acc["count"])
        out = np.zeros((count, width), dtype=np.float64)
        if "bufferView" in acc:
            view = self.gltf["bufferViews"][acc["bufferView"]]
            data = self.buffers[view["buffer"]]
            start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            stride = view.get("byteStride") or dtype.itemsize * width
            need = start + stride * (count - 1) + dtype.itemsize * width if count else start
            if need > len(data):
                raise MeshError("unparseable_mesh", f"glTF accessor {index} runs past its buffer")
            raw = np.ndarray((count, width), dtype=dtype.newbyteorder("<"),
                             buffer=data, offset=start, strides=(stride, dtype.itemsize))
            out[:] = raw
        if acc.get("normalized") and acc["componentType"] in _NORM_DIV:
            out = np.maximum(out / _NORM_DIV[acc["componentType"]], -1.0)
        if "sparse" in acc:
            sp = acc["sparse"]
            idx = self._raw(sp["indices"], sp["count"], 1).ravel().astype(np.int64)
            vals = self._raw(sp["values"], sp["count"], width, acc["componentType"])
            out[idx] = vals
        return out

    def _raw(self, part: dict, count: int, width: int, ctype: int | None = None) -> np.ndarray:
        view = self.gltf["bufferViews"][part["bufferView"]]
        dtype = np.dtype(_COMPONENTS[ctype if ctype is not None else part["componentType"]])
        start = view.get("byteOffset", 0) + part.get("byteOffset", 0)
        buf = self.buffers[view["buffer"]]
        return np.frombuffer(buf, dtype=dtype.newbyteorder("<"), count=count * width,
                             offset=start).reshape(count, width).astype(np.float64)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / (np.linalg.norm(q) or 1.0)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _trs(t, r, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(np.asarray(r, float)) * np.asarray(s, float)[None, :]
    m[:3, 3] = t
    return m


def _slerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + u * (b - a)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - u) * th) * a + np.sin(u * th) * b) / np.sin(th)
    return q / (np.linalg.norm(q) or 1.0)


def _sample(times: np.ndarray, values: np.ndarray, interp: str, t: float, path: str):
    """Value of one sampler at time t (clamped to its range)."""
    if interp == "CUBICSPLINE":  # (in-tangent, value, out-tangent) triplets: use the values
        values = values.reshape(len(times), 3, -1)[:, 1]
    values = values.reshape(len(times), -1)
    if t <= times[0] or len(times) == 1:
        return values[0]
    if t >= times[-1]:
        return values[-1]
    k = int(np.searchsorted(times, t, side="right")) - 1
    if interp == "STEP":
        return values[k]
    u = (t - times[k]) / (times[k + 1] - times[k])
    if path == "rotation":
        return _slerp(values[k], values[k + 1], u)
    return (1 - u) * values[k] + u * values[k + 1]


def has_animation(gltf: dict) -> bool:
    """True when the glTF has an animation and a mesh with morph targets or a skin."""
    if not gltf.get("animations"):
        return False
    meshes = gltf.get("meshes") or []
    morph = any(p.get("targets") for m in meshes for p in m.get("primitives", []))
    skinned = any("skin" in n and "mesh" in n for n in gltf.get("nodes") or [])
    return morph or skinned or bool(gltf.get("animations"))


def sample_animation(
    gltf: dict, binary: bytes | None, *, fps: float = 30.0, keyframes: bool = False,
    max_frames: int = 600, animation: int = 0,
) -> SampledAnimation:
    """Vertex positions of every triangle primitive of the default scene at sampled times.

    Parameters
    ----------
    gltf, binary
        The parsed JSON and the GLB BIN chunk (None for a .gltf with data: URIs).
    fps : float
        Sampling rate when ``keyframes`` is False (default 30 frames per second).
    keyframes : bool
        Sample at the union of the animation's keyframe times instead.
    max_frames : int
        Cap: only the first ``max_frames`` samples are kept (a note says so).
    animation : int
        Which of the file's animations to play (the first by default).
    """
    reader = _Reader(gltf, binary)
    notes: list[str] = []
    nodes = gltf.get("nodes") or []
    anims = gltf.get("animations") or []
    anim = anims[animation] if anims else {"channels": [], "samplers": []}
    if len(anims) > 1:
        notes.append(f"the file has {len(anims)} animations; sampled the first "
                     f"({anim.get('name', 'unnamed')!r})")
    samplers = []
    for s in anim.get("samplers", []):
        samplers.append((reader.accessor(s["input"]).ravel(), reader.accessor(s["output"]),
                         s.get("interpolation", "LINEAR")))
    if any(s[2] == "CUBICSPLINE" for s in samplers):
        notes.append("CUBICSPLINE channels were interpolated linearly between their key values")
    all_times = np.unique(np.concatenate([s[0] for s in samplers])) if samplers else np.zeros(1)
    if len(all_times) == 0 or not np.all(np.isfinite(all_times)):
        raise MeshError("unparseable_mesh",
                        "the glTF animation's keyframe times are empty or not finite")
    if keyframes:
        times = all_times
        count = len(times)
    else:
        # Count the frames before making them: a tiny file may declare hours of keyframes
        # (3e7 s at 30 fps would be a 7 GB array of times).
        t0, t1 = float(all_times[0]), float(all_times[-1])
        count = int(min(np.floor((t1 - t0) * fps + 1e-9), 2**62)) + 1
        times = t0 + np.arange(min(count, max_frames)) / fps
    if count > max_frames:
        notes.append(f"the animation has {count} frames at the chosen sampling; only the "
                     f"first {max_frames} (max_frames) were used")
        times = times[:max_frames]

    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    scene = gltf.get("scenes", [{}])[gltf.get("scene", 0)] if gltf.get("scenes") else {}
    roots = scene.get("nodes", [i for i in range(len(nodes)) if i not in parent])
    order: list[int] = []
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(nodes[i].get("children", [])))

    # Static pieces per primitive.
    prims = []
    for ni in order:
        node = nodes[ni]
        if "mesh" not in node:
            continue
        mesh = gltf["meshes"][node["mesh"]]
        for p in mesh.get("primitives", []):
            if p.get("mode", 4) != 4 or "POSITION" not in p["attributes"]:
                continue
            attrs = p["attributes"]
            pos = reader.accessor(attrs["POSITION"])
            idx = (reader.accessor(p["indices"]).ravel().astype(np.int64) if "indices" in p
                   else np.arange(len(pos)))
            targets = [reader.accessor(t["POSITION"]) if "POSITION" in t else np.zeros_like(pos)
                       for t in p.get("targets", [])]
            colour = _primitive_colour(reader, gltf, p, len(pos))
            skin = None
            if "skin" in node and "JOINTS_0" in attrs and "WEIGHTS_0" in attrs:
                sk = gltf["skins"][node["skin"]]
                ibm = (reader.accessor(sk["inverseBindMatrices"]).reshape(-1, 4, 4)
                       .transpose(0, 2, 1) if "inverseBindMatrices" in sk
                       else np.tile(np.eye(4), (len(sk["joints"]), 1, 1)))
                joints = reader.accessor(attrs["JOINTS_0"]).astype(np.int64)
                weights = reader.accessor(attrs["WEIGHTS_0"])
                weights = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
                skin = (sk["joints"], ibm, joints, weights)
            default_w = np.asarray(node.get("weights", mesh.get("weights", [0.0] * len(targets))),
                                   dtype=np.float64)
            prims.append((ni, pos, idx.reshape(-1, 3), targets, skin, default_w, colour))
    if not prims:
        raise MeshError("no_faces", "the glTF has no triangle primitive in its scene")

    channels = [(c["target"].get("node"), c["target"]["path"], samplers[c["sampler"]])
                for c in anim.get("channels", []) if c.get("target", {}).get("node") is not None]
    n_total = sum(len(p[1]) for p in prims)
    frames = np.empty((len(times), n_total, 3))
    for fi, t in enumerate(times):
        trs = {i: [np.asarray(n.get("translation", [0, 0, 0]), float),
                   np.asarray(n.get("rotation", [0, 0, 0, 1]), float),
                   np.asarray(n.get("scale", [1, 1, 1]), float)] for i, n in enumerate(nodes)}
        weights_now: dict[int, np.ndarray] = {}
        for ni, path, (ts, vs, interp) in channels:
            value = _sample(ts, vs, interp, float(t), path)
            if path == "weights":
                weights_now[ni] = value
            elif path in ("translation", "rotation", "scale"):
                trs[ni][("translation", "rotation", "scale").index(path)] = value
        world: dict[int, np.ndarray] = {}
        for ni in order:
            n = nodes[ni]
            local = (np.asarray(n["matrix"], float).reshape(4, 4).T if "matrix" in n
                     else _trs(*trs[ni]))
            world[ni] = world[parent[ni]] @ local if ni in parent else local
        for ni in range(len(nodes)):  # joints outside the scene traversal
            if ni not in world:
                chain, j = [], ni
                while j is not None and j not in world:
                    chain.append(j)
                    j = parent.get(j)
                for j2 in reversed(chain):
                    n = nodes[j2]
                    local = (np.asarray(n["matrix"], float).reshape(4, 4).T if "matrix" in n
                             else _trs(*trs[j2]))
                    up = parent.get(j2)
                    world[j2] = world[up] @ local if up is not None and up in world else local
        offset = 0
        for ni, pos, _, targets, skin, default_w, _ in prims:
            p = pos.copy()
            w = weights_now.get(ni, default_w)
            for k, tgt in enumerate(targets[: len(w)]):
                if w[k]:
                    p += w[k] * tgt
            ph = np.c_[p, np.ones(len(p))]
            if skin is not None:
                joint_nodes, ibm, joints, sw = skin
                mats = np.stack([world[j] for j in joint_nodes]) @ ibm  # (J, 4, 4)
                out = np.zeros((len(p), 3))
                for c in range(joints.shape[1]):
                    m = mats[joints[:, c]]  # (n, 4, 4)
                    out += sw[:, c : c + 1] * np.einsum("nij,nj->ni", m[:, :3, :], ph)
                frames[fi, offset : offset + len(p)] = out
            else:
                frames[fi, offset : offset + len(p)] = ph @ world[ni][:3, :].T
            offset += len(p)
    faces, colours, offset = [], [], 0
    for _, pos, idx, _, _, _, colour in prims:
        faces.append(idx + offset)
        colours.append(colour)
        offset += len(pos)
    has_colour = any(c is not None for c in colours)
    colour_all = (np.concatenate([c if c is not None else np.ones((len(p[1]), 3))
                                  for c, p in zip(colours, prims, strict=True)])
                  if has_colour else None)
    return SampledAnimation(frames=frames, faces=np.concatenate(faces), times=np.asarray(times),
                            colours=colour_all, notes=notes)


def _primitive_colour(reader: _Reader, gltf: dict, prim: dict, n: int) -> np.ndarray | None:
    """COLOR_0, else base-colour texture at TEXCOORD_0 times the factor, else the factor."""
    if "COLOR_0" in prim["attributes"]:
        c = reader.accessor(prim["attributes"]["COLOR_0"])[:, :3]
        return np.clip(c, 0.0, 1.0) ** (1 / 2.2)  # glTF COLOR_0 is linear; features use sRGB
    if "material" not in prim:
        return None
    pbr = gltf["materials"][prim["material"]].get("pbrMetallicRoughness", {})
    factor = np.asarray(pbr.get("baseColorFactor", [1, 1, 1, 1]), float)[:3]
    tex = pbr.get("baseColorTexture")
    uv_name = f"TEXCOORD_{(tex or {}).get('texCoord', 0)}"
    if tex is not None and uv_name in prim["attributes"]:
        try:
            image = _texture_image(reader, gltf, tex["index"])
            uv = reader.accessor(prim["attributes"][uv_name])
            h, w = image.shape[:2]
            x = np.clip((uv[:, 0] % 1.0) * w, 0, w - 1).astype(int)
            y = np.clip((uv[:, 1] % 1.0) * h, 0, h - 1).astype(int)
            return image[y, x, :3] * (factor ** (1 / 2.2))
        except Exception:  # noqa: BLE001 - an undecodable image falls back to the factor
            pass
    if "baseColorFactor" not in pbr and tex is None:
        return None
    return np.tile(factor ** (1 / 2.2), (n, 1))


def _texture_image(reader: _Reader, gltf: dict, index: int) -> np.ndarray:
    import io

    from PIL import Image

    img = gltf["images"][gltf["textures"][index]["source"]]
    if "bufferView" in img:
        view = gltf["bufferViews"][img["bufferView"]]
        buf = reader.buffers[view["buffer"]]
        data = buf[view.get("byteOffset", 0): view.get("byteOffset", 0) + view["byteLength"]]
    else:
        data = base64.b64decode(img["uri"].split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.float64) / 255.0
