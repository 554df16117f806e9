"""Fixtures that run the real thing: uvicorn on a loopback port and real worker processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]
REQUIRE_SCALEOUT = os.environ.get("SALIENCE_REQUIRE_SCALEOUT") == "1"
REDIS_URL = os.environ.get("SALIENCE_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")
POSTGRES_URL = os.environ.get("SALIENCE_TEST_POSTGRES_URL",
                              "postgresql://postgres@127.0.0.1:5432/postgres")

# Short leases so that the durability tests see a lost worker within seconds.
FAST_LEASES = {
    "SALIENCE_LEASE_TIMEOUT_S": "3",
    "SALIENCE_HEARTBEAT_S": "0.5",
    "SALIENCE_REAP_INTERVAL_S": "0.5",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _clean_env(extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SALIENCE_")}
    env.update(extra)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class Proc:
    """A ``salience`` subprocess whose output goes to a log file (shown on failure)."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path):
        self.log = log
        self._fh = open(log, "ab")
        cmd = [sys.executable, "-m", "service.cli", "--log-level", "warning", *args]
        self.p = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=self._fh,
                                  stderr=subprocess.STDOUT, start_new_session=True)

    def stop(self, sig=signal.SIGTERM, timeout: float = 20) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        self._fh.close()

    def tail(self, n: int = 60) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


class Server:
    """An API (and maybe workers) under test, with helpers that speak its HTTP API."""

    def __init__(self, base: str, data_dir: Path, procs: list[Proc], env: dict[str, str]):
        self.base, self.data_dir, self.procs, self.env = base, data_dir, procs, env
        self.http = httpx.Client(base_url=base, timeout=60)

    def wait_ready(self, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for p in self.procs:
                if p.p.poll() is not None:
                    raise RuntimeError(f"process exited early:\n{p.tail()}")
            try:
                if self.http.get("/readyz").status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise RuntimeError("service did not become ready:\n" +
                           "\n".join(p.tail() for p in self.procs))

    def submit(self, data: bytes, filename: str = "mesh.obj", spec: dict | None = None,
               headers: dict | None = None) -> httpx.Response:
        import json

        form = {"spec": json.dumps(spec)} if spec is not None else {}
        return self.http.post("/v1/jobs", files={"file": (filename, data)}, data=form,
                              headers=headers or {})

    def wait(self, job_id: str, timeout: float = 120, headers: dict | None = None,
             until=("succeeded", "failed", "cancelled")) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            job = self.http.get(f"/v1/jobs/{job_id}", headers=headers or {}).json()
            if job["status"] in until:
                return job
            if time.monotonic() > deadline:
                logs = "\n".join(p.tail() for p in self.procs)
                raise AssertionError(f"job {job_id} still {job['status']}: {job}\n{logs}")
            time.sleep(0.1)

    def close(self) -> None:
        self.http.close()
        for p in reversed(self.procs):
            p.stop()


def start_embedded(tmp: Path, workers: int = 2, extra_env: dict | None = None) -> Server:
    """`salience serve` on ``tmp`` with short leases (FAST_LEASES) and ``extra_env``."""
    return start_serve(tmp, {**FAST_LEASES, **(extra_env or {})}, workers)


def start_serve(tmp: Path, env: dict, workers: int = 2) -> Server:
    """`salience serve` on a free port with data in ``tmp`` and exactly ``env`` on top of a
    clean environment; waits until it is ready."""
    port = free_port()
    env = _clean_env({"SALIENCE_DATA_DIR": str(tmp), **env})
    proc = Proc(["serve", "--port", str(port), "--workers", str(workers)], env,
                tmp.parent / f"{tmp.name}-serve.log")
    server = Server(f"http://127.0.0.1:{port}", tmp, [proc], env)
    try:
        server.wait_ready()
    except Exception:
        server.close()
        raise
    return server


@pytest.fixture(scope="session")
def embedded(tmp_path_factory) -> Iterator[Server]:
    """The embedded default: `salience serve` with SQLite queue and job store, 2 workers."""
    server = start_embedded(tmp_path_factory.mktemp("embedded"),
                            extra_env={"SALIENCE_MAX_UPLOAD_MB": "8"})
    yield server
    server.close()


# scale-out ---------------------------------------------------------------------------

def _reachable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1):
            return True
    except OSError:
        return False


def require_scaleout() -> None:
    missing = [name for name, port in (("Redis", 6379), ("PostgreSQL", 5432))
               if not _reachable("127.0.0.1", port)]
    if missing:
        reason = (f"{' and '.join(missing)} not reachable on 127.0.0.1; the scale-out tests "
                  "need Redis on 6379 and PostgreSQL on 5432")
        if REQUIRE_SCALEOUT:
            pytest.fail(reason + " (required: SALIENCE_REQUIRE_SCALEOUT=1)")
        pytest.skip(reason)


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.scaleout)])
def job_store(request, tmp_path):
    """A fresh job store with its schema, once on SQLite and once on PostgreSQL."""
    from workers.store.jobstore import JobStore

    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'jobs.sqlite3'}"
    else:
        url = request.getfixturevalue("postgres_database")
    store = JobStore(url)
    store.create_schema()
    yield store
    store.dispose()


@pytest.fixture()
def postgres_database() -> Iterator[str]:
    """A fresh PostgreSQL database, dropped afterwards."""
    require_scaleout()
    import psycopg

    name = f"salience_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(POSTGRES_URL, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    base = POSTGRES_URL.rsplit("/", 1)[0]
    yield f"{base}/{name}"
    with psycopg.connect(POSTGRES_URL, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture()
def scaleout(tmp_path, postgres_database) -> Iterator[Server]:
    """API and a two-process worker pool as separate processes on Redis + PostgreSQL."""
    import redis

    queue = f"salience-test-{uuid.uuid4().hex[:8]}"
    env = _clean_env({
        "SALIENCE_DATA_DIR": str(tmp_path / "shared-blobs"),
        "SALIENCE_DATABASE_URL": postgres_database,
        "SALIENCE_REDIS_URL": REDIS_URL,
        "SALIENCE_QUEUE_NAME": queue,
        **FAST_LEASES,
    })
    port = free_port()
    api = Proc(["serve", "--port", str(port), "--workers", "0"], env, tmp_path / "api.log")
    worker = Proc(["worker", "--workers", "2"], env, tmp_path / "worker.log")
    server = Server(f"http://127.0.0.1:{port}", tmp_path / "shared-blobs", [api, worker], env)
    try:
        server.wait_ready()
        yield server
    finally:
        server.close()
        r = redis.Redis.from_url(REDIS_URL)
        keys = list(r.scan_iter(f"*{queue}*"))
        if keys:
            r.delete(*keys)
