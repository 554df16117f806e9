"""A process's one-off set-up of numba, timed as the ``startup`` stage of its first job."""

from __future__ import annotations

import numpy as np

from workers.geometry.measures import bounding_box_diagonal
from workers.progress import Progress, StageTimer

_started = False


def start_numba(timer: StageTimer, progress: Progress) -> None:
    """Set numba up in this process, once, timed as ``timer``'s ``startup`` stage
    (reported to ``progress`` as "start-up").

    numba builds its typing and target registries on the first kernel call of a
    process (a fixed cost, whatever the kernel and the mesh; ``benchmarks/job.py``
    measures it), so without this the first job of a fresh process (``salience
    run``'s) would count that inside whichever of its stages first calls a kernel.
    Here it is its own
    stage, and only the job that pays it reports it: service workers pay it in
    :func:`workers.pipeline.warm_up`, before their first job, and the later jobs of
    one process (``salience run --each``) not at all. Loading a cached kernel
    (:func:`bounding_box_diagonal`'s) is what triggers it.
    """
    global _started
    if _started:
        return
    progress(0.0, "start-up")
    with timer.stage("startup"):
        bounding_box_diagonal(np.zeros((1, 3)))
    _started = True
