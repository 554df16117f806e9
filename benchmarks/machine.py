"""The machine a benchmark ran on, for the heading of its results file: the core count
and the load average, so that a reader can tell a quiet run from a shared one."""

from __future__ import annotations

import os


def machine_load() -> str:
    """``load average 0.8 (1 min) / 1.2 (5 min) on 2 cores``, read now."""
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min) / {five:.1f} (5 min) on {os.cpu_count()} cores"
