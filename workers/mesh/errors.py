"""The one exception type that mesh input/output raises for bad input.

A worker turns :class:`MeshError` into a failed job whose error is
``{"code": err.code, "message": err.message}``; anything else escaping the mesh
package is a bug, not bad input.
"""

from __future__ import annotations

#: Every code :class:`MeshError` is raised with, and what it means.
CODES: dict[str, str] = {
    "unsupported_format": "the format is not one Salience reads",
    "unparseable_mesh": "the parser could not read the file (garbage, truncated, malformed)",
    "external_resource": "a glTF refers to a file outside the upload (buffer or image URI)",
    "empty_mesh": "the file parsed but holds no vertices or no triangle mesh",
    "no_faces": "the file has vertices but no faces (a point cloud or lines)",
    "non_finite": "some vertex coordinates are NaN or infinite",
    "coordinates_too_large": "some vertex coordinates are beyond the float32 range that "
    "glTF positions have (about ±3.4e38): areas and lengths would overflow",
    "bad_face_index": "a face refers to a vertex index outside the vertex list",
    "degenerate_mesh": "nothing usable remains after dropping degenerate and duplicate faces",
    "frame_mismatch": "a frame of an animation has other vertices or faces than frame 0",
    "unsafe_archive": "a frame archive has a member path outside it, or encrypted members",
    "archive_too_large": "a frame archive exceeds the member-count or uncompressed-size limit",
    "no_frames": "a frame archive holds no mesh file",
    "mixed_frames": "a frame archive mixes mesh formats",
    "animation_too_large": "frames × vertices exceeds the animation size limit",
    "bad_interest_points": "interest / salient point ids are out of range, or none is visible",
    "scan_integration": "registered scans that cannot be integrated: fewer than two, or a "
    "scan that overlaps none of the scans before it",
    "lod_too_large": "a level of detail asks for as many faces as the level above it, or more",
    "attention_model": "visual_attention's SVM model is missing, unreadable or not configured",
    "saliency_model": "learned saliency's model file is missing, unreadable or for other "
    "features",
}


class MeshError(ValueError):
    """Bad mesh input, with a stable machine-readable ``code``.

    Parameters
    ----------
    code : str
        One of :data:`CODES`.
    message : str
        What is wrong, for a person: counts, indices, the parser's own message.
    """

    def __init__(self, code: str, message: str) -> None:
        if code not in CODES:
            raise ValueError(f"unknown MeshError code {code!r}")
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message

    def to_dict(self) -> dict[str, str]:
        """The job error body, ``{"code": ..., "message": ...}``."""
        return {"code": self.code, "message": self.message}
