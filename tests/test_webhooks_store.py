"""The delivery outbox, idempotency keys and the active-job cap in the job store itself,
on SQLite and on PostgreSQL (skipped with a reason when PostgreSQL is absent, as the
scale-out suite is)."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from workers.spec import resolve_spec
from workers.store import submission
from workers.store.deliveries import DELIVERED, FAILED, PENDING, SUPERSEDED, Deliveries
from workers.store.jobstore import JobStore
from workers.webhooks import signing
from workers.webhooks.policy import CallbackPolicy, CallbackRefused, resolve_allowed
from workers.webhooks.schedule import RetrySchedule, retryable


@pytest.fixture()
def store(job_store) -> JobStore:
    return job_store


def _record(owner="owner-a", callback=None, **extra) -> dict:
    raw = {"methods": ["lee2005"]}
    if callback is not None:
        raw["callback"] = callback
    return {"id": uuid.uuid4().hex, "owner": owner,
            "spec": resolve_spec(raw).model_dump(mode="json"), **extra}


HOOK = {"url": "https://hooks.example.com/salience"}


def test_a_terminal_change_records_one_delivery_in_its_transaction(store):
    d = Deliveries(store)
    with_cb = store.create(_record(callback=HOOK))
    without = store.create(_record())
    for job in (with_cb, without):
        attempt = store.claim(job["id"], "w")
        store.heartbeat(job["id"], attempt, 0.5, "lee2005")  # progress: not subscribed
        assert store.succeed(job["id"], attempt, timings={}, stats={}, artifacts=[])
    rows = d.for_job(with_cb["id"])
    assert [(r["event"], r["state"], r["attempts"]) for r in rows] == [("succeeded", PENDING, 0)]
    assert rows[0]["record"]["status"] == "succeeded"  # the row as the change left it
    assert rows[0]["url"] == HOOK["url"] and rows[0]["owner"] == "owner-a"
    assert d.for_job(without["id"]) == []
    # A cancelled job, and a failed one.
    c = store.create(_record(callback={**HOOK, "events": ["cancelled", "failed"]}))
    assert store.cancel(c["id"])
    f = store.create(_record(callback={**HOOK, "events": ["failed"]}))
    assert store.fail(f["id"], None, "x", "broken")
    assert [r["event"] for r in d.for_job(c["id"])] == ["cancelled"]
    assert [r["event"] for r in d.for_job(f["id"])] == ["failed"]


def test_a_new_stage_supersedes_an_undelivered_progress_event(store):
    d = Deliveries(store)
    job = store.create(_record(callback={**HOOK, "events": ["progress", "succeeded"]}))
    attempt = store.claim(job["id"], "w")
    store.heartbeat(job["id"], attempt, 0.1, "load")
    store.heartbeat(job["id"], attempt, 0.2, "load")  # same stage: no new event
    store.heartbeat(job["id"], attempt, 0.5, "lee2005")
    store.succeed(job["id"], attempt, timings={}, stats={}, artifacts=[])
    rows = d.for_job(job["id"])
    assert [(r["event"], r["state"]) for r in rows] == [
        ("progress", SUPERSEDED), ("progress", SUPERSEDED), ("succeeded", PENDING)]


def test_claims_are_exclusive_and_attempts_are_fenced(store):
    d = Deliveries(store)
    job = store.create(_record(callback=HOOK))
    store.cancel(job["id"])
    (delivery_id,) = d.due()
    first = d.claim(delivery_id, lease_s=30)
    assert first is not None and first["attempts"] == 1
    assert d.claim(delivery_id, lease_s=30) is None  # held
    assert d.due() == []
    now = time.time()
    assert d.record(first, status=503, error=None, started=now, duration_s=0.01,
                    next_at=now - 1, delivered=False)
    again = d.claim(delivery_id, lease_s=30)
    assert again["attempts"] == 2
    # A late writer of attempt 1 cannot overwrite attempt 2.
    assert not d.record(first, status=200, error=None, started=now, duration_s=0.01,
                        next_at=None, delivered=True)
    assert d.record(again, status=400, error="bad", started=now, duration_s=0.01,
                    next_at=None, delivered=False)
    row = d.get(delivery_id)
    assert row["state"] == FAILED and row["next_at"] is None
    assert [h["status_code"] for h in row["history"]] == [503, 400]
    job2 = store.create(_record(callback=HOOK))
    store.cancel(job2["id"])
    got = d.claim(d.due()[0], 30)
    d.record(got, status=204, error=None, started=now, duration_s=0.01, next_at=None,
             delivered=True)
    assert d.get(got["id"])["state"] == DELIVERED


def test_retention_deletes_a_jobs_deliveries_and_keys(store):
    job = store.create(_record(callback=HOOK))
    store.cancel(job["id"])
    other, created = store.submit(_record(), idempotency=("k", "f"))
    store.cancel(other["id"])
    store.delete_finished([job["id"], other["id"]])
    assert Deliveries(store).for_job(job["id"]) == []
    again, created = store.submit(_record(), idempotency=("k", "g"))  # the key is free
    assert created


def _at_once(n: int, fn) -> None:
    """Call ``fn`` on ``n`` threads released together by one barrier; wait for all."""
    barrier = threading.Barrier(n)

    def run():
        barrier.wait()
        fn()

    threads = [threading.Thread(target=run) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def test_idempotency_key_races_make_one_job(store):
    results, errors = [], []

    def go():
        try:
            results.append(store.submit(_record(), idempotency=("same", "fp")))
        except Exception as exc:  # pragma: no cover - shown by the assertion
            errors.append(exc)

    _at_once(20, go)
    assert not errors, errors
    assert sum(created for _, created in results) == 1
    assert len({job["id"] for job, _ in results}) == 1
    assert store.list("owner-a", 100, 0)[1] == 1
    with pytest.raises(submission.IdempotencyConflict):
        store.submit(_record(), idempotency=("same", "another body"))
    # Another key's owner has its own key space.
    _, created = store.submit(_record(owner="owner-b"), idempotency=("same", "fp"))
    assert created


def test_an_expired_key_is_taken_over(store):
    first, _ = store.submit(_record(), idempotency=("k", "f"), idempotency_window_s=0.2)
    time.sleep(0.3)
    second, created = store.submit(_record(), idempotency=("k", "other"),
                                   idempotency_window_s=0.2)
    assert created and second["id"] != first["id"]


def test_the_active_cap_holds_under_concurrent_submissions(store):
    ok, refused = [], []

    def go():
        try:
            ok.append(store.submit(_record(), max_active=3)[0]["id"])
        except submission.ActiveLimitReached as exc:
            refused.append(exc)

    _at_once(12, go)
    assert len(ok) == 3 and len(refused) == 9
    assert all(e.limit == 3 and e.active == 3 for e in refused)
    store.submit(_record(owner="owner-b"), max_active=3)  # another owner is unaffected
    store.cancel(ok[0])
    store.submit(_record(), max_active=3)  # a finished job frees a place


# signing, policy, schedule -------------------------------------------------------------

def test_signatures_verify_and_reject_tampering_and_replays():
    secret = signing.derive_secret("master", "owner-a")
    assert secret != signing.derive_secret("master", "owner-b")
    assert secret != signing.derive_secret("other", "owner-a")
    body = b'{"event":"succeeded"}'
    header = signing.sign(secret, body)
    assert signing.verify(secret, header, body)
    assert not signing.verify(secret, header, body + b" ")
    assert not signing.verify(signing.derive_secret("master", "owner-b"), header, body)
    old = signing.sign(secret, body, timestamp=int(time.time()) - 3600)
    assert not signing.verify(secret, old, body)
    assert not signing.verify(secret, "v1=abc", body)


def test_the_default_policy_refuses_internal_addresses():
    public = CallbackPolicy.parse(None)
    for url in ("http://127.0.0.1:8000/h", "http://localhost/h", "http://10.1.2.3/h",
                "http://169.254.169.254/latest/meta-data", "http://[::1]/h",
                "http://[::ffff:127.0.0.1]/h", "http://192.168.0.10/h", "http://0.0.0.0/h",
                "http://100.64.0.1/h", "http://[fd00::1]/h", "http://224.0.0.1/h"):
        with pytest.raises(CallbackRefused):
            resolve_allowed(url, public)
    assert resolve_allowed("https://8.8.8.8/h", public)
    opened = CallbackPolicy.parse("127.0.0.1")
    assert resolve_allowed("http://127.0.0.1:9/h", opened)
    with pytest.raises(CallbackRefused):  # the list replaces the default
        resolve_allowed("https://8.8.8.8/h", opened)
    with pytest.raises(CallbackRefused):
        resolve_allowed("http://127.0.0.2/h", opened)
    named = CallbackPolicy.parse("public,*.internal.example")
    assert named.host_allowed("hooks.internal.example")
    assert not named.host_allowed("internal.example.evil")
    with pytest.raises(CallbackRefused):
        resolve_allowed("http://user:pw@8.8.8.8/h", public)
    with pytest.raises(ValueError):
        CallbackPolicy.parse("public,not a host")


def test_the_retry_schedule_backs_off_with_jitter_and_stops():
    s = RetrySchedule(base_s=1, cap_s=8, max_age_s=100)
    for n, ceiling in ((1, 1), (2, 2), (3, 4), (4, 8), (9, 8)):
        delays = [s.delay(n) for _ in range(200)]
        assert ceiling / 2 <= min(delays) and max(delays) <= ceiling
        assert max(delays) - min(delays) > ceiling / 10  # jittered
    assert s.next_at(created_at=0, now=50, attempts=1) is not None
    assert s.next_at(created_at=0, now=99.9, attempts=4) is None  # past the window
    assert s.next_at(created_at=0, now=0, attempts=1, retry_after_s=6) >= 6
    assert [retryable(c) for c in (None, 500, 503, 408, 429, 400, 404, 410, 301)] == [
        True, True, True, True, True, False, False, False, False]


# the delivery loop in this process, against a receiver on loopback ---------------------

def _receiver():
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    got = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self):
            got.append((dict(self.headers), self.rfile.read(int(self.headers["content-length"]))))
            self.send_response(204)
            self.end_headers()

        def log_message(self, *args):
            pass

    http = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=http.serve_forever, daemon=True).start()
    return http, got


def _loop(store, allow: str):
    from workers.webhooks.engine import DeliveryLoop, WebhookSettings

    settings = WebhookSettings(policy=CallbackPolicy.parse(allow),
                               schedule=RetrySchedule(base_s=60), master_secret="m")
    return DeliveryLoop(store, settings, render=lambda rec: {"id": rec["id"],
                                                             "status": rec["status"]})


def test_an_address_refused_at_delivery_time_gets_no_request(store):
    """The host was allowed when the job was submitted and is not any more (DNS
    rebinding, or a narrowed SALIENCE_CALLBACK_ALLOW): the loop checks again and does
    not connect."""
    http, got = _receiver()
    try:
        url = f"http://127.0.0.1:{http.server_address[1]}/hook"
        job = store.create(_record(callback={"url": url}))
        store.cancel(job["id"])
        assert _loop(store, "public").pass_once(wait=True) == 1
        assert got == []
        (d,) = Deliveries(store).for_job(job["id"])
        assert d["state"] == PENDING and d["attempts"] == 1  # retried later, like DNS errors
        assert d["history"][0]["error"].startswith("refused:")
        assert d["history"][0]["status_code"] is None
    finally:
        http.shutdown()


def test_the_loop_signs_with_the_owners_secret_and_sends_to_the_checked_address(store):
    http, got = _receiver()
    try:
        url = f"http://localhost:{http.server_address[1]}/hook"  # a name, pinned to 127.0.0.1
        job = store.create(_record(owner="owner-x", callback={"url": url}))
        store.cancel(job["id"])
        loop = _loop(store, "127.0.0.1,::1")  # localhost may resolve to both
        assert loop.pass_once(wait=True) == 1
        (headers, body), = got
        assert headers["Host"] == f"localhost:{http.server_address[1]}"
        secret = signing.derive_secret("m", "owner-x")
        assert signing.verify(secret, headers["Salience-Signature"], body)
        assert Deliveries(store).for_job(job["id"])[0]["state"] == DELIVERED
        assert loop.pass_once(wait=True) == 0  # nothing left
    finally:
        http.shutdown()


def test_the_generated_master_secret_is_one_per_store(store):
    from workers.webhooks.engine import Secrets

    a = Secrets(store).for_owner("o")
    other = JobStore(store.url)
    assert Secrets(other).for_owner("o") == a
    other.dispose()
    assert Secrets(store, "configured").for_owner("o") != a


def test_the_rate_limiter_allows_the_burst_then_the_rate():
    from service.limits import MemoryRate

    rate = MemoryRate(per_min=60, burst=3)
    assert [rate.take("k") for _ in range(3)] == [0.0, 0.0, 0.0]
    wait = rate.take("k")
    assert 0.9 < wait <= 1.0
    assert rate.take("other") == 0.0  # per key


def test_the_rate_limiter_in_redis_is_shared():
    from tests.conftest import REDIS_URL, require_scaleout

    require_scaleout()
    from service.limits import RedisRate

    prefix = f"salience-test-rate:{uuid.uuid4().hex[:8]}"
    a = RedisRate(60, 3, REDIS_URL, prefix)
    b = RedisRate(60, 3, REDIS_URL, prefix)  # another API process
    try:
        assert [a.take("k"), b.take("k"), a.take("k")] == [0.0, 0.0, 0.0]
        assert 0.9 < b.take("k") <= 1.0
        assert a.take("other") == 0.0
    finally:
        keys = list(a.redis.scan_iter(f"{prefix}:*"))
        if keys:
            a.redis.delete(*keys)


def test_callback_and_limit_settings_come_from_the_environment(monkeypatch, tmp_path):
    from service.limits import LimitSettings
    from workers.config import load_settings
    from workers.webhooks.engine import WebhookSettings

    for name, value in (("CALLBACK_ALLOW", "127.0.0.1,*.example.com"),
                        ("CALLBACK_RETRY_BASE_S", "0.5"), ("CALLBACK_RETRY_FOR_S", "60"),
                        ("MAX_ACTIVE_JOBS", "3"), ("RATE_LIMIT_PER_MIN", "120")):
        monkeypatch.setenv(f"SALIENCE_{name}", value)
    s = load_settings(tmp_path)
    hooks, caps = WebhookSettings.from_settings(s), LimitSettings.from_settings(s)
    assert hooks.schedule == RetrySchedule(base_s=0.5, cap_s=3600, max_age_s=60)
    assert not hooks.policy.public and hooks.policy.host_allowed("a.example.com")
    assert (caps.max_active_jobs, caps.rate_per_min, caps.burst) == (3, 120, 20)
    monkeypatch.setenv("SALIENCE_CALLBACK_ALLOW", "public,not a host")
    with pytest.raises(ValueError, match="SALIENCE_CALLBACK_ALLOW"):
        load_settings(tmp_path)
    monkeypatch.setenv("SALIENCE_CALLBACK_ALLOW", "public")
    monkeypatch.setenv("SALIENCE_CALLBACK_RETRY_BASE_S", "0")
    with pytest.raises(ValueError, match="SALIENCE_CALLBACK_RETRY_BASE_S"):
        load_settings(tmp_path)
