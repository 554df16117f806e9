"""Write saliency results: a GLB coloured by one method, and an NPZ of all.

The GLB is the input mesh as loaded (vertex order, normals, UVs, material and
texture kept) with two kinds of per-vertex data added:

- ``COLOR_0``: the colour map of one method's saliency, as FLOAT VEC3 linear
  RGB (glTF 2.0 section 3.7.2.1: COLOR_0 is linear; viewers such as three.js
  treat it so). In glTF the vertex colour multiplies the material's base
  colour and texture, so on a textured mesh the saliency shows tinted by the
  texture.
- ``_SALIENCY_<METHOD>``: one FLOAT SCALAR custom attribute per method, values
  in [0, 1], for viewers that colour on the client (three.js lower-cases the
  name: ``_saliency_lee2005``).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
import trimesh

from workers import colormaps
from workers.mesh.gltf_container import glb_parts, read_glb
from workers.mesh.normals import angle_weighted_normals

# trimesh writes every ``mesh.vertex_attributes`` entry as a custom attribute
# named after its key, but writes its own COLOR_0 only as normalised
# UNSIGNED_BYTE. Linear colour in 8 bits bands visibly in the darks (the
# bottom of a dark-blue map spans 2-3 codes), so the linear colour goes out as
# a float custom attribute under this placeholder name and is renamed to
# COLOR_0 in the GLB's JSON afterwards.
_COLOUR_PLACEHOLDER = "_SALIENCE_COLOR_0_PLACEHOLDER"

# bufferView.target values (glTF 2.0 section 5.11).
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963


def saliency_attribute_name(method: str) -> str:
    """The glTF custom attribute name for a method: ``_SALIENCY_<METHOD>``.

    Upper-cased, with anything but letters, digits and underscores replaced by
    ``_`` so the name is a valid identifier for shader-based viewers.
    """
    return "_SALIENCY_" + re.sub(r"[^A-Z0-9_]", "_", method.upper())


def export_saliency_glb(
    input_mesh: trimesh.Trimesh,
    saliency: Mapping[str, np.ndarray],
    colour_by: str,
    colormap: str,
    path: str | os.PathLike[str],
    *,
    extras: Mapping[str, Any] | None = None,
) -> None:
    """Write the input mesh as GLB with saliency colours and attributes.

    Parameters
    ----------
    input_mesh : trimesh.Trimesh
        The loaded mesh (:attr:`workers.mesh.load.LoadedMesh.input`); not
        modified.
    saliency : mapping of str to numpy.ndarray
        Per-method saliency, each of shape ``(len(input_mesh.vertices),)`` in
        the input's vertex order, in [0, 1] (values are clipped to it).
    colour_by : str
        The method whose saliency becomes ``COLOR_0``; a key of ``saliency``.
    colormap : str
        A name from :func:`workers.colormaps.names`.
    path : str or path-like
        Where to write the GLB. Written to a temporary file in the same
        directory and renamed, so a reader never sees half a file.
    extras : mapping, optional
        JSON-able data stored as ``extras.salience`` on the glTF root (e.g. the
        methods' parameters).

    Raises
    ------
    ValueError
        When ``colour_by`` or ``colormap`` is unknown, or a saliency array has
        the wrong shape or holds NaN or infinity (a method bug, not bad input).

    Notes
    -----
    Any vertex or face colours the input had are replaced by the saliency
    colours, and other custom vertex attributes of the input are not written.
    Normals are always written (trimesh omits them unless asked): the input's
    own normals where the file had them, otherwise trimesh's angle-weighted
    vertex normals. Vertices without a usable normal (unreferenced, or only in
    zero-area faces) get +Z so that every NORMAL is unit length, which glTF
    requires.
    """
    n = len(input_mesh.vertices)
    if colour_by not in saliency:
        raise ValueError(
            f"colour_by {colour_by!r} is not one of the saliency methods {sorted(saliency)}"
        )
    colormaps.lut(colormap)  # raises ValueError naming the known maps
    values = {name: _checked_values(name, v, n) for name, v in saliency.items()}
    names = [saliency_attribute_name(name) for name in values]
    if len(set(names)) != len(names):
        raise ValueError(f"saliency method names collide as glTF attributes: {names}")

    mesh = _export_copy(input_mesh)
    mesh.vertex_attributes[_COLOUR_PLACEHOLDER] = colormaps.apply_linear(
        colormap, values[colour_by]
    )
    for name, attribute in zip(values, names, strict=True):
        mesh.vertex_attributes[attribute] = values[name]

    glb = trimesh.exchange.gltf.export_glb(
        trimesh.Scene(mesh), include_normals=True, unitize_normals=True
    )
    gltf, binary = read_glb(memoryview(glb))
    _finish_gltf(gltf, extras)
    _atomic_write(path, glb_parts(gltf, binary))


#: Linear-RGB vertex colours of segmentation.glb (002 Fig. 23: red salient, blue not).
SALIENT_COLOUR = (0.80, 0.05, 0.05)
NON_SALIENT_COLOUR = (0.05, 0.20, 0.80)


def export_segmentation_glb(
    input_mesh: trimesh.Trimesh,
    labels: np.ndarray,
    salient: np.ndarray,
    path: str | os.PathLike[str],
    *,
    extras: Mapping[str, Any] | None = None,
) -> None:
    """Write the input mesh as GLB coloured by a salient-region segmentation.

    ``COLOR_0`` is :data:`SALIENT_COLOUR` on salient vertices and
    :data:`NON_SALIENT_COLOUR` elsewhere; ``_SEGMENT`` (FLOAT SCALAR) is each
    vertex's label (:mod:`workers.segmentation.mrf`: 0 non-salient, s the scale of
    a salient vertex, −1 unreferenced). Both arrays are in the input's vertex order.
    """
    n = len(input_mesh.vertices)
    labels = np.asarray(labels).reshape(-1)
    salient = np.asarray(salient, dtype=bool).reshape(-1)
    if labels.shape != (n,) or salient.shape != (n,):
        raise ValueError(f"segmentation has {labels.size}/{salient.size} values but the mesh "
                         f"has {n} vertices")
    mesh = _export_copy(input_mesh)
    colours = np.where(salient[:, None], SALIENT_COLOUR, NON_SALIENT_COLOUR)
    mesh.vertex_attributes[_COLOUR_PLACEHOLDER] = colours.astype(np.float32)
    mesh.vertex_attributes["_SEGMENT"] = labels.astype(np.float32)
    glb = trimesh.exchange.gltf.export_glb(
        trimesh.Scene(mesh), include_normals=True, unitize_normals=True
    )
    gltf, binary = read_glb(memoryview(glb))
    _finish_gltf(gltf, extras)
    _atomic_write(path, glb_parts(gltf, binary))


def export_points_glb(
    points: np.ndarray,
    normals: np.ndarray,
    saliency: Mapping[str, np.ndarray],
    colour_by: str,
    colormap: str,
    path: str | os.PathLike[str],
    *,
    flags: Mapping[str, np.ndarray] | None = None,
    extras: Mapping[str, Any] | None = None,
) -> None:
    """Write a point set as GLB: one primitive of mode POINTS (glTF 2.0 sec. 3.7.2.1)
    with POSITION, NORMAL (unit), ``COLOR_0`` (FLOAT VEC3 linear RGB, ``colour_by``'s
    map through ``colormap``), ``_SALIENCY_<METHOD>`` per map and one FLOAT SCALAR
    attribute per entry of ``flags`` (0 / 1, e.g. ``_SALIENT``); ``extras`` go to
    ``extras.salience`` on the root."""
    from workers.mesh.gltf_buffers import ARRAY_BUFFER, BufferBuilder

    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if pts.shape != (n, 3) or n == 0 or not np.isfinite(pts).all():
        raise ValueError(f"points must be a non-empty finite (n, 3) array, got {pts.shape}")
    if colour_by not in saliency:
        raise ValueError(f"colour_by {colour_by!r} is not one of {sorted(saliency)}")
    colormaps.lut(colormap)
    unit = _unit_or_z(np.asarray(normals, dtype=np.float64).reshape(n, 3))
    values = {name: _checked_values(name, v, n) for name, v in saliency.items()}
    b = BufferBuilder()
    attributes = {
        "POSITION": b.add(pts.astype(np.float32), "VEC3", ARRAY_BUFFER, bounds=True),
        "NORMAL": b.add(unit.astype(np.float32), "VEC3", ARRAY_BUFFER),
        "COLOR_0": b.add(colormaps.apply_linear(colormap, values[colour_by]).astype(np.float32),
                         "VEC3", ARRAY_BUFFER),
    }
    for name, v in values.items():
        attributes[saliency_attribute_name(name)] = b.add(v, "SCALAR", ARRAY_BUFFER)
    for name, flag in (flags or {}).items():
        attributes[name] = b.add(np.asarray(flag, dtype=np.float32).reshape(n), "SCALAR",
                                 ARRAY_BUFFER)
    gltf: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "salience"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "points"}],
        "meshes": [{"name": "points", "primitives": [{"attributes": attributes, "mode": 0}]}],
    }
    binary = b.finish(gltf)
    if extras is not None:
        gltf["extras"] = {"salience": dict(extras)}
    _atomic_write(path, glb_parts(gltf, binary))


def export_npz(saliency: Mapping[str, np.ndarray], path: str | os.PathLike[str]) -> None:
    """Write every method's saliency as float32 arrays in one NPZ.

    Parameters
    ----------
    saliency : mapping of str to numpy.ndarray
        Per-method saliency in the input's vertex order (one value per vertex, or
        frames × vertices for an animated method's per-frame maps; shapes are kept);
        keys become the NPZ array names (``np.load(path)["lee2005"]``).
    path : str or path-like
        Where to write (compressed; the name is used as given, no ``.npz`` is
        appended).
    """
    arrays = {name: np.asarray(v, dtype=np.float32) for name, v in saliency.items()}
    _replace_with(path, lambda fh: np.savez_compressed(fh, **arrays))


#: PLY property type of each column dtype :func:`export_points_ply` writes.
_PLY_TYPES = {np.dtype("<f4"): "float", np.dtype("<i4"): "int", np.dtype("u1"): "uchar"}


def export_points_ply(columns: Mapping[str, tuple[np.ndarray, str]],
                      path: str | os.PathLike[str], comment: str | None = None) -> None:
    """Write a binary little-endian PLY point cloud: one ``vertex`` element per point.

    ``columns`` maps each property name, in order, to its values and dtype (``"<f4"``,
    ``"<i4"`` or ``"u1"``: PLY ``float``, ``int``, ``uchar``); use ``x y z`` and
    ``nx ny nz`` for positions and normals, the names most point-cloud tools read.
    """
    row = np.dtype([(name, dtype) for name, (_, dtype) in columns.items()])
    n = len(next(iter(columns.values()))[0])
    data = np.empty(n, dtype=row)
    for name, (values, _) in columns.items():
        data[name] = values
    header = ("ply\nformat binary_little_endian 1.0\n"
              + (f"comment {comment}\n" if comment else "")
              + f"element vertex {n}\n"
              + "".join(f"property {_PLY_TYPES[row[name]]} {name}\n" for name in row.names)
              + "end_header\n").encode("ascii")
    _atomic_write(path, header + data.tobytes())


def xyz_columns(positions: np.ndarray, normals: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
    """``x y z nx ny nz`` float32 columns for :func:`export_points_ply`."""
    out = {name: (positions[:, k], "<f4") for k, name in enumerate("xyz")}
    out.update({"n" + name: (normals[:, k], "<f4") for k, name in enumerate("xyz")})
    return out


def export_arrays_npz(arrays: Mapping[str, np.ndarray], path: str | os.PathLike[str]) -> None:
    """Write arrays to one compressed NPZ with their own dtypes (unlike
    :func:`export_npz`, which stores saliency maps as float32)."""
    _replace_with(path, lambda fh: np.savez_compressed(fh, **dict(arrays)))


def _checked_values(name: str, values: np.ndarray, n: int) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.shape != (n,):
        raise ValueError(f"saliency {name!r} has {v.size} values but the mesh has {n} vertices")
    if not np.isfinite(v).all():
        raise ValueError(f"saliency {name!r} has {int((~np.isfinite(v)).sum())} non-finite values")
    return np.clip(v, 0.0, 1.0).astype(np.float32)


def _unit_or_z(normals: np.ndarray) -> np.ndarray:
    """Each normal scaled to unit length, +Z where it has none (zero or non-finite):
    glTF requires every NORMAL to be unit length. A new array."""
    out = np.array(normals, dtype=np.float64)
    length = np.linalg.norm(out, axis=1)
    bad = ~np.isfinite(length) | (length < 1e-12)
    out[bad] = (0.0, 0.0, 1.0)
    out[~bad] /= length[~bad, None]
    return out


def _export_copy(input_mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A mesh sharing the input's geometry and material but none of its colours, with
    the input's own normals (trimesh keeps a file's in its cache) or else trimesh's
    angle-weighted ones (:func:`workers.mesh.normals.angle_weighted_normals`, the
    same values without trimesh's passes)."""
    input_mesh._cache.verify()  # as trimesh's cached properties do before reading
    own = input_mesh._cache.cache.get("vertex_normals")
    normals = np.array(
        own if own is not None
        else angle_weighted_normals(input_mesh.vertices, input_mesh.faces), dtype=np.float64)
    normals = _unit_or_z(normals)

    visual = input_mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        # Keeps UVs, material and image; drop a vertex colour riding along so
        # trimesh does not write a COLOR_0 of its own.
        visual = visual.copy()
        if "color" in visual.vertex_attributes:
            visual.vertex_attributes.pop("color")
    else:
        visual = trimesh.visual.ColorVisuals()
    mesh = trimesh.Trimesh(
        vertices=np.asarray(input_mesh.vertices),
        faces=np.asarray(input_mesh.faces),
        vertex_normals=normals,
        visual=visual,
        process=False,
    )
    # Metadata from the source file (for example glTF extensions of the mesh)
    # would be written back as mesh extras/extensions the file does not declare.
    mesh.metadata.clear()
    return mesh


def _finish_gltf(gltf: dict[str, Any], extras: Mapping[str, Any] | None) -> None:
    """Rename the colour placeholder to COLOR_0 and tidy trimesh's JSON."""
    index_views: set[int] = set()
    vertex_views: set[int] = set()
    accessors = gltf.get("accessors", [])
    for mesh in gltf.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            attributes = primitive["attributes"]
            if _COLOUR_PLACEHOLDER in attributes:
                attributes["COLOR_0"] = attributes.pop(_COLOUR_PLACEHOLDER)
            for accessor in attributes.values():
                vertex_views.add(accessors[accessor].get("bufferView"))
            if "indices" in primitive:
                index_views.add(accessors[primitive["indices"]].get("bufferView"))
    # Setting bufferView.target lets loaders upload views to the GPU without
    # guessing and silences the validator's BUFFER_VIEW_TARGET_MISSING hints; a
    # view shared by both kinds (never produced by trimesh) is left unset.
    views = gltf.get("bufferViews", [])
    for index in vertex_views - index_views - {None}:
        views[index]["target"] = _ARRAY_BUFFER
    for index in index_views - vertex_views - {None}:
        views[index]["target"] = _ELEMENT_ARRAY_BUFFER
    if extras is not None:
        gltf.setdefault("extras", {})["salience"] = dict(extras)


def _atomic_write(path: str | os.PathLike[str], data) -> None:
    """``data`` (bytes-like, or a list of them written in order) to ``path``, atomically."""
    parts = data if isinstance(data, list) else [data]
    _replace_with(path, lambda fh: [fh.write(part) for part in parts])


def _replace_with(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> None:
    """Write through ``write`` to a temporary sibling, then rename onto ``path``."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        # mkstemp makes the file 0600; results are read by other processes.
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
