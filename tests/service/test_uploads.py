"""Large uploads stream to disk without holding the event loop (its lag is a metric)."""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable

import httpx
from service_util import GLB, Server, submit, unique_seed

import fracture
from service.uploads import INLINE_BYTES


def _slow_ticks(c: httpx.Client, over: str) -> float:
    """Loop-lag samples above ``over`` seconds so far (one scrape: the loop ticks meanwhile)."""
    from prometheus_client.parser import text_string_to_metric_families

    values = {}
    for family in text_string_to_metric_families(c.get("/metrics").text):
        for sample in family.samples:
            if sample.name.startswith("fracture_event_loop_lag_seconds"):
                values[(sample.name, sample.labels.get("le"))] = sample.value
    return (
        values[("fracture_event_loop_lag_seconds_count", None)]
        - values[("fracture_event_loop_lag_seconds_bucket", over)]
    )


def test_the_job_id_is_the_content_hash_however_the_upload_was_finished(client: httpx.Client) -> None:
    """An upload up to ``INLINE_BYTES`` is hashed and written on the event loop, a larger one in a
    thread: raw or multipart, each job id is sha256(upload, canonical options, engine version)."""
    for mesh in (b"glTF" + bytes(1000), b"glTF" + bytes(INLINE_BYTES + 1000)):
        for multipart in (False, True):
            options = {"pieces": 3, "seed": unique_seed()}
            r = submit(client, mesh, options, multipart=multipart)
            assert r.status_code == 202, r.text
            canonical = fracture.parse_options(options).canonical_json()
            expected = hashlib.sha256(b"\0".join((mesh, canonical.encode(), fracture.ENGINE_VERSION.encode())))
            job = r.json()
            assert job["id"] == expected.hexdigest(), (len(mesh), multipart)
            assert job["input"]["bytes"] == len(mesh) and job["input"]["format"] == "glb"


def test_a_large_upload_does_not_block_the_event_loop(make_server: Callable[..., Server]) -> None:
    size = 192 << 20
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_MAX_UPLOAD_BYTES=str(size + 1024))
    c = srv.client()
    body = b"glTF" + bytes(size - 4)
    before = _slow_ticks(c, "0.5")
    latencies: list[float] = []
    done = threading.Event()

    def ping() -> None:
        with httpx.Client(base_url=srv.url, timeout=30) as pinger:
            while not done.is_set():
                latencies.append(pinger.get("/healthz").elapsed.total_seconds())

    pinger = threading.Thread(target=ping)
    pinger.start()
    try:
        r = c.post("/v1/fractures", content=body, headers={"Content-Type": GLB, "Prefer": "wait=60"})
    finally:
        done.set()
        pinger.join()
    # sniffed as GLB from its magic; the worker then rejects its header
    assert r.status_code == 422 and r.json()["code"] == "unsupported-feature", r.text[:300]
    assert latencies and max(latencies) < 2, max(latencies)
    # the hash, the disk writes and the fsync of 192 MiB ran off the loop: it never stalled for 0.5 s
    assert _slow_ticks(c, "0.5") == before
