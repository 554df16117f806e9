"""The browser demo at ``/``: the page, its static files, three.js, and the colour maps.

The page is plain ES modules (``service/static/``) with no build step. three.js comes
from the npm registry (``npm ci`` puts it in ``node_modules/three``) and is served from
this origin under ``/vendor/three/`` so that the page loads nothing from elsewhere. When
``node_modules`` is absent the page still loads and says that ``npm ci`` is needed.
"""

from __future__ import annotations

import html
from pathlib import Path

from fastapi import Depends, FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from service import formats
from service.auth import authenticate
from service.gltf_embed import RESOURCE_SUFFIXES

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: Where ``npm ci`` installs three.js (the repository root's node_modules).
THREE_DIR = Path(__file__).resolve().parents[1] / "node_modules" / "three"


class Colormap(BaseModel):
    name: str
    srgb: list[list[float]] = Field(
        description="The map's 256 entries as sRGB in [0, 1] (value v maps to entry "
        "round(v * 255)); decode to linear RGB for vertex colours, as COLOR_0 is."
    )


class ColormapList(BaseModel):
    default: str
    colormaps: list[Colormap]


class _Revalidated(StaticFiles):
    """Static files that the browser revalidates (ETag) on every load, so that an updated
    page or three.js is picked up at once instead of after a heuristic cache lifetime."""

    async def get_response(self, path, scope):
        response = await super().get_response(path, scope)
        response.headers["Cache-Control"] = "no-cache"
        return response


def colormap_list() -> ColormapList:
    """Every colour map of ``workers.colormaps`` (the tables COLOR_0 is made from)."""
    from workers import colormaps

    return ColormapList(
        default=colormaps.DEFAULT,
        colormaps=[
            Colormap(name=n, srgb=[[round(float(c), 6) for c in rgb] for rgb in colormaps.lut(n)])
            for n in colormaps.names()
        ],
    )


def install(app: FastAPI) -> None:
    """Add ``/`` (the page), ``/static``, ``/vendor/three`` and ``GET /v1/colormaps``."""
    shown = html.escape(",".join(formats.EXTENSIONS))
    # The picker also takes the files a .gltf names (service.gltf_embed) and gzipped
    # files (service.gunzip).
    accept = html.escape(",".join((*formats.EXTENSIONS, *RESOURCE_SUFFIXES, ".gz")))

    @app.get("/", include_in_schema=False, response_class=HTMLResponse)
    def index():
        # Read per request (it is small) so that edits show without a restart; the file
        # picker's accept list comes from the door's format table, not a copy.
        page = (STATIC_DIR / "index.html").read_text()
        page = page.replace("{{ACCEPT}}", accept).replace("{{FORMATS}}", shown)
        return HTMLResponse(page, headers={"Cache-Control": "no-cache"})

    # Behind the API key like the rest of /v1; the page itself and its files are not.
    @app.get(
        "/v1/colormaps",
        response_model=ColormapList,
        tags=["methods"],
        dependencies=[Depends(authenticate)],
    )
    def list_colormaps():
        """The colour maps for ``colormap`` in the spec, as 256 sRGB colours each."""
        return colormap_list()

    app.mount("/static", _Revalidated(directory=STATIC_DIR), name="static")
    # Only the two folders the page imports from; a missing node_modules leaves these
    # unmounted, so the page's import of three.js gets a 404 and it says what to run.
    for url, sub in (("/vendor/three/build", "build"), ("/vendor/three/addons", "examples/jsm")):
        folder = THREE_DIR / sub
        if folder.is_dir():
            app.mount(url, _Revalidated(directory=folder), name=f"three-{sub.replace('/', '-')}")
