"""Write ``animation.glb``: frame 0 as the base mesh, the other frames as morph targets.

One mesh, one primitive: POSITION and NORMAL of frame 0, ``COLOR_0`` (FLOAT VEC3,
linear RGB) = the colour map of the aggregate saliency, ``_SALIENCY_ANIMATED`` (FLOAT
SCALAR, [0, 1]) the aggregate itself, and one morph target per later frame whose
POSITION is that frame's displacement from frame 0 (glTF 2.0 sec. 3.7.2.2). One
animation drives the node's morph weights: at frame k's time the weights are the unit
vector e_k (all zero at frame 0), LINEAR between keys, so a viewer plays the frames in
order and interpolates positions linearly between them (three.js: ``AnimationMixer``;
the target names are in ``mesh.extras.targetNames``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from workers import colormaps
from workers.geometry import vertex_normals
from workers.mesh.export import _atomic_write, saliency_attribute_name
from workers.mesh.gltf_buffers import (
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    UNSIGNED_INT,
    BufferBuilder,
)
from workers.mesh.gltf_container import write_glb


def _unit_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    nrm = np.asarray(vertex_normals(vertices, faces), dtype=np.float64)
    length = np.linalg.norm(nrm, axis=1)
    bad = ~np.isfinite(length) | (length < 1e-12)
    nrm[bad] = (0.0, 0.0, 1.0)
    nrm[~bad] /= length[~bad, None]
    return nrm


def export_animation_glb(
    frames: np.ndarray,
    faces: np.ndarray,
    aggregate: np.ndarray,
    path: str | os.PathLike[str],
    *,
    colormap: str = colormaps.DEFAULT,
    times: Sequence[float] | None = None,
    fps: float = 30.0,
    method: str = "animated",
    target_names: Sequence[str] | None = None,
    extras: dict[str, Any] | None = None,
) -> None:
    """Write the animation with saliency colours as a GLB.

    Parameters
    ----------
    frames : (F, n, 3) float
        Vertex positions per frame (frame 0 is the base mesh).
    faces : (m, 3) int
        The one connectivity of every frame.
    aggregate : (n,) float in [0, 1]
        Saliency that colours the mesh (COLOR_0) and fills ``_SALIENCY_<METHOD>``.
    path : str or path-like
        Written atomically.
    colormap : str
    times : sequence of float, optional
        Seconds of each frame; default ``k / fps``.
    fps : float
    method : str
        Names the saliency attribute.
    target_names : sequence of str, optional
        Names of frames 1 … F−1 (``mesh.extras.targetNames``).
    extras : dict, optional
        Stored as ``extras.salience`` on the glTF root.
    """
    frames = np.asarray(frames, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n_frames, n = frames.shape[:2]
    values = np.clip(np.asarray(aggregate, dtype=np.float64).reshape(-1), 0.0, 1.0)
    if values.shape != (n,) or not np.isfinite(values).all():
        raise ValueError(f"aggregate saliency must be {n} finite values")
    if faces.size == 0 or faces.min() < 0 or faces.max() >= n:
        raise ValueError("faces reference vertices that do not exist")
    b = BufferBuilder()
    base = frames[0].astype(np.float32)
    attributes = {
        "POSITION": b.add(base, "VEC3", ARRAY_BUFFER, bounds=True),
        "NORMAL": b.add(_unit_normals(frames[0], faces).astype(np.float32), "VEC3",
                        ARRAY_BUFFER),
        "COLOR_0": b.add(colormaps.apply_linear(colormap, values).astype(np.float32), "VEC3",
                         ARRAY_BUFFER),
        saliency_attribute_name(method): b.add(values.astype(np.float32), "SCALAR",
                                               ARRAY_BUFFER),
    }
    indices = b.add(faces.astype(np.uint32).reshape(-1), "SCALAR", ELEMENT_ARRAY_BUFFER)
    primitive: dict[str, Any] = {"attributes": attributes, "indices": indices, "mode": 4,
                                 "material": 0}
    mesh: dict[str, Any] = {"name": "animation", "primitives": [primitive]}
    gltf: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "salience"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "animation"}],
        "meshes": [mesh],
        "materials": [{"pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0},
                       "doubleSided": True}],
    }
    if n_frames > 1:
        targets = []
        for k in range(1, n_frames):
            # float32 delta of float64 positions: base32 + delta32 reproduces frame k to
            # float32 rounding of the coordinates.
            delta = (frames[k] - base.astype(np.float64)).astype(np.float32)
            targets.append({"POSITION": b.add(delta, "VEC3", ARRAY_BUFFER, bounds=True)})
        primitive["targets"] = targets
        mesh["weights"] = [0.0] * (n_frames - 1)
        names = list(target_names) if target_names is not None else [
            f"frame_{k}" for k in range(1, n_frames)]
        mesh["extras"] = {"targetNames": [str(x) for x in names[: n_frames - 1]]}
        t = (np.asarray(times, dtype=np.float64) if times is not None
             else np.arange(n_frames) / float(fps))
        t = t - t[0]
        if np.any(np.diff(t) <= 0):
            t = np.arange(n_frames) / float(fps)
        weights = np.zeros((n_frames, n_frames - 1), dtype=np.float32)
        weights[np.arange(1, n_frames), np.arange(n_frames - 1)] = 1.0
        t_acc = b.add(t.astype(np.float32), "SCALAR", bounds=True)
        w_acc = b.add(weights.reshape(-1), "SCALAR")
        gltf["animations"] = [{
            "name": "frames",
            "samplers": [{"input": t_acc, "output": w_acc, "interpolation": "LINEAR"}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
        }]
    binary = b.finish(gltf)
    if extras is not None:
        gltf["extras"] = {"salience": dict(extras)}
    _atomic_write(path, write_glb(gltf, binary))


def read_animation_glb(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read back what :func:`export_animation_glb` wrote (for tests and checks).

    Returns ``base`` (n, 3), ``targets`` (F−1, n, 3), ``faces`` (m, 3), ``colour`` (n, 3),
    ``saliency`` (n,), ``times`` (F,) and ``weights`` (F, F−1), all as stored (float32).
    """
    from workers.mesh.gltf_container import read_glb

    with open(path, "rb") as fh:
        gltf, blob = read_glb(fh.read())
    comps = {"SCALAR": 1, "VEC3": 3}

    def get(i: int) -> np.ndarray:
        acc = gltf["accessors"][i]
        view = gltf["bufferViews"][acc["bufferView"]]
        dtype = np.uint32 if acc["componentType"] == UNSIGNED_INT else np.float32
        width = comps[acc["type"]]
        a = np.frombuffer(blob, dtype=dtype, count=acc["count"] * width,
                          offset=view["byteOffset"])
        return a.reshape(acc["count"], width) if width > 1 else a

    prim = gltf["meshes"][0]["primitives"][0]
    out = {
        "base": get(prim["attributes"]["POSITION"]),
        "faces": get(prim["indices"]).reshape(-1, 3),
        "colour": get(prim["attributes"]["COLOR_0"]),
        "saliency": next(get(v) for k, v in prim["attributes"].items()
                         if k.startswith("_SALIENCY_")),
        "targets": np.stack([get(t["POSITION"]) for t in prim.get("targets", [])])
        if prim.get("targets") else np.zeros((0, len(get(prim["attributes"]["POSITION"])), 3)),
    }
    if gltf.get("animations"):
        sampler = gltf["animations"][0]["samplers"][0]
        out["times"] = get(sampler["input"])
        out["weights"] = get(sampler["output"]).reshape(len(out["times"]), -1)
    return out
