"""The job spec's ``integrate`` option: the parameters of saliency-guided scan
integration (002 Sec. 5.3), light enough for the door to import.

``workers.spec`` carries it next to ``segment``: a job with ``integrate`` reads its
upload as registered scans (two or more files, or one zip of them) and integrates them
(:mod:`workers.pipeline_scans`, :mod:`workers.segmentation.scans`).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class IntegrateSpec(BaseModel):
    """Parameters of the saliency-guided scan integration (002 Sec. 5.3)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    overlap: float = Field(default=3.0, gt=0.0, le=100.0,
                           description="Overlap threshold on the closest-point distance, "
                           "in mean edge lengths R (Sec. 5.3.1 gives none).")
    sphere: float = Field(default=1.5, gt=0.0, le=100.0,
                          description="Radius r of the averaging sphere in mean edge "
                          "lengths (Sec. 5.3.1: r = 1.5 R).")
    icp_iterations: int = Field(default=50, ge=0, le=1000,
                                description="At most this many ICP steps (Sec. 5.3.2).")
