"""Meshes the tests build: shapes with known salient features, serialised on demand."""

from __future__ import annotations

import numpy as np
import trimesh


def sphere(subdivisions: int = 3, radius: float = 1.0) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def bumpy_sphere(subdivisions: int = 4, height: float = 0.25, width: float = 0.2,
                 direction=(0.0, 0.0, 1.0)) -> trimesh.Trimesh:
    """A unit sphere with one Gaussian bump: the bump is the salient region."""
    m = sphere(subdivisions)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    v = m.vertices.copy()
    unit = v / np.linalg.norm(v, axis=1, keepdims=True)
    angle = np.arccos(np.clip(unit @ d, -1, 1))
    v += unit * (height * np.exp(-(angle / width) ** 2))[:, None]
    return trimesh.Trimesh(v, m.faces, process=False)


def bump_vertices(mesh: trimesh.Trimesh, direction=(0.0, 0.0, 1.0), max_angle=0.3):
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    return np.arccos(np.clip(unit @ d, -1, 1)) < max_angle


def encode(mesh: trimesh.Trimesh, fmt: str) -> bytes:
    """The mesh as a file of format ``fmt`` (obj, ply, stl, off, glb)."""
    data = mesh.export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


def obj_text(vertices, faces, extra: str = "") -> bytes:
    lines = [f"v {x} {y} {z}" for x, y, z in vertices]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    return ("\n".join(lines) + "\n" + extra).encode()
