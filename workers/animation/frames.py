"""Read an animation: frame files (a zip or a multi-file upload), or an animated glTF.

Every frame must share one connectivity: the same vertex count and the same faces
after loading. The first frame is loaded with :func:`workers.mesh.load.load_mesh`
and keeps its visuals (it is what ``saliency.glb`` exports); the others contribute
their vertex positions only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from workers.mesh.archive import MeshArchive
from workers.mesh.errors import MeshError
from workers.mesh.gltf_container import read_glb
from workers.mesh.load import LoadedMesh, load_mesh

#: Largest frames × vertices an animation may hold (float64 positions: 480 MB).
MAX_VERTEX_FRAMES = 20_000_000


@dataclass
class Animation:
    """Frames of one animated mesh, in the input's vertex order.

    Attributes
    ----------
    base : trimesh.Trimesh
        Frame 0 as loaded (with visuals).
    frames : (F, n, 3) float64
        Vertex positions of every frame (``frames[0] == base.vertices``).
    names : list of str
        Frame file names (or ``t=…s`` for a sampled glTF).
    times : (F,) float64 or None
        Seconds of each frame for a sampled glTF animation; None for frame files
        (played at :data:`DEFAULT_FPS`).
    colours : (n, 3) float64 in [0, 1] or None
        Per-vertex RGB (sRGB values as stored) of the base frame, None without colour.
    """

    base: trimesh.Trimesh
    frames: np.ndarray
    names: list[str]
    times: np.ndarray | None = None
    colours: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)
    source: str = "frames"

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.base.faces, dtype=np.int64)


DEFAULT_FPS = 30.0


def _mismatch(k: int, name: str, ref_name: str, what: str) -> MeshError:
    return MeshError(
        "frame_mismatch",
        f"frame {k} ({name!r}; frames count from 0) {what} than frame 0 ({ref_name!r}): every "
        "frame of an animation must have the same vertices and faces",
    )


def check_frame(k: int, name: str, mesh: trimesh.Trimesh, ref: trimesh.Trimesh,
                ref_name: str) -> None:
    """Raise ``frame_mismatch`` when frame k's connectivity differs from frame 0's."""
    nv, nr = len(mesh.vertices), len(ref.vertices)
    if nv != nr:
        raise _mismatch(k, name, ref_name, f"has {nv} vertices, a different count")
    if mesh.faces.shape != ref.faces.shape:
        raise _mismatch(k, name, ref_name, f"has {len(mesh.faces)} faces, a different count")
    diff = np.flatnonzero(np.any(mesh.faces != ref.faces, axis=1))
    if len(diff):
        raise _mismatch(
            k, name, ref_name,
            f"has the same counts but {len(diff)} different faces (first: face {int(diff[0])} is "
            f"{mesh.faces[diff[0]].tolist()} instead of {ref.faces[diff[0]].tolist()})",
        )


def mesh_colours(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """Per-vertex RGB in [0, 1]: vertex colours, else the texture at the UV, else the material.

    None when the mesh carries no colour at all (trimesh's default grey counts as none).
    """
    visual = mesh.visual
    try:
        if isinstance(visual, trimesh.visual.ColorVisuals):
            if visual.kind != "vertex" and visual.kind != "face":
                return None
            return np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        if isinstance(visual, trimesh.visual.TextureVisuals):
            material = visual.material
            has_image = getattr(material, "image", None) is not None or getattr(
                material, "baseColorTexture", None) is not None
            if visual.uv is not None and has_image:
                return np.asarray(visual.to_color().vertex_colors, dtype=np.float64)[:, :3] / 255.0
            colour = getattr(material, "baseColorFactor", None)
            if colour is None:
                colour = getattr(material, "diffuse", None)
            if colour is not None:
                c = np.asarray(colour, dtype=np.float64)[:3]
                c = c / 255.0 if c.max() > 1.0 else c
                return np.tile(c, (len(mesh.vertices), 1))
    except Exception:  # noqa: BLE001 - colour is optional: a visual trimesh cannot sample
        return None
    return None


def load_frames_zip(path: str | os.PathLike[str], max_frames: int = 600) -> Animation:
    """Frames from a zip of mesh files, ordered by natural sort of their names."""
    with MeshArchive(path, "frame") as archive:
        members, notes = archive.members, list(archive.notes)
        if len(members) > max_frames:
            notes.append(f"the archive has {len(members)} frames; only the first {max_frames} "
                         "(max_frames) were used")
            members = archive.members = members[:max_frames]
        names = archive.names
        base: LoadedMesh | None = None
        frames = None
        for k, loaded in enumerate(archive):
            if base is None:
                base = loaded
                n = len(loaded.input.vertices)
                if n * len(members) > MAX_VERTEX_FRAMES:
                    raise MeshError(
                        "animation_too_large",
                        f"{len(members)} frames × {n} vertices exceeds the limit of "
                        f"{MAX_VERTEX_FRAMES:,} vertex-frames",
                    )
                frames = np.empty((len(members), n, 3))
            else:
                check_frame(k, names[k], loaded.input, base.input, names[0])
            frames[k] = loaded.input.vertices
    assert base is not None and frames is not None
    return Animation(base=base.input, frames=frames, names=names,
                     colours=mesh_colours(base.input), notes=base.notes + notes, source="zip")


def load_animation(
    path: str | os.PathLike[str], fmt: str, *, fps: float = DEFAULT_FPS, keyframes: bool = False,
    max_frames: int = 600,
) -> Animation:
    """Read any input as an animation: a zip of frames, an animated glTF, or one static mesh."""
    if fmt == "zip":
        return load_frames_zip(path, max_frames)
    if fmt in ("glb", "gltf"):
        data = Path(path).read_bytes()
        try:
            if fmt == "glb":
                gltf, binary = read_glb(data)
            else:
                import json

                gltf, binary = json.loads(data.decode("utf-8-sig")), None
        except (ValueError, UnicodeDecodeError) as exc:
            raise MeshError("unparseable_mesh",
                            f"could not parse the {fmt.upper()}: {exc}") from exc
        from workers.animation.gltf_anim import has_animation, sample_animation

        if has_animation(gltf):
            load_mesh(path, fmt)  # the usual checks (external URIs, node cycles, parse)
            try:
                s = sample_animation(gltf, binary, fps=fps, keyframes=keyframes,
                                     max_frames=max_frames)
            except MeshError:
                raise
            except (KeyError, IndexError, ValueError, TypeError) as exc:
                raise MeshError("unparseable_mesh",
                                f"could not sample the glTF animation: {type(exc).__name__}: {exc}"
                                ) from exc
            if not np.all(np.isfinite(s.frames)):
                raise MeshError("non_finite", "the sampled glTF animation has non-finite positions")
            visual = None
            if s.colours is not None:
                rgba = np.c_[s.colours, np.ones(len(s.colours))]
                visual = trimesh.visual.ColorVisuals(vertex_colors=rgba)
            base = trimesh.Trimesh(s.frames[0], s.faces, visual=visual, process=False)
            notes = s.notes + [f"sampled {len(s.times)} frames from the glTF animation "
                               f"({'keyframes' if keyframes else f'{fps:g} fps'})"]
            return Animation(base=base, frames=s.frames, names=[f"t={t:.4f}s" for t in s.times],
                             times=s.times, colours=s.colours, notes=notes, source="gltf")
    loaded = load_mesh(path, fmt)
    return Animation(base=loaded.input, frames=np.asarray(loaded.input.vertices, float)[None],
                     names=[Path(path).name], colours=mesh_colours(loaded.input),
                     notes=loaded.notes, source="static")
