"""Thumbnails: the best view of a saliency map, in the mesh's colours and in the map's."""

from __future__ import annotations

import io

import numpy as np
import trimesh

from workers import colormaps
from workers.render.image import ConstantColour, ScalarColours, Shading, mesh_colouring, pictures
from workers.render.raycast import Renderer
from workers.render.select import best_viewpoint
from workers.render.views import sphere_views

#: Shading of the thumbnails: a touch of highlight on the mesh's own colours, none
#: on the colour-mapped one (a highlight would read as a different value).
OWN_SHADING = Shading(ambient=0.2, diffuse=0.8, specular=0.08, shininess=24.0)
MAP_SHADING = Shading(ambient=0.35, diffuse=0.65)

#: Thumbnail candidates are the uniform views at or above this elevation (degrees).
MIN_ELEVATION = -20.0


def png_bytes(rgba: np.ndarray) -> bytes:
    """Encode a uint8 ``(H, W, 3|4)`` array as PNG."""
    from PIL import Image as PILImage

    buf = io.BytesIO()
    PILImage.fromarray(np.ascontiguousarray(rgba)).save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def thumbnails(
    mesh: trimesh.Trimesh,
    saliency: np.ndarray,
    width: int,
    height: int,
    colormap: str = colormaps.DEFAULT,
    renderer: Renderer | None = None,
    supersample: int = 2,
) -> tuple[tuple[float, float], dict[str, bytes]]:
    """Render ``thumbnail.png`` and ``thumbnail_saliency.png`` from the best view.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh to show, with its visuals (texture, vertex colours, material).
    saliency : (n,) array
        Per-vertex map of ``mesh`` in [0, 1]: chooses the view
        (:func:`workers.render.best_viewpoint` over the views of
        ``sphere_views(128)`` at or above :data:`MIN_ELEVATION`, 86 of them) and
        colours the second picture through ``colormap``.
    width, height : int
    renderer : Renderer, optional
        Reuse an existing BVH of ``mesh``.

    Returns
    -------
    (azimuth, elevation), {"thumbnail.png": bytes, "thumbnail_saliency.png": bytes}
        RGBA PNGs with a transparent background, ``supersample²`` rays per pixel.

    Notes
    -----
    001 (Section 5.3) suggests its viewpoint rule for thumbnails and searches the
    whole sphere; a thumbnail seen from well below the model reads badly, so the
    candidates here stop at 20° below the horizon (the up axis is the renderer's).
    """
    renderer = renderer or Renderer(mesh)
    candidates = sphere_views(128)
    candidates = candidates[candidates[:, 1] >= MIN_ELEVATION]
    view = best_viewpoint(renderer, saliency, candidates, prune=True).best
    try:
        colouring = mesh_colouring(mesh)
    except Exception:  # noqa: BLE001 - visuals trimesh parsed but we cannot use: grey
        colouring = ConstantColour()
    own, mapped = pictures(renderer, *view, width, height,
                           [(colouring, OWN_SHADING),
                            (ScalarColours(saliency, colormap), MAP_SHADING)],
                           supersample=supersample)
    return view, {"thumbnail.png": png_bytes(own), "thumbnail_saliency.png": png_bytes(mapped)}
