"""Orthographic ray casting on Embree (:mod:`workers.render.embree`).

One :class:`Renderer` per mesh builds Embree's BVH once; every view afterwards
only casts rays. A view is one primary ray per pixel centre (no antialiasing;
:func:`workers.render.image.render` can supersample), cast on the job's threads
(the ray loop releases the GIL, so threads scale on the cores).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba as nb
import numpy as np
import trimesh

from workers.config import job_threads
from workers.render.views import (
    ORIGIN_DISTANCE,
    Camera,
    Frame,
    largest_square_distance,
    used_bounds,
)

#: Rows are cast in chunks of about this many rays, spread over the threads.
_CHUNK_RAYS = 65536

_pools: dict[str, tuple[int, ThreadPoolExecutor]] = {}


def _executor(name: str = "render") -> ThreadPoolExecutor:
    """A process-wide pool per ``name``, recreated after a fork (threads do not survive
    one). Work on one pool never waits on its own pool (``views`` tasks cast rays on
    ``render``)."""
    pool = _pools.get(name)
    if pool is None or pool[0] != os.getpid():
        workers = max(1, min(8, job_threads()))
        pool = _pools[name] = (os.getpid(), ThreadPoolExecutor(workers, thread_name_prefix=name))
    return pool[1]


@dataclass
class Hits:
    """What the primary rays of one view hit (arrays are ``(height, width, ...)``).

    Attributes
    ----------
    camera : Camera
    face : int32 array
        Index of the face under each pixel centre, −1 on the background.
    barycentric : float32 array, (H, W, 3)
        Weights of the face's three corners ``faces[face]`` at the hit point
        (zeros on the background); ``hit = Σ w_k · vertices[faces[face, k]]``.
    depth : float32 array
        Distance in mesh units from the plane tangent to the frame's bounding
        sphere on the camera's side to the hit (+inf on the background).
    """

    camera: Camera
    face: np.ndarray
    barycentric: np.ndarray
    depth: np.ndarray
    rays: int = 0  # rays actually cast (pixels that cannot see the mesh are skipped)

    @property
    def mask(self) -> np.ndarray:
        """``(H, W)`` bool: the pixels that see the mesh."""
        return self.face >= 0


@nb.njit(cache=True, nogil=True)
def _depth_test(normalised, normals, ids, seen, depth, axes, s, width, height, radius, slack,
                values):
    """Mark in ``seen`` the vertices ``ids`` (used ones) that face the camera
    (``axes[:, 2]``) and project inside the image no deeper than ``depth`` at their
    pixel plus ``slack`` (see :meth:`Renderer.visible_vertices`); return the sum of
    ``values`` over the vertices of ``ids`` that are seen afterwards (those marked
    before the call included), so that a view's score needs no second pass (0 when
    ``values`` is empty).

    The facing test comes first: it rejects about half of the vertices before their
    projection and their (scattered) read of the depth image."""
    cx, cy = width / 2.0 - 0.5, height / 2.0 - 0.5
    a00, a10, a20 = axes[0, 0], axes[1, 0], axes[2, 0]
    a01, a11, a21 = axes[0, 1], axes[1, 1], axes[2, 1]
    a02, a12, a22 = axes[0, 2], axes[1, 2], axes[2, 2]
    add = values.shape[0] > 0
    total = 0.0
    for j in range(ids.shape[0]):
        i = ids[j]
        if seen[i]:
            if add:
                total += values[i]
            continue
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        if nx * a02 + ny * a12 + nz * a22 <= 0:
            continue
        px, py, pz = normalised[i, 0], normalised[i, 1], normalised[i, 2]
        x = px * a00 + py * a10 + pz * a20
        y = px * a01 + py * a11 + pz * a21
        col = np.int64(np.rint(x / s + cx))
        row = np.int64(np.rint(cy - y / s))
        if col < 0 or col >= width or row < 0 or row >= height:
            continue
        under = depth[row, col]
        if not np.isfinite(under):
            continue
        z = px * a02 + py * a12 + pz * a22
        if (1.0 - z) * radius <= under + slack:
            seen[i] = True
            if add:
                total += values[i]
    return total


@nb.njit(cache=True, nogil=True)
def _longest_edges(normalised, faces):
    """float32 length of each face's longest edge (its squared edges summed x, y, z
    in float32, as the column sums of the array form it replaces)."""
    out = np.empty(faces.shape[0], dtype=np.float32)
    for f in range(faces.shape[0]):
        best = np.float32(0.0)
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            dx = normalised[a, 0] - normalised[b, 0]
            dy = normalised[a, 1] - normalised[b, 1]
            dz = normalised[a, 2] - normalised[b, 2]
            d = dx * dx + dy * dy + dz * dz
            if k == 0 or d > best:
                best = d
        out[f] = np.sqrt(best)
    return out


@nb.njit(cache=True, inline="always")
def _face_cross(vertices, a, b, c):
    """``(b − a) × (c − a)`` of one face, as ``np.cross`` computes it."""
    ux, uy, uz = (vertices[b, 0] - vertices[a, 0], vertices[b, 1] - vertices[a, 1],
                  vertices[b, 2] - vertices[a, 2])
    wx, wy, wz = (vertices[c, 0] - vertices[a, 0], vertices[c, 1] - vertices[a, 1],
                  vertices[c, 2] - vertices[a, 2])
    return uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx


@nb.njit(cache=True, nogil=True)
def _face_normals(vertices, faces, out):
    """``(b − a) × (c − a)`` of each face divided by its length (zero where that is 0),
    in one pass; the same float64 operations, in the same order, as ``np.cross`` and
    ``np.linalg.norm`` over the gathered corners."""
    for f in range(faces.shape[0]):
        nx, ny, nz = _face_cross(vertices, faces[f, 0], faces[f, 1], faces[f, 2])
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        if length > 0:
            out[f, 0], out[f, 1], out[f, 2] = nx / length, ny / length, nz / length
        else:
            out[f, 0] = out[f, 1] = out[f, 2] = 0.0


@nb.njit(cache=True, nogil=True)
def _corner_normal_sums(vertices, faces, out):
    """``out[k, v]``: the sum, in face order, of ``(b − a) × (c − a)`` over the faces
    whose corner ``k`` is ``v`` (one pass; the three corner sums are added after,
    corner 0 first, as one ``bincount`` per corner would)."""
    for f in range(faces.shape[0]):
        nx, ny, nz = _face_cross(vertices, faces[f, 0], faces[f, 1], faces[f, 2])
        for k in range(3):
            v = faces[f, k]
            out[k, v, 0] += nx
            out[k, v, 1] += ny
            out[k, v, 2] += nz


class Renderer:
    """The BVH of one mesh, built once and reused for every view.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Rendered as given (``process=False`` order: face ids and vertex ids refer
        to ``mesh.faces`` / ``mesh.vertices``).
    frame : Frame, optional
        The sphere the cameras frame (default: the mesh's own,
        :meth:`Frame.of`). Give an original's frame to the renderer of its LOD so
        the two render pixel for pixel in the same place.
    up : {"y", "z"}
        The world's up axis (:mod:`workers.render.views`).
    welded : bool
        No two vertices share a position (a welded surface,
        :func:`workers.mesh.repair.prepare_surface`): smooth normals then need no
        search for seam copies.
    """

    def __init__(self, mesh: trimesh.Trimesh, frame: Frame | None = None, up: str = "y",
                 welded: bool = False):
        from workers.render.embree import Scene

        faces = np.asarray(mesh.faces, dtype=np.int64)
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        if faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
            raise ValueError("the renderer needs a triangle mesh with at least one face")
        self.mesh = mesh
        self.faces = faces
        self.vertices = vertices
        self.frame = frame or Frame.of(vertices, faces)
        self.up = up
        centre, radius = np.asarray(self.frame.centre), self.frame.radius
        # Normalised coordinates (unit bounding sphere at the origin) keep Embree's
        # float32 arithmetic well conditioned whatever the mesh's units.
        normalised = ((vertices - centre) / radius).astype(np.float32)
        self._scene = Scene(normalised, faces)
        self._normalised = normalised
        self._face_normals: np.ndarray | None = None
        self._used = np.zeros(len(vertices), dtype=bool)
        self._used[faces.ravel()] = True
        self._used_ids = np.flatnonzero(self._used)
        # Bounds of the used vertices (normalised) for culling rays that must miss.
        every = len(self._used_ids) == len(vertices)
        mask = np.ones(0, dtype=bool) if every else self._used
        lo, hi, _ = used_bounds(normalised, mask)
        self._corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                  for z in (lo[2], hi[2])])
        self._reach = float(np.sqrt(largest_square_distance(normalised, mask, np.zeros(3))))
        self._used_normalised = normalised if every else np.ascontiguousarray(
            normalised[self._used])
        longest = _longest_edges(normalised, faces)
        # Culling grid cells are as wide as the 99th-percentile edge; the faces with
        # a longer edge are added to the grid by their bounding boxes.
        self._cell_edge = float(np.quantile(longest, 0.99))
        self._long_faces = faces[longest > self._cell_edge]
        self._vertex_normals: np.ndarray | None = None
        self._welded = welded

    # ------------------------------------------------------------------ cameras
    def camera(
        self, azimuth: float, elevation: float, width: int, height: int, margin: float = 0.05
    ) -> Camera:
        """A :class:`Camera` on this renderer's frame and up axis."""
        return Camera(float(azimuth), float(elevation), int(width), int(height), self.frame,
                      self.up, float(margin))

    # ------------------------------------------------------------------ casting
    def cast(self, camera: Camera) -> Hits:
        """Cast one ray per pixel centre of ``camera``; see :class:`Hits`.

        Only pixels that can see the mesh are cast: those inside both the image of
        the mesh's bounding box and the disc of its largest distance from the
        frame's centre (padded by a pixel); the rest are background.
        """
        h, w = camera.height, camera.width
        pix, rows, cols = self._candidates(camera)
        face = np.full(h * w, -1, dtype=np.int32)
        bary = np.zeros((h * w, 3), dtype=np.float32)
        depth = np.full(h * w, np.inf, dtype=np.float32)
        pos, right, upv = camera.basis
        s = camera.pixel_size_normalised
        base = (ORIGIN_DISTANCE * pos).astype(np.float32)
        ys = ((h / 2.0 - np.arange(h) - 0.5) * s).astype(np.float32)
        xs = ((np.arange(w) + 0.5 - w / 2.0) * s).astype(np.float32)
        direction = (-pos).astype(np.float32)
        up32, right32 = upv.astype(np.float32), right.astype(np.float32)

        def run(part: slice) -> None:
            r, c = rows[part], cols[part]
            origins = base + ys[r, None] * up32 + xs[c, None] * right32
            prim, u, v, tfar = self._scene.intersect(origins, direction[None, :])
            hit = prim >= 0
            where = pix[part][hit]
            face[where] = prim[hit]
            u, v = u[hit], v[hit]
            bary[where, 0] = 1.0 - u - v
            bary[where, 1] = u
            bary[where, 2] = v
            # Origins sit ORIGIN_DISTANCE from the centre; the tangent plane is at 1.
            depth[where] = (tfar[hit] - (ORIGIN_DISTANCE - 1.0)) * self.frame.radius

        n = len(pix)
        parts = [slice(i, min(i + _CHUNK_RAYS, n)) for i in range(0, n, _CHUNK_RAYS)]
        if len(parts) == 1:
            run(parts[0])
        elif parts:
            list(_executor().map(run, parts))
        return Hits(camera=camera, face=face.reshape(h, w), barycentric=bary.reshape(h, w, 3),
                    depth=depth.reshape(h, w), rays=n)

    def intersection_counts(
        self, origins: np.ndarray, directions: np.ndarray, max_hits: int = 64
    ) -> np.ndarray:
        """How many times each ray crosses the surface (world coordinates).

        For the occlusion test of 000, Section 3.5 (a ray from the camera that
        meets the model in more than two faces reveals an occluded region). Each
        ray is re-cast from just past its last hit until it leaves the mesh or has
        ``max_hits`` hits; the step past a hit is 1e-5 of the frame's radius, so two
        surfaces closer than that count once.

        Returns
        -------
        (k,) int64 ndarray
        """
        c, r = np.asarray(self.frame.centre), self.frame.radius
        o = ((np.asarray(origins, dtype=np.float64) - c) / r).astype(np.float32)
        d = np.asarray(directions, dtype=np.float64)
        d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        counts = np.zeros(len(o), dtype=np.int64)
        live = np.arange(len(o))
        eps = np.float32(1e-5)
        for _ in range(max_hits):
            if not len(live):
                break
            prim, _, _, tfar = self._scene.intersect(o[live], d[live])
            hit = prim >= 0
            live = live[hit]
            counts[live] += 1
            o[live] = o[live] + d[live] * (tfar[hit] + eps)[:, None]
        return counts

    def ray_distances(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Distance (world units) from each ray's origin to its first hit, +inf on a
        miss or where the direction has no length (thickness / shape-diameter probes
        from the surface inwards, along normals that may be zero)."""
        c, r = np.asarray(self.frame.centre), self.frame.radius
        o = ((np.asarray(origins, dtype=np.float64) - c) / r).astype(np.float32)
        d = np.asarray(directions, dtype=np.float64)
        length = np.linalg.norm(d, axis=1, keepdims=True)
        aimed = (length[:, 0] > 0) & np.isfinite(length[:, 0])
        d = np.divide(d, length, out=np.zeros_like(d), where=aimed[:, None])
        d[~aimed] = (0.0, 0.0, 1.0)  # cast, then counted as a miss
        prim, _, _, tfar = self._scene.intersect(o, d)
        hit = (prim >= 0) & aimed
        return np.where(hit, tfar.astype(np.float64) * r, np.inf)

    def _candidates(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat indices, rows and columns of the pixels whose rays can hit the mesh.

        Every point of a face lies within its longest edge ``L`` of each of the
        face's corners. On a grid of square cells at least ``L`` wide, the cells
        holding a projected corner, grown by one cell, therefore cover the face's
        image. Cells are as wide as the 99th-percentile edge; the faces with a
        longer edge mark the cells of their projected bounding boxes instead.
        When cells would be large against the image (big faces) the grid would
        not cull much, and with more vertices than pixels projecting them costs
        more than the rays it saves: then the image of the bounding box, cut to
        the disc of the mesh's reach, is used instead.
        """
        h, w = camera.height, camera.width
        pos, right, upv = camera.basis
        s = camera.pixel_size_normalised
        cell = max(4, int(np.ceil(self._cell_edge / s)))
        # The grid costs a projection of every vertex: worth it while there are
        # fewer vertices than pixels.
        if cell * 8 <= max(h, w) and len(self._used_normalised) <= h * w:
            return self._grid_candidates(camera, cell)
        x_box, y_box = self._corners @ right, self._corners @ upv
        ys = (h / 2.0 - np.arange(h) - 0.5) * s
        half = np.sqrt(np.maximum(self._reach**2 - ys**2, 0.0)) + s
        inside = (ys >= y_box.min() - s) & (ys <= y_box.max() + s) & (np.abs(ys) <= self._reach + s)
        lo = np.maximum(x_box.min(), -half) - s
        hi = np.minimum(x_box.max(), half) + s
        c0 = np.clip(np.ceil(lo / s + w / 2.0 - 0.5), 0, w).astype(np.int64)
        c1 = np.clip(np.floor(hi / s + w / 2.0 - 0.5) + 1, 0, w).astype(np.int64)
        counts = np.where(inside, np.maximum(c1 - c0, 0), 0)
        rows = np.repeat(np.arange(h), counts)
        start = np.cumsum(counts) - counts
        cols = np.arange(counts.sum()) - np.repeat(start, counts) + np.repeat(c0, counts)
        return rows * w + cols, rows, cols

    def _grid_candidates(self, camera: Camera, cell: int):
        h, w = camera.height, camera.width
        pos, right, upv = camera.basis
        s = camera.pixel_size_normalised
        axes = np.stack([right, upv], axis=1).astype(np.float32)
        q = self._used_normalised @ axes
        # Pixel coordinates (col, row) of the vertices, then cells; one cell of
        # padding on each side holds vertices just outside the image.
        gc = np.floor((q[:, 0] / s + w / 2.0) / cell).astype(np.int64) + 1
        gr = np.floor((h / 2.0 - q[:, 1] / s) / cell).astype(np.int64) + 1
        nr, nc = -(-h // cell) + 2, -(-w // cell) + 2
        keep = (gr >= 0) & (gr < nr) & (gc >= 0) & (gc < nc)
        grid = np.zeros((nr, nc), dtype=bool)
        grid[gr[keep], gc[keep]] = True
        if len(self._long_faces):
            # Faces with an edge longer than a cell: mark their bounding boxes.
            p = self._normalised[self._long_faces] @ axes  # (m, 3, 2)
            c_lo = np.floor((p[..., 0].min(1) / s + w / 2.0) / cell).astype(np.int64) + 1
            c_hi = np.floor((p[..., 0].max(1) / s + w / 2.0) / cell).astype(np.int64) + 1
            r_lo = np.floor((h / 2.0 - p[..., 1].max(1) / s) / cell).astype(np.int64) + 1
            r_hi = np.floor((h / 2.0 - p[..., 1].min(1) / s) / cell).astype(np.int64) + 1
            c_lo, c_hi = np.clip(c_lo, 0, nc - 1), np.clip(c_hi, 0, nc - 1)
            r_lo, r_hi = np.clip(r_lo, 0, nr - 1), np.clip(r_hi, 0, nr - 1)
            diff = np.zeros((nr + 1, nc + 1), dtype=np.int64)
            np.add.at(diff, (r_lo, c_lo), 1)
            np.add.at(diff, (r_lo, c_hi + 1), -1)
            np.add.at(diff, (r_hi + 1, c_lo), -1)
            np.add.at(diff, (r_hi + 1, c_hi + 1), 1)
            grid |= diff.cumsum(0).cumsum(1)[:nr, :nc] > 0
        grown = grid.copy()
        grown[1:] |= grid[:-1]
        grown[:-1] |= grid[1:]
        g2 = grown.copy()
        g2[:, 1:] |= grown[:, :-1]
        g2[:, :-1] |= grown[:, 1:]
        cells = g2[1:-1, 1:-1]
        mask = np.repeat(np.repeat(cells, cell, axis=0)[:h], cell, axis=1)[:, :w]
        pix = np.flatnonzero(mask)
        return pix, pix // w, pix % w

    def cast_views(
        self, views: Iterable[tuple[float, float]], width: int, height: int, margin: float = 0.05
    ) -> list[Hits]:
        """:meth:`cast` for each (azimuth, elevation) of ``views``."""
        return [self.cast(self.camera(az, el, width, height, margin)) for az, el in views]

    # ------------------------------------------------------------------ per pixel
    def points(self, hits: Hits) -> np.ndarray:
        """``(H, W, 3)`` world hit points (NaN on the background)."""
        out = np.full(hits.face.shape + (3,), np.nan)
        m = hits.mask
        corners = self.vertices[self.faces[hits.face[m]]]
        out[m] = np.einsum("kj,kjd->kd", hits.barycentric[m].astype(np.float64), corners)
        return out

    def nearest_vertex(self, hits: Hits) -> np.ndarray:
        """``(H, W)`` int64: the corner of the hit face nearest (in 3D) to the hit
        point, −1 on the background (the 2D→3D projection of 000, Section 3.7)."""
        out = np.full(hits.face.shape, -1, dtype=np.int64)
        m = hits.mask
        fv = self.faces[hits.face[m]]
        corners = self.vertices[fv]
        p = np.einsum("kj,kjd->kd", hits.barycentric[m].astype(np.float64), corners)
        d = ((corners - p[:, None, :]) ** 2).sum(axis=2)
        out[m] = fv[np.arange(len(fv)), d.argmin(axis=1)]
        return out

    def visible_faces(self, hits: Hits) -> np.ndarray:
        """Sorted ids of the faces that own at least one pixel of ``hits``."""
        f = hits.face[hits.mask]
        return np.unique(f)

    def visible_vertices(self, hits: Hits, depth_test: bool = True,
                         tested: np.ndarray | None = None) -> np.ndarray:
        """``(n,)`` bool: vertices visible in ``hits``.

        A vertex is visible when a face it belongs to owns at least one pixel or,
        with ``depth_test``, when its normal faces the camera and it projects
        inside the image no deeper than the depth image at its pixel plus two pixel
        widths (so vertices of faces
        smaller than a pixel, which no pixel centre hits, still count when nothing
        hides them). A vertex falling on a background pixel counts only through its
        faces: at the silhouette the depth image says nothing. Vertices no face
        uses are never visible. ``tested`` (sorted ids of used vertices) restricts
        the depth test to those vertices: the test's one pass then visits only them.
        """
        return self.visible_sum(hits, None, tested, depth_test)[0]

    def visible_sum(self, hits: Hits, values: np.ndarray | None,
                    tested: np.ndarray | None = None,
                    depth_test: bool = True) -> tuple[np.ndarray, float]:
        """:meth:`visible_vertices` and the sum of the per-vertex ``values`` over the
        visible vertices (of ``tested`` only, when given), from the same pass; the sum
        is 0 without ``values``."""
        seen = np.zeros(len(self.vertices), dtype=bool)
        seen[self.faces[hits.face[hits.mask]].ravel()] = True
        ids = self._used_ids if tested is None else tested
        v = np.zeros(0) if values is None else np.asarray(values, dtype=np.float64)
        if not depth_test:
            return seen, float(v[ids][seen[ids]].sum()) if len(v) else 0.0
        cam = hits.camera
        pos, right, upv = cam.basis
        axes = np.stack([right, upv, pos], axis=1).astype(np.float32)
        # One pass over the vertices (facing, projection, pixel and depth tests
        # fused, and the sum): the same test as the array expression it replaces,
        # without its million-row temporaries per view.
        total = _depth_test(self._normalised, self.vertex_normals, ids, seen,
                            np.ascontiguousarray(hits.depth), axes,
                            float(cam.pixel_size_normalised), cam.width, cam.height,
                            float(self.frame.radius), 2.0 * float(cam.pixel_size), v)
        return seen, float(total)

    # ------------------------------------------------------------------ normals
    @property
    def face_normals(self) -> np.ndarray:
        """``(m, 3)`` float64 unit face normals (right-handed in the corner order), zero
        for faces without area."""
        if self._face_normals is None:
            self._face_normals = np.empty((len(self.faces), 3))
            _face_normals(self.vertices, self.faces, self._face_normals)
        return self._face_normals

    def _normal_sums(self) -> np.ndarray:
        """Per vertex, the sum of its faces' cross products (length 2 · area)."""
        per_corner = np.zeros((3, len(self.vertices), 3))
        _corner_normal_sums(self.vertices, self.faces, per_corner)
        return per_corner[0] + per_corner[1] + per_corner[2]

    @property
    def vertex_normals(self) -> np.ndarray:
        """``(n, 3)`` float32 unit normals for smooth shading: area-weighted over the faces
        around each vertex, vertices at the same position (UV or normal seams)
        sharing one normal."""
        if self._vertex_normals is None:
            sums = self._normal_sums()
            from workers.mesh.repair import weld_groups

            group, first = ((None, self.vertices) if self._welded
                            else weld_groups(self.vertices, 0.0))
            if len(first) < len(self.vertices):
                merged = np.stack([np.bincount(group, sums[:, d]) for d in range(3)], axis=1)
                sums = merged[group]
            length = np.linalg.norm(sums, axis=1, keepdims=True)
            self._vertex_normals = np.divide(sums, length, out=np.zeros_like(sums),
                                             where=length > 0).astype(np.float32)
        return self._vertex_normals
