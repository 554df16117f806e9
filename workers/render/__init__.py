"""CPU ray-cast renderer (Embree, :mod:`workers.render.embree`): views, pictures, best
viewpoints.

- :class:`Renderer` — one mesh's BVH, built once; :meth:`Renderer.cast` gives the
  per-pixel face ids, barycentrics and depth of a view (:class:`Hits`);
  :meth:`Renderer.nearest_vertex`, :meth:`Renderer.points`,
  :meth:`Renderer.visible_vertices`, :meth:`Renderer.intersection_counts`.
- :func:`render` — an RGB picture plus depth, mask, face ids, barycentrics and
  nearest vertices (:class:`Image`); :func:`picture` — an antialiased RGBA one.
- Colourings: :func:`mesh_colouring` (the mesh's texture / vertex / face / material
  colour), :class:`ScalarColours` (a per-vertex map through a colour map),
  :class:`ConstantColour`, :class:`VertexColours`, :class:`FaceColours`,
  :class:`TextureColours`; lighting: :class:`Shading`.
- Viewpoints: :func:`attention_views` (000's 62 views in 18 sets of 4),
  :func:`sphere_views` (uniform), :class:`Camera` (projection both ways).
- :func:`best_viewpoint`, :func:`best_view_set` — views maximising visible saliency.
- :func:`thumbnails` — the pipeline's two best-view pictures, as PNG bytes.

An unlit picture of a per-vertex map (a conspicuity input, say) is
``render(r, az, el, w, h, ScalarColours(values, "gray"), Shading(ambient=1.0,
diffuse=0.0))``.
"""

from workers.render.image import (
    Colouring,
    ConstantColour,
    FaceColours,
    Image,
    ScalarColours,
    Shading,
    TextureColours,
    VertexColours,
    mesh_colouring,
    picture,
    render,
    shade,
)
from workers.render.raycast import Hits, Renderer
from workers.render.select import (
    SetScores,
    ViewScores,
    best_view_set,
    best_viewpoint,
    view_saliency,
)
from workers.render.thumbnail import png_bytes, thumbnails
from workers.render.views import Camera, Frame, ViewSets, attention_views, sphere_views, view_basis

__all__ = [
    "Camera",
    "Colouring",
    "ConstantColour",
    "FaceColours",
    "Frame",
    "Hits",
    "Image",
    "Renderer",
    "ScalarColours",
    "SetScores",
    "Shading",
    "TextureColours",
    "VertexColours",
    "ViewScores",
    "ViewSets",
    "attention_views",
    "best_view_set",
    "best_viewpoint",
    "mesh_colouring",
    "picture",
    "png_bytes",
    "render",
    "shade",
    "sphere_views",
    "thumbnails",
    "view_basis",
    "view_saliency",
]
