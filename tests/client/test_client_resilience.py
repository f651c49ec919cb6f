"""The SDK against real services configured to refuse: limits, API keys, a full queue, a restart."""

from __future__ import annotations

import signal
import threading
import time
from typing import Any

import fracture_client as fc
import pytest
from fracture_client import FractureClient

pytestmark = pytest.mark.timeout(300)

API_KEY = "test-key-0123456789abcdef"


def test_upload_and_triangle_limits_raise_too_large(service_factory: Any, box_glb: bytes, sphere_glb: Any) -> None:
    svc = service_factory(max_upload_bytes=4096, max_triangles=50)
    with FractureClient(svc.url) as client:
        with pytest.raises(fc.PayloadTooLargeError) as info:
            client.submit(sphere_glb(2), pieces=4)  # 6.5 kB
        assert info.value.status_code == 413 and info.value.code == "payload-too-large"
        assert isinstance(info.value, fc.TooLargeError)
        with pytest.raises(fc.TooLargeError) as info2:
            client.fracture(sphere_glb(1), pieces=4, timeout=60)  # 80 triangles > 50
        assert info2.value.code == "too-large" and info2.value.status_code == 413
        with client.fracture(box_glb, pieces=4, timeout=120) as result:  # 12 triangles, 1 kB
            assert len(result.pieces) >= 4


def test_api_keys(service_factory: Any, box_glb: bytes) -> None:
    svc = service_factory(api_keys=API_KEY)
    with FractureClient(svc.url, api_key="") as anonymous, pytest.raises(fc.AuthenticationError) as info:
        anonymous.submit(box_glb, pieces=4)
    assert info.value.status_code == 401 and info.value.code == "unauthorized" and info.value.request_id
    with FractureClient(svc.url, api_key="wrong-key-0123456789") as wrong, pytest.raises(fc.AuthenticationError):
        wrong.retrieve("0" * 64)
    with FractureClient(svc.url, api_key=API_KEY) as client:
        job = client.submit(box_glb, pieces=4)
        job.wait(timeout=120)
        assert job.succeeded
        with job.result() as result:
            assert result.manifest.pieces


def test_api_key_from_environment(service_factory: Any, box_glb: bytes, monkeypatch: pytest.MonkeyPatch) -> None:
    svc = service_factory(api_keys=API_KEY)
    monkeypatch.setenv("FRACTURE_URL", svc.url)
    monkeypatch.setenv("FRACTURE_API_KEY", API_KEY)
    with FractureClient() as client:
        assert client.submit(box_glb, pieces=4, seed=1).id


def test_full_queue_is_retried_until_accepted(service_factory: Any, sphere_glb: Any) -> None:
    svc = service_factory(queue_max=1, workers=1)
    slow = sphere_glb(6)  # ~1.5 MB, 80k triangles: a few seconds per job on one worker
    with FractureClient(svc.url, max_retries=0) as eager, FractureClient(svc.url, max_retries=12) as patient:
        running = eager.submit(slow, pieces=100, seed=1)
        deadline = time.monotonic() + 30
        while running.refresh().status == "queued" and time.monotonic() < deadline:
            time.sleep(0.05)
        queued = eager.submit(slow, pieces=100, seed=2)
        assert queued.status == "queued"
        # no retries: the typed error, with the server's Retry-After
        with pytest.raises(fc.QueueFullError) as info:
            eager.submit(slow, pieces=100, seed=3)
        err = info.value
        assert err.status_code in (429, 503) and err.retry_after is not None and err.retry_after > 0
        assert isinstance(err, fc.RateLimitError) and err.request_id
        # with retries (backoff + Retry-After) the same submit gets in once the queue drains
        t0 = time.monotonic()
        third = patient.submit(slow, pieces=100, seed=3)
        assert time.monotonic() - t0 > 0.5
        for job in (running, queued, third):
            job.cancel()


def test_wait_survives_a_service_restart(service_factory: Any, sphere_glb: Any) -> None:
    svc = service_factory()
    with FractureClient(svc.url) as client:
        job = client.submit(sphere_glb(6), pieces=100, seed=4)
        outcome: dict[str, Any] = {}
        seen: list[str] = []

        def waiter() -> None:
            try:
                job.wait(timeout=240, on_progress=lambda j: seen.append(j.status))
                outcome["status"] = job.status
            except BaseException as exc:  # noqa: BLE001 - reported below
                outcome["error"] = exc

        thread = threading.Thread(target=waiter)
        thread.start()
        deadline = time.monotonic() + 60
        while "running" not in seen and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.05)
        assert "running" in seen, f"job never ran: {outcome}"
        svc.restart(signal.SIGKILL)  # the harshest stop: no time for the running job
        thread.join(timeout=240)
        assert not thread.is_alive()
        assert outcome.get("status") == "succeeded", f"{outcome} (service log:\n{svc.log()})"
        with job.result() as result:
            assert result.manifest.pieces
