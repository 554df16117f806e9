"""The progress callback every long stage reports through, and the stages' timer."""

import time
from collections.abc import Callable
from contextlib import contextmanager

#: ``progress(fraction, stage)``: ``fraction`` in [0, 1] of the current unit of work,
#: ``stage`` a short human-readable name ("curvature", "scale 3/5", ...).
Progress = Callable[[float, str], None]


def null_progress(fraction: float, stage: str) -> None:
    """A progress callback that ignores every report."""


def scaled(progress: Progress, start: float, end: float, prefix: str = "") -> Progress:
    """Map a sub-task's [0, 1] progress onto ``[start, end]`` of the parent's."""

    def report(fraction: float, stage: str) -> None:
        f = min(max(float(fraction), 0.0), 1.0)
        progress(start + (end - start) * f, f"{prefix}{stage}" if prefix else stage)

    return report


class StageTimer:
    """Wall-clock seconds of a job's named stages (``report.json``'s ``timings_s``); a
    stage entered more than once (one per scan of an integration job) adds up."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._seconds: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            total = self._seconds.get(name, 0.0) + time.perf_counter() - t0
            self._seconds[name] = total
            self.timings[name] = round(total, 6)
