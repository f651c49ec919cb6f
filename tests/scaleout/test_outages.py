"""Scale-out under trouble: the store stopped or frozen, a full queue, Celery's hard time limit,
and metrics.

Same real topology as test_scaleout.py (Redis, SeaweedFS, two Celery workers, two API replicas).
The Redis outage is tested there (test_redis_outage_503_then_every_accepted_job_finishes).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import threading
import time

import httpx
import pytest

from .conftest import expected_zip_sha, free_port, metric, sphere, submit, wait_done, wait_idle

pytestmark = [pytest.mark.scaleout, pytest.mark.timeout(300)]


def _wait_ready(client: httpx.Client, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            if client.get("/readyz").status_code == 200:
                return
        except httpx.HTTPError:
            pass
        assert time.monotonic() < deadline, "the replica did not become ready again"
        time.sleep(0.5)


def test_a_hanging_store_does_not_block_the_replica(topology, apis: list[httpx.Client]) -> None:
    """The S3 upload of a submission runs in a thread: other requests are answered meanwhile."""
    a, b = apis
    known = submit(a, sphere(2), {"pieces": 4, "seed": 300})
    assert known.status_code in (200, 202), known.text
    known_id = known.json()["id"]
    wait_done(a, known_id)
    result: dict[str, httpx.Response] = {}
    topology.kill("s3", signal.SIGSTOP)  # frozen: connections are accepted, nothing answers
    try:
        slow = threading.Thread(target=lambda: result.update(r=submit(a, sphere(3), {"pieces": 6, "seed": 301})))
        slow.start()
        time.sleep(1.0)
        assert slow.is_alive(), "the submission did not wait for the frozen store"
        for _ in range(5):
            started = time.monotonic()
            assert a.get("/healthz", timeout=5).status_code == 200
            assert a.get(f"/v1/fractures/{known_id}", timeout=5).json()["status"] == "succeeded"
            # a stall behind the frozen store would last its 30 s read timeout; 3 s leaves room for load
            assert time.monotonic() - started < 3.0, "the replica stalled while the store hung"
            time.sleep(0.2)
        assert slow.is_alive()
    finally:
        topology.kill("s3", signal.SIGCONT)
    slow.join(60)
    assert result["r"].status_code == 202, result["r"].text
    assert wait_done(b, result["r"].json()["id"])["status"] == "succeeded"


def test_store_outage_503_then_every_accepted_job_finishes(topology, apis: list[httpx.Client]) -> None:
    a, b = apis
    options = [{"pieces": 60, "seed": 200 + i} for i in range(6)]
    accepted = []
    for i, opts in enumerate(options):
        r = submit(apis[i % 2], sphere(4), opts)
        assert r.status_code == 202, r.text
        accepted.append(r.json()["id"])
    unfinished = [j for j in accepted if b.get(f"/v1/fractures/{j}").json()["status"] != "succeeded"]
    topology.stop_store()
    assert unfinished, "every job had finished before the store stopped; the test proves nothing"
    try:
        down = submit(a, sphere(2), {"pieces": 4, "seed": 998})
        assert down.status_code == 503, down.text
        assert int(down.headers["retry-after"]) > 0
        assert down.json()["code"] == "service-unavailable"
        time.sleep(2.5)  # readiness caches the store check for 2 s
        for client in apis:
            ready = client.get("/readyz")
            assert ready.status_code == 503 and ready.headers.get("retry-after"), ready.text
            assert ready.json()["checks"]["store"] is False and ready.json()["checks"]["redis"] is True
        # job state lives in Redis: still readable while the store is away
        assert b.get(f"/v1/fractures/{accepted[0]}").status_code == 200
        time.sleep(2)
    finally:
        topology.start_store()
    for client in apis:
        _wait_ready(client)
    for job_id in accepted:
        job = wait_done(a, job_id, timeout=180)
        assert job["status"] == "succeeded", job
    deadline = time.monotonic() + 30
    while (z := b.get(f"/v1/fractures/{accepted[-1]}/result")).status_code != 200:
        assert z.status_code == 503 and time.monotonic() < deadline, z.text  # volumes still re-registering
        time.sleep(0.5)
    assert hashlib.sha256(z.content).hexdigest() == expected_zip_sha(sphere(4), options[-1])
    after = submit(b, sphere(2), {"pieces": 4, "seed": 998})
    assert after.status_code == 202, after.text
    assert wait_done(a, after.json()["id"])["status"] == "succeeded"


def test_a_full_queue_answers_429_with_retry_after(topology, apis: list[httpx.Client]) -> None:
    """The broker's queue (its Redis list) at FRACTURE_QUEUE_MAX: 429 ``queue-full`` with
    ``Retry-After``, as in the embedded backend, not 503 (that is ``service-unavailable``). The
    workers are stopped so that nothing leaves the queue; a third replica has a queue of 1."""
    a, b = apis
    wait_idle(a)  # a job left by an earlier test would take the queue's one place
    regular = [n for n in ("worker1", "worker2") if n in topology.procs]
    for name in regular:
        topology.stop(name, signal.SIGTERM, timeout=60)
    port = free_port()
    topology.start_api("api-queue1", port, extra_env={"FRACTURE_QUEUE_MAX": "1"})
    small = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)
    try:
        queued = submit(small, sphere(2), {"pieces": 4, "seed": 500})
        assert queued.status_code == 202, queued.text
        full = submit(small, sphere(2), {"pieces": 4, "seed": 501})
        assert full.status_code == 429, full.text
        assert full.headers["content-type"].startswith("application/problem+json")
        body = full.json()
        assert body["code"] == "queue-full" and body["type"] == "/problems/queue-full" and body["status"] == 429
        assert int(full.headers["retry-after"]) > 0 and "queue" in body["detail"]
        # the same job again joins the queued one instead of being refused
        assert submit(small, sphere(2), {"pieces": 4, "seed": 500}).status_code == 202
        # a replica with the default limit takes it: the queue is shared, the limit is per replica
        other = submit(b, sphere(2), {"pieces": 4, "seed": 501})
        assert other.status_code == 202, other.text
    finally:
        small.close()
        topology.stop("api-queue1")
        for name in regular:
            topology.start_worker(name)
    for job_id in (queued.json()["id"], other.json()["id"]):
        assert wait_done(a, job_id, timeout=120)["status"] == "succeeded"


def _running_pid(topology, worker: str, job_id: str, timeout: float = 60) -> int:
    """The pool process that logged ``job running`` for ``job_id``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in topology.log(worker).splitlines():
            if f'"job running","job_id":"{job_id}"' in line:
                return int(json.loads(line)["pid"])
        time.sleep(0.05)
    raise AssertionError(f"{job_id} never started on {worker}")


def test_time_limits_fail_the_job_as_timeout(topology, apis: list[httpx.Client]) -> None:
    """Soft limit: raised in the engine. Hard limit (the pool process cannot take the soft one,
    as when stuck in native code; here it is SIGSTOPped): Celery kills it. Both end the job as
    ``job-timeout``, like the embedded default; neither is retried as a crashed worker."""
    a, b = apis
    regular = [n for n in ("worker1", "worker2") if n in topology.procs]
    for name in regular:
        topology.stop(name, signal.SIGTERM, timeout=60)
    # soft limit 3 s, hard 5 s; a long lease, so that the reaper does not requeue the stopped job
    limits = {"FRACTURE_JOB_TIMEOUT_S": "3", "FRACTURE_TIME_LIMIT_GRACE_S": "2", "FRACTURE_LEASE_S": "60"}
    topology.start_worker("worker-limits", extra_env=limits)
    try:
        before = metric(a, "fracture_jobs_finished_total", 'code="job-timeout"')
        # a few seconds of work (320k triangles into 500 pieces), held stopped past the soft limit
        # rather than raced against the engine's speed (it finished inside 3 s once the engine got
        # faster): the limit's signal waits for the process and is taken as soon as it runs again,
        # over a second before the hard limit
        heavy = sphere(7)
        soft_id = submit(a, heavy, {"pieces": 500, "seed": 15}).json()["id"]
        pid = _running_pid(topology, "worker-limits", soft_id)
        held = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        time.sleep(max(0.0, held + 3.5 - time.monotonic()))
        os.kill(pid, signal.SIGCONT)
        soft = wait_done(b, soft_id, timeout=120)
        assert soft["status"] == "failed" and soft["error"]["code"] == "job-timeout", soft
        assert "Hard time limit" not in topology.log("worker-limits")

        hard_id = submit(a, heavy, {"pieces": 500, "seed": 16}).json()["id"]
        os.kill(_running_pid(topology, "worker-limits", hard_id), signal.SIGSTOP)
        hard = wait_done(b, hard_id, timeout=120)
        assert hard["status"] == "failed", hard
        assert hard["error"]["code"] == "job-timeout", hard["error"]
        assert hard["error"]["status"] == 500 and "time limit" in hard["error"]["detail"]
        time.sleep(5)  # a reaper pass or a redelivery would show now: it must not come back
        again = b.get(f"/v1/fractures/{hard_id}").json()
        assert again["status"] == "failed" and again["error"]["code"] == "job-timeout", again
        log = topology.log("worker-limits")
        assert "Hard time limit" in log and f'"job failed: hard time limit","job_id":"{hard_id}"' in log
        assert f'"job running","job_id":"{hard_id}","attempt":2' not in log
        for client in apis:
            assert metric(client, "fracture_jobs_finished_total", 'code="job-timeout"') == before + 2
    finally:
        topology.stop("worker-limits", signal.SIGKILL)
        for name in regular:
            topology.start_worker(name)


def test_job_metrics_come_from_the_shared_state(apis: list[httpx.Client]) -> None:
    """Workers count in Redis; every API replica exports the same job numbers."""
    a, b = apis

    def snapshot(client: httpx.Client) -> dict[str, float]:
        return {
            "started": metric(client, "fracture_jobs_started_total"),
            "succeeded": metric(client, "fracture_jobs_finished_total", 'status="succeeded"'),
            "records": metric(client, "fracture_jobs{", 'status="succeeded"'),
            "cut": metric(client, "fracture_stage_duration_seconds_count", 'stage="cut"'),
            "jobs_timed": metric(client, "fracture_job_duration_seconds_count"),
        }

    before = snapshot(a)
    job_id = submit(b, sphere(3), {"pieces": 8, "seed": 400}).json()["id"]
    assert wait_done(a, job_id)["status"] == "succeeded"
    after_a, after_b = snapshot(a), snapshot(b)
    assert after_a == after_b, (after_a, after_b)
    for name in ("started", "succeeded", "records", "cut", "jobs_timed"):
        assert after_a[name] >= before[name] + 1, (name, before, after_a)
    assert metric(a, "fracture_workers_alive") >= 1
