"""numba's one-off set-up is the first job's ``startup`` stage, and only the first's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SCRIPT = r"""
import json, sys, tempfile
from pathlib import Path
import trimesh
from workers.pipeline import run_pipeline
from workers.spec import resolve_spec

stages = []
with tempfile.TemporaryDirectory() as tmp:
    path = Path(tmp) / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=2).export(path)
    for k in range(2):
        seen = []
        result = run_pipeline(path, "ply", resolve_spec({"methods": ["lee2005"]}),
                              Path(tmp) / f"out{k}", lambda f, s: seen.append(s))
        stages.append({"timings": result.timings, "progress": seen})
print(json.dumps(stages))
"""


def test_only_the_first_job_of_a_process_sets_numba_up():
    out = subprocess.run([sys.executable, "-c", _SCRIPT], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True)
    first, second = json.loads(out.stdout.strip().splitlines()[-1])
    assert list(first["timings"])[:3] == ["startup", "load", "repair"]
    assert first["progress"][0] == "start-up"
    assert first["timings"]["startup"] > 0
    assert "startup" not in second["timings"] and "start-up" not in second["progress"]
    assert {"load", "repair", "lee2005", "export"} <= set(second["timings"])
