"""The blob store: uploads (content-addressed) and per-job artifacts in a data directory."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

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
        return self.uploads / sha256[:2] / f"{sha256}.{fmt}"

    def new_temp(self, suffix: str = "") -> Path:
        return self.tmp / f"{os.getpid()}-{os.urandom(8).hex()}{suffix}"

    def adopt_upload(self, temp: Path, sha256: str, fmt: str) -> Path:
        """Move a fully received upload into its content address (dropping duplicates)."""
        final = self.upload_path(sha256, fmt)
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():
            temp.unlink(missing_ok=True)
        else:
            os.replace(temp, final)
        return final

    def delete_upload(self, path: str | os.PathLike) -> bool:
        """Delete one stored upload (a path under ``uploads/``; anything else is left
        alone). True when a file was removed."""
        p = Path(path)
        try:
            p.resolve().relative_to(self.uploads.resolve())
        except ValueError:
            return False
        try:
            p.unlink()
        except (FileNotFoundError, IsADirectoryError):
            return False
        # (The shard folder stays: the door may be moving an upload into it right now.)
        return True

    def stored_uploads(self, older_than_s: float = 0.0) -> list[Path]:
        """Every stored upload last written more than ``older_than_s`` ago."""
        import time

        cutoff = time.time() - older_than_s
        found = []
        for p in self.uploads.rglob("*"):
            try:
                if p.is_file() and p.stat().st_mtime < cutoff:
                    found.append(p)
            except OSError:  # deleted meanwhile
                pass
        return found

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

