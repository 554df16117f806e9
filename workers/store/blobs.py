"""The blob store: uploads (content-addressed) and per-job artifacts in a data directory."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from pathlib import Path

_SHA256 = re.compile(r"[0-9a-f]{64}")
_FORMAT = re.compile(r"[a-z0-9]{1,16}")


class BlobIntegrityError(RuntimeError):
    """A stored upload does not hold the bytes its content address names: a bug or a
    damaged data directory, never bad input. Raised instead of running a job on it."""

ARTIFACT_MEDIA_TYPES = {
    ".glb": "model/gltf-binary",
    ".npz": "application/octet-stream",
    ".json": "application/json",
    ".png": "image/png",
}


class BlobStore:
    def __init__(self, root: Path):
        self.root = Path(root)
        self.uploads = self.root / "uploads"
        self.artifacts = self.root / "artifacts"
        self.tmp = self.root / "tmp"
        for d in (self.uploads, self.artifacts, self.tmp):
            d.mkdir(parents=True, exist_ok=True)

    # uploads -------------------------------------------------------------------------
    def upload_path(self, sha256: str, fmt: str) -> Path:
        """An upload's content address. ValueError for anything but a full lower-case
        SHA-256 hex digest and a plain format name (an empty hash once named one blob
        that every cut-off upload then shared)."""
        if not (isinstance(sha256, str) and _SHA256.fullmatch(sha256)):
            raise ValueError(f"not a SHA-256 hex digest: {sha256!r}")
        if not (isinstance(fmt, str) and _FORMAT.fullmatch(fmt)):
            raise ValueError(f"not a format name: {fmt!r}")
        return self.uploads / sha256[:2] / f"{sha256}.{fmt}"

    def new_temp(self, suffix: str = "") -> Path:
        return self.tmp / f"{os.getpid()}-{os.urandom(8).hex()}{suffix}"

    def adopt_upload(self, temp: Path, sha256: str, fmt: str) -> Path:
        """Move a fully received upload into its content address.

        ``sha256`` is the digest of ``temp``'s bytes, computed as they were written.
        When a blob of that address exists already (the same upload, maybe from another
        caller) it is kept only after its own digest is checked equal; one that does not
        match raises :class:`BlobIntegrityError` (and the upload is dropped), so no job
        ever runs on bytes other than the ones it was given.
        """
        final = self.upload_path(sha256, fmt)
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():
            temp.unlink(missing_ok=True)
            with open(final, "rb") as fh:
                stored = hashlib.file_digest(fh, "sha256").hexdigest()
            if stored != sha256:
                raise BlobIntegrityError(
                    f"stored upload {final} has SHA-256 {stored}, not the {sha256} it is "
                    "named by")
        else:
            os.replace(temp, final)
        return final

    # artifacts -----------------------------------------------------------------------
    def job_dir(self, job_id: str) -> Path:
        return self.artifacts / job_id

    def artifact_path(self, job_id: str, name: str) -> Path | None:
        if "/" in name or "\\" in name or name.startswith("."):
            return None
        path = self.job_dir(job_id) / name
        return path if path.is_file() else None

    def list_artifacts(self, job_id: str) -> list[dict]:
        d = self.job_dir(job_id)
        if not d.is_dir():
            return []
        return [
            {
                "name": p.name,
                "size": p.stat().st_size,
                "media_type": ARTIFACT_MEDIA_TYPES.get(p.suffix, "application/octet-stream"),
            }
            for p in sorted(d.iterdir())
            if p.is_file() and not p.name.startswith(".")
        ]

    def copy_artifacts(self, src_job: str, dst_job: str) -> None:
        """Give a cache hit its own copy (hard links where possible) of an earlier job's files."""
        src, dst = self.job_dir(src_job), self.job_dir(dst_job)
        dst.mkdir(parents=True, exist_ok=True)
        for p in src.iterdir():
            if not p.is_file() or p.name.startswith("."):
                continue
            try:
                os.link(p, dst / p.name)
            except OSError:
                shutil.copy2(p, dst / p.name)

    def delete_artifacts(self, job_id: str) -> None:
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

