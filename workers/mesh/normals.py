"""Angle-weighted vertex normals, as trimesh computes ``Trimesh.vertex_normals``, in one pass.

Thürrner and Wüthrich (1998, "Computing vertex normals from polygonal facets", JGT
3(1)): each face's unit normal counts at a corner with the face's angle there. trimesh
builds this from cached face normals, face angles, a sparse vertex × face matrix and
three normalisations, each a pass over the whole mesh; here one numba kernel walks
the faces once with the same arithmetic, in the same order:

- face normal: ``(b − a) × (c − b)`` scaled by the reciprocal of its norm; a face
  whose cross product is not longer than ``TOL_ZERO`` (1e-13) has none and is left
  out (trimesh: a zero normal, dropped by its ``|n|² > 0.5`` test);
- corner angles: numpy's ``arccos`` of the clipped dot products of the unit edges
  at the first two corners, ``π`` minus both at the third; a face with an angle below
  ``tol.merge`` (1e-8) gets weight 0 at every corner, and a vertex whose faces all
  weigh 0 takes weight 1 from each of them (trimesh's fallback for thin faces);
- the weighted sum per vertex over its faces in ascending face order (the sparse
  product's order), normalised as trimesh's ``unitize`` does (a sum not longer than
  ``TOL_ZERO`` is scaled by its own norm, not divided by it).

The result equals trimesh's to the last bit or within a rounding of the float64
sums (``tests/test_mesh_io.py`` compares them); the exported GLB stores float32.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

#: trimesh.util.TOL_ZERO: shorter vectors count as zero.
TOL_ZERO = float(np.finfo(np.float64).resolution * 100)
#: trimesh.tol.merge: a face with a smaller corner angle (radians) is degenerate.
ANGLE_TOL = 1e-8


@nb.njit(cache=True, inline="always")
def _unit3(x, y, z):
    """trimesh.util.unitize of one row: times the reciprocal norm when the norm
    exceeds TOL_ZERO, else times the norm."""
    norm = math.sqrt(x * x + y * y + z * z)
    if norm > TOL_ZERO:
        norm = 1.0 / norm
    return x * norm, y * norm, z * norm


@nb.njit(cache=True, nogil=True)
def _face_terms(v, f, normals, cos0, cos1):
    """Per face: its unit normal (NaN row when it has none) and the clipped cosines
    of its first two corner angles."""
    for i in range(f.shape[0]):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        ax, ay, az = v[a, 0], v[a, 1], v[a, 2]
        bx, by, bz = v[b, 0], v[b, 1], v[b, 2]
        cx, cy, cz = v[c, 0], v[c, 1], v[c, 2]
        # triangles.cross: (b − a) × (c − b)
        e0x, e0y, e0z = bx - ax, by - ay, bz - az
        e1x, e1y, e1z = cx - bx, cy - by, cz - bz
        nx = e0y * e1z - e0z * e1y
        ny = e0z * e1x - e0x * e1z
        nz = e0x * e1y - e0y * e1x
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if norm > TOL_ZERO:
            r = 1.0 / norm
            normals[i, 0], normals[i, 1], normals[i, 2] = nx * r, ny * r, nz * r
        else:
            normals[i, 0] = np.nan
        # triangles.angles: unit edges u = b − a, w = c − a, t = c − b
        ux, uy, uz = _unit3(bx - ax, by - ay, bz - az)
        wx, wy, wz = _unit3(cx - ax, cy - ay, cz - az)
        tx, ty, tz = _unit3(cx - bx, cy - by, cz - bz)
        cos0[i] = min(max(ux * wx + uy * wy + uz * wz, -1.0), 1.0)
        cos1[i] = min(max(-ux * tx + -uy * ty + -uz * tz, -1.0), 1.0)


@nb.njit(cache=True, nogil=True)
def _sum_normals(f, normals, r0, r1, n_vertices, out):
    """Angle-weighted sums of the face normals at each vertex (``r0``, ``r1``: the
    first two corner angles), then unitised."""
    angles = np.empty((f.shape[0], 3))
    for i in range(f.shape[0]):
        a0, a1 = r0[i], r1[i]
        a2 = np.pi - a0 - a1
        if a0 < ANGLE_TOL or a1 < ANGLE_TOL or a2 < ANGLE_TOL:
            a0 = a1 = a2 = 0.0
        angles[i, 0], angles[i, 1], angles[i, 2] = a0, a1, a2
    weight = np.zeros(n_vertices)
    any_zero = False
    for i in range(f.shape[0]):
        if np.isnan(normals[i, 0]):
            continue
        for k in range(3):
            weight[f[i, k]] += angles[i, k]
            if angles[i, k] == 0.0:
                any_zero = True
    for i in range(f.shape[0]):
        if np.isnan(normals[i, 0]):
            continue
        for k in range(3):
            j = f[i, k]
            w = angles[i, k]
            if any_zero and not weight[j] > 0.0:
                w = 1.0
            out[j, 0] += w * normals[i, 0]
            out[j, 1] += w * normals[i, 1]
            out[j, 2] += w * normals[i, 2]
    for j in range(n_vertices):
        out[j, 0], out[j, 1], out[j, 2] = _unit3(out[j, 0], out[j, 1], out[j, 2])


def angle_weighted_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(n, 3)`` float64 vertex normals: trimesh's ``Trimesh.vertex_normals`` of the
    same vertices and faces (see the module's notes); zero rows for vertices no
    usable face touches."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    normals = np.empty((len(f), 3))
    cos0, cos1 = np.empty(len(f)), np.empty(len(f))
    out = np.zeros((len(v), 3))
    if len(f):
        _face_terms(v, f, normals, cos0, cos1)
        # numpy's arccos, as trimesh takes it (its vector loops round differently
        # from the C library's acos that numba would call)
        _sum_normals(f, normals, np.arccos(cos0), np.arccos(cos1), len(v), out)
    return out
