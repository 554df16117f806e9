"""Settings shared by the HTTP front end, the workers and the CLI, read from ``SALIENCE_*``.

Every variable is listed in README's configuration table; keep the two in step.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path


def _env(name: str, default: str | None = None) -> str | None:
    value = os.environ.get(f"SALIENCE_{name}")
    return value if value not in (None, "") else default


def _float(name: str, default: float) -> float:
    raw = _env(name)
    try:
        return float(raw) if raw is not None else default
    except ValueError as exc:
        raise ValueError(f"SALIENCE_{name} must be a number, got {raw!r}") from exc


@dataclass(frozen=True)
class Settings:
    data_dir: Path
    database_url: str
    redis_url: str | None
    queue_name: str = "salience"
    api_keys: tuple[str, ...] = ()
    max_upload_bytes: int = 512 * 1024 * 1024
    job_time_limit_s: float = 3600.0
    lease_timeout_s: float = 30.0
    heartbeat_s: float = 2.0
    reap_interval_s: float = 5.0
    max_attempts: int = 2
    workers: int = 2
    attention_model: Path | None = None
    retention_days: float = 30.0
    saliency_model: Path | None = None

    @property
    def retention_s(self) -> float | None:
        """How long a finished job is kept (None: forever, ``SALIENCE_RETENTION_DAYS=0``)."""
        return self.retention_days * 86400.0 if self.retention_days > 0 else None

    @property
    def queue_path(self) -> Path:
        return self.data_dir / "queue.sqlite3"

    def with_(self, **changes) -> Settings:
        return replace(self, **changes)


def load_settings(data_dir: str | os.PathLike | None = None) -> Settings:
    """Read the environment; ``data_dir`` (the CLI's ``--data-dir``) overrides it."""
    root = Path(data_dir or _env("DATA_DIR", ".salience")).expanduser().resolve()
    database_url = _env("DATABASE_URL") or f"sqlite:///{root / 'jobs.sqlite3'}"
    keys = tuple(k.strip() for k in (_env("API_KEYS", "") or "").split(",") if k.strip())
    job_threads()  # a bad SALIENCE_THREADS stops the service at start, not each job
    return Settings(
        data_dir=root,
        database_url=database_url,
        redis_url=_env("REDIS_URL"),
        queue_name=_env("QUEUE_NAME", "salience") or "salience",
        api_keys=keys,
        max_upload_bytes=int(_float("MAX_UPLOAD_MB", 512) * 1024 * 1024),
        job_time_limit_s=_float("JOB_TIME_LIMIT_S", 3600),
        lease_timeout_s=_float("LEASE_TIMEOUT_S", 30),
        heartbeat_s=_float("HEARTBEAT_S", 2),
        reap_interval_s=_float("REAP_INTERVAL_S", 5),
        max_attempts=int(_float("MAX_ATTEMPTS", 2)),
        workers=int(_float("WORKERS", 2)),
        attention_model=attention_model_path(),
        retention_days=_retention_days(),
        saliency_model=saliency_model_path(),
    )


def _retention_days() -> float:
    """``SALIENCE_RETENTION_DAYS``: finished jobs older than this are deleted with their
    artifacts and uploads (default 30; 0 keeps them forever)."""
    days = _float("RETENTION_DAYS", 30)
    if not days >= 0:  # (also NaN)
        raise ValueError(f"SALIENCE_RETENTION_DAYS must be 0 (keep forever) or more, "
                         f"got {_env('RETENTION_DAYS')!r}")
    return days


def attention_model_path() -> Path | None:
    """``SALIENCE_ATTENTION_MODEL``: an SVM written by ``salience train-attention`` that
    method ``visual_attention`` uses for new meshes (weighting 'auto' without interest
    points, or 'svm'); None when unset. Read at each job, so workers pick up a change."""
    raw = _env("ATTENTION_MODEL")
    return Path(raw).expanduser() if raw else None


def saliency_model_path() -> Path | None:
    """``SALIENCE_SALIENCY_MODEL``: a model written by ``salience train-saliency`` that
    method ``learned`` uses instead of the shipped one; None when unset. Read at each
    job, so workers pick up a change."""
    raw = _env("SALIENCY_MODEL")
    return Path(raw).expanduser() if raw else None


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def job_threads() -> int:
    """Threads one job may use (``SALIENCE_THREADS``): the engine simplifiers'
    partitions, spectral saliency's concurrent decompositions, the row ranges of the
    numba kernels (:func:`workers.parallel.over_ranges`) and the renderer's
    ray-casting threads. Default: every available core; ``salience serve`` / ``worker`` set it
    to cores ÷ worker processes."""
    raw = _env("THREADS")
    if raw is None:
        return available_cores()
    try:
        value = int(raw)
    except ValueError as exc:
        raise ValueError(f"SALIENCE_THREADS must be an integer, got {raw!r}") from exc
    if value < 1:
        raise ValueError(f"SALIENCE_THREADS must be at least 1, got {value}")
    return value
