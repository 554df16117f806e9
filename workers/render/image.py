"""Shading and colour: from ray hits to pictures.

Colours are handled in linear RGB and encoded to sRGB bytes at the end. The light
is a headlight (from the camera, so every visible surface is lit): Lambert
diffuse plus an optional Blinn–Phong highlight, which for a headlight peaks where
the normal faces the camera. Surfaces are two-sided (``|n · l|``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from workers import colormaps
from workers.render.raycast import Hits, Renderer
from workers.render.views import Camera

# sRGB byte -> linear float, for texture and vertex colours.
_SRGB_TO_LINEAR = colormaps.srgb_to_linear(np.arange(256, dtype=np.uint8)).astype(np.float32)

#: Albedo of a mesh without colours of its own (sRGB bytes; a light grey).
DEFAULT_COLOUR = (200, 200, 200)


@dataclass(frozen=True)
class Shading:
    """Headlight shading: ``albedo · (ambient + diffuse · |n·l|) + specular · |n·l|^shininess``.

    ``smooth`` interpolates vertex normals (vertices at the same position share
    one normal, so UV seams do not show); otherwise each face is lit with its own
    normal (flat shading, Matlab's default ``FaceLighting``).
    """

    ambient: float = 0.15
    diffuse: float = 0.85
    specular: float = 0.0
    shininess: float = 32.0
    smooth: bool = True


# ---------------------------------------------------------------------- colourings
class Colouring:
    """Base colour per hit: ``albedo(renderer, face, barycentric) -> (k, 3)`` linear RGB."""

    def albedo(self, renderer: Renderer, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        raise NotImplementedError


def _linear(colour) -> np.ndarray:
    c = np.asarray(colour)
    if c.dtype.kind in "iu":  # bytes
        return _SRGB_TO_LINEAR[np.clip(c[..., :3], 0, 255).astype(np.uint8)]
    return colormaps.srgb_to_linear(np.clip(c[..., :3], 0.0, 1.0)).astype(np.float32)


@dataclass
class ConstantColour(Colouring):
    """One sRGB colour (bytes, or floats in [0, 1])."""

    colour: tuple = DEFAULT_COLOUR

    def albedo(self, renderer, face, bary):
        return np.broadcast_to(_linear(np.asarray(self.colour)), (len(face), 3))


@dataclass
class VertexColours(Colouring):
    """Per-vertex sRGB colours ``(n, 3|4)`` (alpha ignored), interpolated in linear RGB."""

    colours: np.ndarray

    def __post_init__(self):
        self._lin = _linear(np.asarray(self.colours))

    def albedo(self, renderer, face, bary):
        return np.einsum("kj,kjc->kc", bary, self._lin[renderer.faces[face]])


@dataclass
class FaceColours(Colouring):
    """Per-face sRGB colours ``(m, 3|4)``."""

    colours: np.ndarray

    def __post_init__(self):
        self._lin = _linear(np.asarray(self.colours))

    def albedo(self, renderer, face, bary):
        return self._lin[face]


@dataclass
class ScalarColours(Colouring):
    """A per-vertex scalar in [0, 1] (a saliency map) through a colour map
    (:mod:`workers.colormaps`). The scalar is interpolated, then mapped, so the
    picture shows the map's true colours rather than blends of them."""

    values: np.ndarray
    colormap: str = colormaps.DEFAULT

    def albedo(self, renderer, face, bary):
        s = np.asarray(self.values, dtype=np.float64)
        v = np.einsum("kj,kj->k", bary, s[renderer.faces[face]])
        return colormaps.apply_linear(self.colormap, v)


@dataclass
class TextureColours(Colouring):
    """A texture sampled bilinearly (wrapping) at the interpolated per-vertex UV,
    times an sRGB factor. UVs follow trimesh's convention: v = 0 is the bottom row."""

    uv: np.ndarray
    image: np.ndarray  # (h, w, 3|4) uint8 sRGB
    factor: tuple = (255, 255, 255)

    def __post_init__(self):
        img = np.asarray(self.image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        if img.dtype != np.uint8:
            img = np.clip(np.round(img * 255.0 if img.max() <= 1.0 else img), 0, 255)
            img = img.astype(np.uint8)
        self._img = np.ascontiguousarray(img[:, :, :3])
        self._factor = _linear(np.asarray(self.factor))

    def albedo(self, renderer, face, bary):
        uv = np.einsum("kj,kjc->kc", bary, np.asarray(self.uv, dtype=np.float64)[
            renderer.faces[face]])
        h, w = self._img.shape[:2]
        x = uv[:, 0] * w - 0.5
        y = (1.0 - uv[:, 1]) * h - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        out = np.zeros((len(face), 3), dtype=np.float32)
        for dy, wy in ((0, 1.0 - fy), (1, fy)):
            for dx, wx in ((0, 1.0 - fx), (1, fx)):
                texel = self._img[(y0 + dy) % h, (x0 + dx) % w]
                out += (wy * wx).astype(np.float32) * _SRGB_TO_LINEAR[texel]
        return out * self._factor


def mesh_colouring(mesh: trimesh.Trimesh, default=DEFAULT_COLOUR) -> Colouring:
    """The mesh's own colours: texture (sampled at the UVs) × glTF base colour
    factor, else vertex colours, else face colours, else the material's main
    colour, else ``default``.

    Notes
    -----
    A texture of at most 2 × 2 texels of one colour is what trimesh puts in when an
    OBJ's image file is missing (an upload is a single file): it is taken as no
    texture. An OBJ material's ``Kd`` is not multiplied in (trimesh fills it with
    0.4 grey when the file has none, and most viewers show ``map_Kd`` as is).
    """
    vis = getattr(mesh, "visual", None)
    kind = getattr(vis, "kind", None)
    n = len(mesh.vertices)
    if kind == "texture":
        mat = getattr(vis, "material", None)
        img = getattr(mat, "baseColorTexture", None)
        if img is None:
            img = getattr(mat, "image", None)
        factor = getattr(mat, "baseColorFactor", None)
        factor = (255, 255, 255) if factor is None else np.asarray(factor)[:3]
        uv = getattr(vis, "uv", None)
        arr = None
        if img is not None:
            arr = np.asarray(img.convert("RGB") if hasattr(img, "convert") else img)
            if arr.ndim < 2 or (arr.shape[0] * arr.shape[1] <= 4
                                and np.all(arr.reshape(-1, *arr.shape[2:]) == arr.flat[0])):
                arr = None  # trimesh's stand-in for a missing image file
        if arr is not None and uv is not None and len(uv) == n:
            return TextureColours(np.asarray(uv, dtype=np.float64), arr, tuple(factor))
        base = getattr(mat, "baseColorFactor", None)
        if base is not None:
            return ConstantColour(tuple(np.asarray(base)[:3].tolist()))
        return ConstantColour(tuple(default))
    if kind == "vertex" and len(vis.vertex_colors) == n:
        return VertexColours(np.asarray(vis.vertex_colors))
    if kind == "face" and len(vis.face_colors) == len(mesh.faces):
        return FaceColours(np.asarray(vis.face_colors))
    return ConstantColour(tuple(default))


# ---------------------------------------------------------------------- images
@dataclass
class Image:
    """One rendered view. Arrays are ``(height, width, ...)``; row 0 is the top.

    Attributes
    ----------
    rgb : uint8 (H, W, 3)
        sRGB picture, ``background`` where ``mask`` is False.
    depth, mask, face, barycentric
        As in :class:`workers.render.raycast.Hits`.
    nearest_vertex : int64 (H, W)
        Nearest corner of the hit face (−1 on the background).
    camera : Camera
    """

    rgb: np.ndarray
    hits: Hits
    renderer: Renderer = field(repr=False)
    camera: Camera = field(init=False)
    _nearest: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        self.camera = self.hits.camera

    @property
    def nearest_vertex(self) -> np.ndarray:
        """(H, W) int64 nearest corner of the hit face, −1 on the background
        (computed on first use)."""
        if self._nearest is None:
            self._nearest = self.renderer.nearest_vertex(self.hits)
        return self._nearest

    @property
    def depth(self) -> np.ndarray:
        return self.hits.depth

    @property
    def mask(self) -> np.ndarray:
        return self.hits.mask

    @property
    def face(self) -> np.ndarray:
        return self.hits.face

    @property
    def barycentric(self) -> np.ndarray:
        return self.hits.barycentric


def _shade_hits(renderer, hits, colouring, shading):
    """Linear RGB float32 ``(k, 3)`` of the hit pixels, in ``hits.mask`` order."""
    colouring = colouring or ConstantColour()
    m = hits.mask
    face = hits.face[m]
    bary = hits.barycentric[m]
    if shading.smooth:
        n = np.einsum("kj,kjd->kd", bary, renderer.vertex_normals[renderer.faces[face]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    else:
        n = renderer.face_normals[face].astype(np.float32)
    light = hits.camera.basis[0].astype(np.float32)  # headlight: towards the camera
    cos = np.abs(n @ light)
    albedo = np.asarray(colouring.albedo(renderer, face, bary), dtype=np.float32)
    colour = albedo * (shading.ambient + shading.diffuse * cos)[:, None]
    if shading.specular:
        colour = colour + (shading.specular * cos**shading.shininess)[:, None]
    return colour


def shade(
    renderer: Renderer,
    hits: Hits,
    colouring: Colouring | None = None,
    shading: Shading = Shading(),
) -> np.ndarray:
    """Linear RGB float32 ``(H, W, 3)`` of the hit pixels (zeros on the background)."""
    out = np.zeros(hits.face.shape + (3,), dtype=np.float32)
    out[hits.mask] = _shade_hits(renderer, hits, colouring, shading)
    return out


#: Linear → sRGB byte table; 16384 steps keep the encoding within 0.2 of a code.
_ENCODE_STEPS = 16384
_LINEAR_TO_SRGB = np.round(
    colormaps.linear_to_srgb(np.linspace(0.0, 1.0, _ENCODE_STEPS)) * 255.0
).astype(np.uint8)


def _encode(linear: np.ndarray) -> np.ndarray:
    idx = np.clip(linear, 0.0, 1.0) * np.float32(_ENCODE_STEPS - 1) + np.float32(0.5)
    return _LINEAR_TO_SRGB[idx.astype(np.int32)]


def render(
    renderer: Renderer,
    azimuth: float,
    elevation: float,
    width: int,
    height: int,
    colouring: Colouring | None = None,
    shading: Shading = Shading(),
    background=(255, 255, 255),
    margin: float = 0.05,
) -> Image:
    """Render one view: RGB, depth, mask, face ids, barycentrics, nearest vertices.

    Parameters
    ----------
    renderer : Renderer
        The mesh's BVH (build once, render many views).
    azimuth, elevation : float
        Viewpoint in degrees (:mod:`workers.render.views`).
    width, height : int
        Image size in pixels.
    colouring : Colouring, optional
        :class:`ConstantColour` (default grey), :class:`VertexColours`,
        :class:`FaceColours`, :class:`TextureColours`, :class:`ScalarColours`,
        or :func:`mesh_colouring` for the mesh's own.
    shading : Shading
    background : sRGB bytes
    margin : float
        Extra border around the bounding sphere, as a fraction of its radius.
    """
    hits = renderer.cast(renderer.camera(azimuth, elevation, width, height, margin))
    rgb = np.empty((height, width, 3), dtype=np.uint8)
    rgb[...] = np.asarray(background, dtype=np.uint8)[:3]
    rgb[hits.mask] = _encode(_shade_hits(renderer, hits, colouring, shading))
    return Image(rgb=rgb, hits=hits, renderer=renderer)


def picture(
    renderer: Renderer,
    azimuth: float,
    elevation: float,
    width: int,
    height: int,
    colouring: Colouring | None = None,
    shading: Shading = Shading(),
    supersample: int = 2,
    margin: float = 0.05,
) -> np.ndarray:
    """An antialiased RGBA picture (uint8 ``(H, W, 4)``, transparent background):
    ``supersample²`` rays per pixel, averaged in linear RGB (thumbnails)."""
    return pictures(renderer, azimuth, elevation, width, height, [(colouring, shading)],
                    supersample, margin)[0]


def pictures(
    renderer: Renderer,
    azimuth: float,
    elevation: float,
    width: int,
    height: int,
    looks: Sequence[tuple[Colouring | None, Shading]],
    supersample: int = 2,
    margin: float = 0.05,
) -> list[np.ndarray]:
    """:func:`picture` of one view in each (colouring, shading) of ``looks``, from one
    cast of its rays."""
    s = max(1, int(supersample))
    hits = renderer.cast(renderer.camera(azimuth, elevation, width * s, height * s, margin))
    alpha = hits.mask.astype(np.float32).reshape(height, s, width, s).mean(axis=(1, 3))
    out = []
    for colouring, shading in looks:
        lin = shade(renderer, hits, colouring, shading)
        lin = lin.reshape(height, s, width, s, 3).mean(axis=(1, 3))
        # Un-premultiply: the background contributed zeros.
        colour = np.divide(lin, alpha[..., None], out=np.zeros_like(lin),
                           where=alpha[..., None] > 0)
        rgba = np.empty((height, width, 4), dtype=np.uint8)
        rgba[..., :3] = _encode(colour)
        rgba[..., 3] = np.round(alpha * 255.0).astype(np.uint8)
        out.append(rgba)
    return out
