"""Issue 6 end to end: two API replicas, two Celery workers, Redis and an S3 store."""

from __future__ import annotations

import hashlib
import io
import json
import signal
import threading
import time
import zipfile

import httpx
import pytest

from .conftest import expected_zip_sha, metric, sphere, submit, wait_done

pytestmark = [pytest.mark.scaleout, pytest.mark.timeout(300)]


def test_submit_on_one_replica_follow_and_download_on_the_other(apis: list[httpx.Client]) -> None:
    a, b = apis
    mesh, options = sphere(4), {"pieces": 24, "seed": 11}
    r = submit(a, mesh, options)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]

    events: list[tuple[str, dict]] = []
    with b.stream("GET", f"/v1/fractures/{job_id}/events", timeout=60) as stream:
        kind = None
        for line in stream.iter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: ") and kind:
                events.append((kind, json.loads(line[6:])))
                if kind == "done":
                    break
    assert events[-1][0] == "done" and events[-1][1]["status"] == "succeeded"
    seen = [e for k, e in events if k == "progress"]
    assert seen, "no progress events on the other replica"
    assert [e["progress"] for e in seen] == sorted(e["progress"] for e in seen)

    job = b.get(f"/v1/fractures/{job_id}").json()
    assert job["status"] == "succeeded" and job["result"]["pieces"] == 24
    z = b.get(f"/v1/fractures/{job_id}/result")
    assert z.status_code == 200
    assert z.headers["etag"] == f'"{hashlib.sha256(z.content).hexdigest()}"' == job["result"]["etag"]
    with zipfile.ZipFile(io.BytesIO(z.content)) as archive:
        assert "manifest.json" in archive.namelist()
    assert hashlib.sha256(z.content).hexdigest() == expected_zip_sha(mesh, options)
    assert a.get(f"/v1/fractures/{job_id}/manifest").status_code == 200
    assert b.get("/readyz").json()["checks"] == {"accepting": True, "redis": True, "store": True}


def test_identical_submissions_on_both_replicas_compute_once(apis: list[httpx.Client]) -> None:
    mesh, options = sphere(4), {"pieces": 40, "seed": 12}
    before = sum(metric(c, "fracture_submissions_total", 'outcome="computed"') for c in apis)
    responses: list[httpx.Response] = []
    barrier = threading.Barrier(4)

    def go(client: httpx.Client) -> None:
        barrier.wait()
        responses.append(submit(client, mesh, options))

    threads = [threading.Thread(target=go, args=(c,)) for c in apis * 2]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(r.status_code in (200, 202) for r in responses), [r.text for r in responses]
    ids = {r.json()["id"] for r in responses}
    assert len(ids) == 1
    job = wait_done(apis[0], ids.pop())
    assert job["status"] == "succeeded"
    computed = sum(metric(c, "fracture_submissions_total", 'outcome="computed"') for c in apis) - before
    assert computed == 1
    # a later identical submission is answered from the shared store, on either replica
    again = submit(apis[1], mesh, options)
    assert again.status_code == 200 and again.json()["status"] == "succeeded"


def test_sigkill_worker_mid_job_completes_on_the_other(topology, apis: list[httpx.Client]) -> None:
    a, b = apis
    mesh, options = sphere(5), {"pieces": 150, "seed": 13}
    job_id = submit(a, mesh, options).json()["id"]
    deadline = time.monotonic() + 60
    victim = None
    while victim is None and time.monotonic() < deadline:
        job = b.get(f"/v1/fractures/{job_id}").json()
        if job["status"] == "running" and job["progress"] > 0:
            victim = next(
                (w for w in ("worker1", "worker2") if f'"job running","job_id":"{job_id}"' in topology.log(w)), None
            )
        time.sleep(0.1)
    assert victim is not None, "the job never started"
    topology.kill(victim, signal.SIGKILL)
    try:
        job = wait_done(b, job_id, timeout=120)
        assert job["status"] == "succeeded", job
        survivor = "worker2" if victim == "worker1" else "worker1"
        assert f'"job running","job_id":"{job_id}","attempt":2' in topology.log(survivor)
        assert f'"job succeeded","job_id":"{job_id}"' in topology.log(survivor)
        assert f'"job succeeded","job_id":"{job_id}"' not in topology.log(victim)
        z = a.get(f"/v1/fractures/{job_id}/result")
        assert hashlib.sha256(z.content).hexdigest() == expected_zip_sha(mesh, options)
    finally:
        topology.stop(victim, signal.SIGKILL)
        topology.start_worker(victim)


def test_redis_outage_503_then_every_accepted_job_finishes(topology, apis: list[httpx.Client]) -> None:
    a, b = apis
    accepted = []
    for seed in range(6):
        r = submit(apis[seed % 2], sphere(4), {"pieces": 60, "seed": 100 + seed})
        assert r.status_code == 202, r.text
        accepted.append(r.json()["id"])
    unfinished = [j for j in accepted if b.get(f"/v1/fractures/{j}").json()["status"] == "queued"]
    topology.stop_redis()
    assert unfinished, "every job had started before Redis stopped; the test proves nothing"
    try:
        down = submit(a, sphere(2), {"pieces": 4, "seed": 999})
        assert down.status_code == 503, down.text
        assert down.headers.get("retry-after")
        assert down.json()["code"] == "service-unavailable"
        ready = b.get("/readyz")
        assert ready.status_code == 503 and ready.headers.get("retry-after"), ready.text
        assert ready.json()["checks"]["redis"] is False
        assert b.get(f"/v1/fractures/{accepted[0]}").status_code == 503
        time.sleep(3)
    finally:
        topology.start_redis()
    deadline = time.monotonic() + 30
    while b.get("/readyz").status_code != 200:
        assert time.monotonic() < deadline, "no recovery after Redis came back"
        time.sleep(0.5)
    for job_id in accepted:
        job = wait_done(a, job_id, timeout=180)
        assert job["status"] == "succeeded", job
    assert submit(b, sphere(2), {"pieces": 4, "seed": 999}).status_code == 202


def test_cancel_on_the_other_replica_stops_the_worker(topology, apis: list[httpx.Client]) -> None:
    a, b = apis
    job_id = submit(a, sphere(5), {"pieces": 160, "seed": 14}).json()["id"]
    deadline = time.monotonic() + 60
    while b.get(f"/v1/fractures/{job_id}").json()["status"] != "running":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    cancelled = b.delete(f"/v1/fractures/{job_id}")
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    deadline = time.monotonic() + 30
    while not any(
        f'"job abandoned: no longer ours","job_id":"{job_id}"' in topology.log(w) for w in ("worker1", "worker2")
    ):
        assert time.monotonic() < deadline, "the worker kept computing a cancelled job"
        time.sleep(0.2)
    assert a.get(f"/v1/fractures/{job_id}").json()["status"] == "cancelled"


def test_store_is_bounded_lru_with_pinned_inputs(topology) -> None:
    import os

    import redis

    from service.jobs.cache import LocalBlobStore
    from service.scaleout.s3store import S3BlobStore, make_s3_client

    os.environ.setdefault("AWS_ACCESS_KEY_ID", "fracture")
    os.environ.setdefault("AWS_SECRET_ACCESS_KEY", "fracture-local-secret")
    client = redis.Redis.from_url(topology.broker_url)
    pinned: set[str] = set()
    store = S3BlobStore(
        make_s3_client(topology.s3_endpoint, "us-east-1"),
        "fracture",
        "lru-test",
        client,
        "lru-test",
        LocalBlobStore(topology.root / "lru-local", 64 * 1024 * 1024),
        max_bytes=1024 * 1024,
        pinned=lambda: pinned,
    )
    blobs = [store.put_bytes(os.urandom(400 * 1024)) for _ in range(2)]
    pinned.add(blobs[0].sha256)
    time.sleep(0.01)
    store.put_bytes(os.urandom(400 * 1024))  # 1.2 MiB > 1 MiB: the oldest unpinned goes
    s3 = store.s3
    keys = {o["Key"] for o in s3.list_objects_v2(Bucket="fracture", Prefix="lru-test/")["Contents"]}
    assert store.key_of(blobs[0].sha256) in keys  # pinned (an input of a queued job) stays
    assert store.key_of(blobs[1].sha256) not in keys  # least recently used, evicted
    assert store.total_bytes <= 1024 * 1024
    assert store.evictions == 1
    # a blob whose object was damaged in the store is never served
    victim = store.put_bytes(b"x" * 1000)
    s3.put_object(Bucket="fracture", Key=store.key_of(victim.sha256), Body=b"y" * 1000)
    store.local.discard(victim.sha256)
    assert store.get(victim.sha256) is None and store.corruptions == 1
