"""The embedded backend without a server: its log order, and its calls from worker threads."""

from __future__ import annotations

import asyncio
import hashlib
import logging
import threading
import time
from pathlib import Path

import pytest

from service.config import load_settings
from service.deps import call
from service.jobs import core
from service.jobs.core import Submission, Upload
from service.jobs.local import LocalBackend
from service.jobs.model import JobError
from service.jobs.protocol import FractureTask, ProgressReport, TaskFailed
from service.metrics import Metrics


def test_job_queued_is_logged_before_the_pool_can_start_it(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    backend = LocalBackend(load_settings(data_dir=tmp_path / "data"), Metrics())  # not started: no workers

    # the pool's dispatcher at its fastest: it starts the job the moment it is handed over
    def submit_and_start(task: FractureTask) -> None:
        backend.on_started(task.job_id)

    backend.pool.submit = submit_and_start  # type: ignore[method-assign]
    data = b"not a mesh; never read"
    upload = backend.blobs.new_temp()
    upload.write(data)
    upload.close()
    sha = hashlib.sha256(data).hexdigest()
    job_id = "b" * 64
    with caplog.at_level(logging.INFO, logger="fracture.jobs"):
        backend.submit(Upload(Path(upload.name), sha, len(data), "glb"), job_id, {"pieces": 2})
    states = [r.getMessage() for r in caplog.records if r.getMessage().startswith("job ")]
    assert states == ["job queued", "job running"]
    backend.store.close()


def test_concurrent_submissions_in_threads_share_one_job(tmp_path: Path) -> None:
    """The routes run the embedded backend in worker threads; the same job still runs once."""
    backend = LocalBackend(load_settings(data_dir=tmp_path / "data"), Metrics())
    assert backend.blocking_io
    handed: list[str] = []
    threads: set[int] = set()

    def slow_submit(task: FractureTask) -> None:
        time.sleep(0.05)  # a slow hand-over widens any window between the check and the insert
        handed.append(task.job_id)

    backend.pool.submit = slow_submit  # type: ignore[method-assign]
    data = b"the same upload, twenty times"
    sha = hashlib.sha256(data).hexdigest()

    def upload() -> Upload:
        f = backend.blobs.new_temp()
        f.write(data)
        f.close()
        return Upload(Path(f.name), sha, len(data), "glb")

    def submit(up: Upload) -> Submission:
        threads.add(threading.get_ident())
        return backend.submit(up, "c" * 64, {"pieces": 2})

    async def twenty() -> list[Submission]:
        return await asyncio.gather(*(call(backend, submit, upload()) for _ in range(20)))

    outcomes = sorted(s.outcome for s in asyncio.run(twenty()))
    assert outcomes == ["computed"] + ["deduplicated"] * 19
    assert handed == ["c" * 64]
    assert threading.get_ident() not in threads  # off the event loop's thread
    backend.store.close()


def _backend_with_a_queued_job(tmp_path: Path, job_id: str) -> LocalBackend:
    """A backend that is not started (no workers, its pool takes jobs and drops them), holding one queued job."""
    backend = LocalBackend(load_settings(data_dir=tmp_path / "data"), Metrics())
    backend.pool.submit = lambda task: None  # type: ignore[method-assign]
    data = b"not a mesh; never read"
    upload = backend.blobs.new_temp()
    upload.write(data)
    upload.close()
    backend.submit(Upload(Path(upload.name), hashlib.sha256(data).hexdigest(), len(data), "glb"), job_id, {})
    return backend


def test_a_late_subscriber_never_sees_progress_go_backwards(tmp_path: Path) -> None:
    """Progress published before a subscriber's first read is still in the loop's queue when it reads.

    CI caught the events stream sending 0.44, then 0.22, 0.33, 0.44: the first event was the
    current state and the next ones were the updates queued before it.
    """
    job_id = "d" * 64
    backend = _backend_with_a_queued_job(tmp_path, job_id)

    async def late_subscriber() -> list[float]:
        backend.local_states.bind(asyncio.get_running_loop())
        backend.on_started(job_id)
        for step in (0.2, 0.4, 0.6):  # each one's fan-out waits in the loop's queue
            backend.on_progress(ProgressReport(job_id, f"at {step}", step))
        seen: list[float] = []
        heartbeats = 0
        stream = backend.subscribe(job_id, idle_s=0.05)
        async for job in stream:
            if job is None:  # quiet: the queued fan-outs have all run
                heartbeats += 1
                if heartbeats == 2:
                    break
                backend.on_progress(ProgressReport(job_id, "later", 0.8))  # this one is new
                continue
            seen.append(job.progress)
        await stream.aclose()
        return seen

    assert asyncio.run(late_subscriber()) == [0.6, 0.8]
    backend.store.close()


def test_a_subscriber_between_a_rerun_and_its_announcement_gets_no_stale_run(tmp_path: Path) -> None:
    """A failed job submitted again is stored as queued a moment before that is handed to the
    loop. A subscriber arriving in that moment, while the first run's updates still wait for the
    loop, once read 'queued' from the store and then replayed the old run: running, failed."""
    job_id = "e" * 64
    backend = _backend_with_a_queued_job(tmp_path, job_id)

    async def subscriber_in_the_gap() -> list[str]:
        backend.local_states.bind(asyncio.get_running_loop())
        backend.on_started(job_id)
        backend.on_outcome(TaskFailed(job_id, JobError("job-timeout", "too slow")))  # fan-outs still queued
        failed = backend.get(job_id)
        assert failed is not None and failed.status == "failed"
        backend.store.save(core.rerun(failed), requeue=True)  # the rerun's write, not yet announced
        seen: list[str] = []
        async for job in backend.subscribe(job_id, idle_s=0.05):
            if job is None:
                break
            seen.append(job.status)
        return seen

    # the rerun as stored, and nothing of the old run after it
    assert asyncio.run(subscriber_in_the_gap()) == ["queued"]
    backend.store.close()
