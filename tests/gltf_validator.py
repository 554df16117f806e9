"""Run the Khronos glTF-Validator (npm ``gltf-validator``) on files from tests.

``make test`` runs ``npm ci`` first, so the validator is normally present; when
node or the package is missing the calling test is skipped with the reason.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "gltf_validate.mjs"
PACKAGE = ROOT / "node_modules" / "gltf-validator"


def _missing(reason: str):
    # CI sets SALIENCE_REQUIRE_VALIDATOR=1: there a missing validator is a failure.
    if os.environ.get("SALIENCE_REQUIRE_VALIDATOR") == "1":
        pytest.fail(reason + " (required: SALIENCE_REQUIRE_VALIDATOR=1)")
    pytest.skip(reason)


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        _missing("node is not installed; the glTF validator needs it (make test installs it)")
    if not PACKAGE.is_dir():
        _missing("node_modules/gltf-validator is missing; run `npm ci` (make test does)")
    return node


def validate_many(paths: list[str | os.PathLike[str]]) -> list[dict[str, Any]]:
    """Validate several files in one node process (start-up is ~0.3 s).

    Returns
    -------
    list of dict
        One report per file: ``path``, ``numErrors``, ``numWarnings``,
        ``numInfos``, ``numHints``, ``messages`` (each with ``code``,
        ``severityName``, ``message``, ``pointer``) and ``error`` (a string when
        the validator could not read the file at all).
    """
    node = _node()
    proc = subprocess.run(
        [node, str(SCRIPT), *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"gltf_validate.mjs failed ({proc.returncode}): {proc.stderr.strip()}")
    return json.loads(proc.stdout)["files"]


def validate_glb(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The validator's report for one file (see :func:`validate_many`)."""
    return validate_many([path])[0]


def _describe(report: dict[str, Any], severities: tuple[str, ...]) -> str:
    lines = [f"{report['path']}: {report['numErrors']} errors"]
    if report.get("error"):
        lines.append(f"  validator could not read it: {report['error']}")
    for m in report["messages"]:
        if m["severityName"] in severities:
            lines.append(f"  {m['severityName']} {m['code']} at {m['pointer']}: {m['message']}")
    return "\n".join(lines)


def assert_valid_glb(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Assert the validator finds zero errors; return the report (warnings allowed)."""
    report = validate_glb(path)
    assert report["numErrors"] == 0, _describe(report, ("error", "warning"))
    return report


def assert_all_valid(paths: list[str | os.PathLike[str]]) -> list[dict[str, Any]]:
    """:func:`assert_valid_glb` for several files with one node start."""
    reports = validate_many(paths)
    bad = [r for r in reports if r["numErrors"]]
    assert not bad, "\n".join(_describe(r, ("error", "warning")) for r in bad)
    return reports
