"""Peers from the base commit, for benchmarks that compare a module with its previous
version in one process, and the best-of timing they share."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def module_at(base: str, path: str, name: str):
    """The file ``path`` (e.g. ``workers/mesh/repair.py``) of commit ``base``, imported
    as a module called ``name`` (registered in ``sys.modules``: dataclasses look their
    module up there)."""
    src = subprocess.run(["git", "show", f"{base}:{path}"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    file = Path(tempfile.mkdtemp(prefix=f"salience-{name}-")) / f"{name}.py"
    file.write_text(src)
    spec = importlib.util.spec_from_file_location(name, file)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def best_of(fn, repeats: int):
    """(wall s, CPU s of that run over all threads, result) of the fastest of
    ``repeats`` calls (CPU time does not count the time the process waited for a
    core, so it varies less than wall time)."""
    best, cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t0
        if wall < best:
            best, cpu = wall, time.process_time() - c0
    return best, cpu, out
