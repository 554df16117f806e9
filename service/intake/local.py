"""The command line's intake: ``salience run`` and ``submit`` take files from disk through
the same steps as the HTTP door (:mod:`service.intake.prepare`), in this process, with
no size limit, leaving the given files as they are."""

from __future__ import annotations

from pathlib import Path

from service.intake.gltf import embed_from_folder
from service.intake.prepare import Intake, Part, sniff

#: The CLI reads files of any size (the HTTP door's limit is for untrusted callers).
_NO_LIMIT = 1 << 62


def prepare_files(paths: list[Path], work: Path, fmt: str | None = None,
                  scans: bool = False) -> Part:
    """The files of one ``salience run`` → the part the pipeline reads; files it makes
    (unpacked, packed, embedded) go into ``work``, under the names the job's report
    shows. ``fmt`` overrides the format of a lone file (``--format``); ``scans``: the
    files are registered scans (an integration job)."""

    def new_file(name: str) -> Path:
        folder = work / str(len(list(work.iterdir())))  # one per file: names may repeat
        folder.mkdir()
        return folder / name

    parts = []
    for path in paths:
        part = Part(filename=path.name, path=path, size=path.stat().st_size)
        if fmt is not None and len(paths) == 1 and not path.name.lower().endswith(".gz"):
            part.format = fmt
        else:
            sniff(part)
        parts.append(part)
    intake = Intake(new_file, _NO_LIMIT, owns_parts=False)
    return intake.prepare(parts, folder=paths[0].parent, fmt=fmt, scans=scans)


def self_contained_gltf(path: Path, work: Path) -> Path:
    """A ``.gltf`` with the files it names beside it embedded, written into ``work``
    (``salience submit`` uploads one file); the file itself when it names none."""
    data = embed_from_folder(path)
    if data is None:
        return path
    out = work / path.name
    out.write_bytes(data)
    return out
