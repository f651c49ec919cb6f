"""The SDK against real services configured to refuse: limits, API keys, a full queue, a restart."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import threading
import time
from typing import Any

import fracture_client as fc
import httpx
import pytest
from fracture_client import AsyncFractureClient, FractureClient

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


def _recording(statuses: list[tuple[str, int]]) -> httpx.Client:
    """An httpx client for the SDK that notes (method path, status) of every response it gets."""

    def note(response: httpx.Response) -> None:
        statuses.append((f"{response.request.method} {response.request.url.path}", response.status_code))

    return httpx.Client(event_hooks={"response": [note]}, timeout=60, follow_redirects=True)


def _submits(statuses: list[tuple[str, int]]) -> list[int]:
    return [status for what, status in statuses if what == "POST /v1/fractures"]


def test_full_queue_is_retried_until_accepted(service_factory: Any, box_glb: bytes) -> None:
    """The real service answers a full queue with 429 + Retry-After (recorded on the SDK's own
    connection, so a service answering 503 again fails here); the SDK retries it, honouring
    Retry-After, and without retries raises QueueFullError.

    The one worker is stopped (SIGSTOP) while the queue must stay full, and woken by the first
    429 a retrying client sees: a stuck worker stands in for a long job, so nothing here races
    the engine's speed.
    """
    svc = service_factory(queue_max=1, workers=1)
    eager_seen: list[tuple[str, int]] = []
    patient_seen: list[tuple[str, int]] = []
    seeds = iter(range(1, 100))
    worker: list[int] = []

    def pause() -> None:
        (pid,) = svc.worker_pids()
        worker[:] = [pid]
        os.kill(pid, signal.SIGSTOP)

    def resume() -> None:
        for pid in worker:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
        worker.clear()

    def fill(client: FractureClient) -> list[str]:
        """Stop the worker and fill the queue: one job running on it, one waiting."""
        pause()
        running = client.submit(box_glb, pieces=2, seed=next(seeds))
        deadline = time.monotonic() + 30
        while running.refresh().status == "queued" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert running.status == "running"
        queued = client.submit(box_glb, pieces=2, seed=next(seeds))
        assert queued.status == "queued"
        return [running.id, queued.id]

    def wake_on_429(status: int) -> None:
        if status == 429:
            resume()

    patient_http = _recording(patient_seen)
    patient_http.event_hooks["response"].append(lambda response: wake_on_429(response.status_code))
    with (
        _recording(eager_seen) as eager_http,
        patient_http,
        FractureClient(svc.url, max_retries=0, http_client=eager_http) as eager,
        FractureClient(svc.url, max_retries=12, http_client=patient_http) as patient,
    ):
        try:
            eager.fracture(box_glb, pieces=2, seed=next(seeds), timeout=120).close()  # the worker is up
            ids = fill(eager)
            # no retries (max_retries=0): one request, the typed error, with the server's Retry-After
            eager_seen.clear()
            with pytest.raises(fc.QueueFullError) as info:
                eager.submit(box_glb, pieces=2, seed=99)
            err = info.value
            assert _submits(eager_seen) == [429], eager_seen
            assert type(err) is fc.QueueFullError and isinstance(err, fc.RateLimitError)
            assert err.status_code == 429 and err.code == "queue-full" and err.problem["type"] == "/problems/queue-full"
            assert err.retry_after is not None and err.retry_after > 0 and err.request_id
            # with retries the same submit gets in once the queue drains, after at least one Retry-After
            t0 = time.monotonic()
            third = patient.submit(box_glb, pieces=2, seed=99)
            assert time.monotonic() - t0 >= err.retry_after
            answers = _submits(patient_seen)
            assert answers[0] == 429 and answers[-1] == 202 and set(answers[:-1]) == {429}, patient_seen
            third.wait(timeout=120)
            # fill the queue again, then the async client retries the same way
            ids += [third.id, *fill(eager)]

            async_seen: list[int] = []

            async def note(response: httpx.Response) -> None:
                if response.request.method == "POST":
                    async_seen.append(response.status_code)
                    wake_on_429(response.status_code)

            async def submit_async() -> tuple[str, float]:
                async with (
                    httpx.AsyncClient(event_hooks={"response": [note]}, timeout=60, follow_redirects=True) as http,
                    AsyncFractureClient(svc.url, max_retries=12, http_client=http) as client,
                ):
                    t0 = time.monotonic()
                    job = await client.submit(box_glb, pieces=2, seed=98)
                    return job.id, time.monotonic() - t0

            fourth_id, took = asyncio.run(submit_async())
            assert async_seen[0] == 429 and async_seen[-1] == 202 and set(async_seen[:-1]) == {429}, async_seen
            assert took >= err.retry_after and eager.retrieve(fourth_id).status in ("queued", "running", "succeeded")
            ids.append(fourth_id)
        finally:
            resume()
        for job_id in ids:
            eager.cancel(job_id)


def test_wait_survives_a_service_restart(service_factory: Any, sphere_glb: Any) -> None:
    """A sync and an async client wait on the same job while the service is killed and started
    again; both ride it out (connection errors, then the job rerun) and see it succeed."""
    svc = service_factory()
    with FractureClient(svc.url) as client:
        job = client.submit(sphere_glb(6), pieces=100, seed=4)
        outcome: dict[str, Any] = {}
        seen: list[str] = []

        def waiter() -> None:
            try:
                job.wait(timeout=240, on_progress=lambda j: seen.append(j.status))
                outcome["sync"] = job.status
            except BaseException as exc:  # noqa: BLE001 - reported below
                outcome["sync"] = exc

        def async_waiter() -> None:
            async def run() -> str:
                async with AsyncFractureClient(svc.url) as aclient:
                    ajob = await aclient.retrieve(job.id)
                    await ajob.wait(timeout=240)
                    return ajob.status

            try:
                outcome["async"] = asyncio.run(run())
            except BaseException as exc:  # noqa: BLE001 - reported below
                outcome["async"] = exc

        threads = [threading.Thread(target=waiter), threading.Thread(target=async_waiter)]
        for thread in threads:
            thread.start()
        deadline = time.monotonic() + 60
        while "running" not in seen and time.monotonic() < deadline and threads[0].is_alive():
            time.sleep(0.05)
        assert "running" in seen, f"job never ran: {outcome}"
        time.sleep(0.3)  # both waiters are following the job now
        svc.restart(signal.SIGKILL)  # the harshest stop: no time for the running job
        for thread in threads:
            thread.join(timeout=240)
            assert not thread.is_alive()
        assert outcome == {"sync": "succeeded", "async": "succeeded"}, f"{outcome} (service log:\n{svc.log()})"
        with job.result() as result:
            assert result.manifest.pieces


def test_a_job_over_its_time_limit_raises_job_failed_with_the_reason(service_factory: Any, sphere_glb: Any) -> None:
    svc = service_factory(job_timeout_s="0.3")
    slow = sphere_glb(6)
    with FractureClient(svc.url) as client, pytest.raises(fc.JobFailedError) as info:
        client.fracture(slow, pieces=100, seed=1, timeout=120)
    err = info.value
    assert type(err) is fc.JobFailedError and err.code == "job-timeout" and err.status_code == 500
    assert err.reason and "0.3" in err.reason and err.request_id
    assert err.job is not None and err.job.status == "failed" and err.problem["type"] == "/problems/job-timeout"

    async def run() -> fc.JobFailedError:
        async with AsyncFractureClient(svc.url) as aclient:
            job = await aclient.submit(slow, pieces=100, seed=2)
            try:
                await job.wait(timeout=120)
            except fc.JobFailedError as exc:
                return exc
        raise AssertionError("the job did not fail")

    aerr = asyncio.run(run())
    assert type(aerr) is fc.JobFailedError and aerr.code == "job-timeout" and aerr.reason == err.reason
