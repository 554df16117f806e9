"""One GLB holding every level of detail, linked with the ``MSFT_lod`` extension.

A viewer that knows ``MSFT_lod`` switches levels by screen coverage; one that does
not simply shows the scene's node, LOD0 (the full-resolution mesh), because the
lower levels are nodes outside the scene.

References
----------
Microsoft glTF extension ``MSFT_lod`` (KhronosGroup/glTF, extensions/2.0/Vendor/
MSFT_lod): the highest-detail node carries ``extensions.MSFT_lod.ids`` (the lower
levels, in decreasing detail) and ``extras.MSFT_screencoverage`` (one minimum screen
coverage per level, LOD0 first).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from workers.mesh.export import _atomic_write
from workers.mesh.gltf_container import glb_parts, read_glb

_TEXTURE_KEYS = ("baseColorTexture", "metallicRoughnessTexture")
_MATERIAL_TEXTURES = ("normalTexture", "occlusionTexture", "emissiveTexture")


def screen_coverages(face_counts: Sequence[int]) -> list[float]:
    """Minimum screen coverage per level: LOD_i is used down to 0.5·sqrt(f_i / f_0).

    A mesh's projected detail scales with its on-screen area, and triangles per
    pixel stay roughly constant when the face count falls with the area it covers;
    the square root makes a level with 1/4 of the faces serve at half the size.
    The last level serves everything below (coverage 0).
    """
    f0 = float(face_counts[0])
    cov = [round(0.5 * (f / f0) ** 0.5, 6) for f in face_counts]
    cov[-1] = 0.0
    return cov


def _mesh_node(gltf: dict[str, Any]) -> int:
    with_mesh = [i for i, n in enumerate(gltf.get("nodes", [])) if "mesh" in n]
    if len(with_mesh) != 1:
        raise ValueError(f"expected one mesh node per level, found {len(with_mesh)}")
    return with_mesh[0]


def combine_lods(
    paths: Sequence[str | os.PathLike[str]],
    face_counts: Sequence[int],
    out_path: str | os.PathLike[str],
) -> None:
    """Merge single-mesh GLBs (LOD0 first) into one GLB whose LOD0 node has MSFT_lod."""
    if len(paths) < 2:
        raise ValueError("combine_lods needs LOD0 and at least one lower level")
    out: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "salience"},
        "buffers": [],
        "bufferViews": [],
        "accessors": [],
        "images": [],
        "samplers": [],
        "textures": [],
        "materials": [],
        "meshes": [],
        "nodes": [],
        "scenes": [],
        "scene": 0,
    }
    # The levels' BIN chunks are written back to back as they were read (no copies).
    blobs: list = []
    size = 0
    lod_nodes: list[int] = []
    for level, path in enumerate(paths):
        gltf, blob = read_glb(memoryview(Path(path).read_bytes()))
        base = {
            k: len(out[k])
            for k in (
                "bufferViews",
                "accessors",
                "images",
                "samplers",
                "textures",
                "materials",
                "meshes",
                "nodes",
            )
        }
        offset = size
        if blob is not None:
            blobs.append(blob)
            size += blob.nbytes
        if size % 4:
            blobs.append(b"\0" * (-size % 4))
            size += -size % 4
        for bv in gltf.get("bufferViews", []):
            bv["buffer"] = 0
            bv["byteOffset"] = bv.get("byteOffset", 0) + offset
            out["bufferViews"].append(bv)
        for acc in gltf.get("accessors", []):
            if "bufferView" in acc:
                acc["bufferView"] += base["bufferViews"]
            out["accessors"].append(acc)
        for img in gltf.get("images", []):
            if "bufferView" in img:
                img["bufferView"] += base["bufferViews"]
            out["images"].append(img)
        out["samplers"] += gltf.get("samplers", [])
        for tex in gltf.get("textures", []):
            if "source" in tex:
                tex["source"] += base["images"]
            if "sampler" in tex:
                tex["sampler"] += base["samplers"]
            out["textures"].append(tex)
        for mat in gltf.get("materials", []):
            pbr = mat.get("pbrMetallicRoughness", {})
            for key in _TEXTURE_KEYS:
                if key in pbr:
                    pbr[key]["index"] += base["textures"]
            for key in _MATERIAL_TEXTURES:
                if key in mat:
                    mat[key]["index"] += base["textures"]
            out["materials"].append(mat)
        for mesh in gltf.get("meshes", []):
            for prim in mesh["primitives"]:
                prim["attributes"] = {
                    k: v + base["accessors"] for k, v in prim["attributes"].items()
                }
                if "indices" in prim:
                    prim["indices"] += base["accessors"]
                if "material" in prim:
                    prim["material"] += base["materials"]
            out["meshes"].append(mesh)
        node_index = _mesh_node(gltf)
        node = gltf["nodes"][node_index]
        node.pop("children", None)
        node["mesh"] += base["meshes"]
        node["name"] = f"LOD{level}"
        lod_nodes.append(len(out["nodes"]))
        out["nodes"].append(node)
        for key in ("extensionsUsed", "extensionsRequired"):
            for ext in gltf.get(key, []):
                if ext not in out.setdefault(key, []):
                    out[key].append(ext)
    root = out["nodes"][lod_nodes[0]]
    root.setdefault("extensions", {})["MSFT_lod"] = {"ids": lod_nodes[1:]}
    root.setdefault("extras", {})["MSFT_screencoverage"] = screen_coverages(face_counts)
    out.setdefault("extensionsUsed", []).append("MSFT_lod")
    out["scenes"] = [{"nodes": [lod_nodes[0]]}]
    out["buffers"] = [{"byteLength": size}]
    for key in ("images", "samplers", "textures", "materials"):
        if not out[key]:
            del out[key]
    _atomic_write(out_path, glb_parts(out, blobs))
