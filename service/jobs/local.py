"""The embedded backend: SQLite job store, blob directory and a process pool in this process.

State changes come from two sides — requests (in the routes' worker threads, ``blocking_io``)
and the pool's dispatcher thread — and are serialised by one lock; subscribers (SSE,
``Prefer: wait``) live on the event loop and are woken there.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import shutil
import threading
from collections.abc import AsyncIterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..logs import event
from ..problems import INPUT_ERROR_CODES, QueueFull
from .backend import Submission, Upload
from .cache import Blob, LocalBlobStore
from .model import ARTIFACTS, Job, JobError, JobInput, JobResult, utc_now
from .pool import Task, WorkerPool
from .store import JobStore

if TYPE_CHECKING:
    from ..config import Settings
    from ..metrics import Metrics

log = logging.getLogger("fracture.jobs")

#: a job found "running" at start this many times (it was running whenever the service died) fails
MAX_ATTEMPTS_ACROSS_RESTARTS = 3


class LocalBackend:
    #: the routes call ``get``/``submit``/``cancel``/``readiness`` (and scrape the gauges) in a
    #: worker thread (``service.jobs.backend.call``): they do SQLite and file I/O (the upload's
    #: rename and directory fsync). Safe from any thread: the store serialises its one connection
    #: with a lock, the cache its accounting, and ``submit`` checks and inserts under ``_lock``
    blocking_io = True

    def __init__(self, settings: Settings, metrics: Metrics) -> None:
        self.settings = settings
        self.metrics = metrics
        root = settings.data_dir
        root.mkdir(parents=True, exist_ok=True)
        self.work_dir = root / "work"
        self.store = JobStore(root / "jobs.sqlite3")
        self.blobs = LocalBlobStore(root / "cache", settings.cache_max_bytes, pinned=self.store.pinned_inputs)
        self.pool = WorkerPool(
            settings.workers, settings.job_timeout_s, handler=self, memory_limit_mb=settings.worker_max_memory_mb
        )
        self.pool.restarts = lambda reason: metrics.worker_restarts.labels(reason).inc()
        self._lock = threading.RLock()
        self._live: dict[str, Job] = {}
        self._subscribers: dict[str, set[asyncio.Queue[tuple[Job, int]]]] = {}
        # the last state published for each job, with its number in the order of publishing; a
        # finished job's entry goes once its fan-out has run, so no older update is still queued
        # for the loop when a subscriber finds no entry and reads the store
        self._latest: dict[str, tuple[Job, int]] = {}
        self._latest_lock = threading.Lock()  # _publish (a thread) and _fan_out (the loop) both change it
        self._published = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._accepting = False
        metrics.add_gauges(self.gauges)

    # -- lifecycle ----------------------------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        shutil.rmtree(self.work_dir, ignore_errors=True)
        self.work_dir.mkdir(parents=True)
        self.pool.start()
        recovered = 0
        with self._lock:  # _finish publishes, which wants the lock
            for job in self.store.unfinished():
                if self.blobs.get(job.input.sha256) is None:
                    self._finish(job, "failed", error=JobError("engine-error", "the job's input was lost"))
                    continue
                if job.status == "running" and job.attempts >= MAX_ATTEMPTS_ACROSS_RESTARTS:
                    # it was running each time the service died: do not let it take the service down again
                    message = f"the service stopped {job.attempts} times while running this job"
                    self._finish(job, "failed", error=JobError("worker-crashed", message, {"attempts": job.attempts}))
                    continue
                job = job.evolve(status="queued", progress=0.0, stage=None, started_at=None)
                self.store.save(job)
                self._enqueue(job)
                recovered += 1
        self._accepting = True
        event(log, "backend started", workers=self.settings.workers, recovered=recovered)

    async def stop(self) -> None:
        self._accepting = False
        event(log, "backend stopping", running=self.pool.busy(), queued=self.pool.queued())
        await asyncio.to_thread(self.pool.stop, self.settings.shutdown_grace_s)
        left = self.store.counts()
        # what is left runs again at the next start (running: it was stopped at the end of the grace period)
        event(log, "backend stopped", running=left.get("running", 0), queued=left.get("queued", 0))
        self.store.close()

    def accepting(self) -> bool:
        return self._accepting

    def readiness(self) -> dict[str, bool]:
        return {
            "accepting": self._accepting,
            "store": self.store.ping(),
            "pool": self.pool.healthy(),
            "cache": self.blobs.reachable(),
        }

    def gauges(self) -> dict[str, object]:
        return {
            "jobs": self.store.counts(),
            "queue_depth": self.pool.queued(),
            "workers_busy": self.pool.busy(),
            "workers_alive": self.pool.alive(),
            "cache_bytes": self.blobs.total_bytes,
            "cache_evictions": self.blobs.evictions,
            "cache_corruptions": self.blobs.corruptions,
        }

    # -- requests (a worker thread each; subscribe and wait on the event loop) -----------

    def get(self, job_id: str) -> Job | None:
        # no backend lock: a read must not wait for a submission that is storing its upload
        return self._live.get(job_id) or self.store.get(job_id)

    def submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission:
        with self._lock:
            existing = self.get(job_id)
            outcome = self._known_outcome(existing)
            if existing is not None and outcome is not None:
                upload.path.unlink(missing_ok=True)
                return Submission(existing, outcome)
            if self.pool.queued() >= self.settings.queue_max:
                upload.path.unlink(missing_ok=True)
                raise QueueFull(
                    f"the queue is full ({self.settings.queue_max} jobs waiting); retry later",
                    headers={"Retry-After": "5"},
                )
            self.blobs.put_file(upload.path, upload.sha256)
            job_input = JobInput(upload.sha256, upload.size, upload.format, upload.filename)
            job = Job(id=job_id, status="queued", options=options, input=job_input, created_at=utc_now())
            if existing is None:
                self.store.insert(job)
            else:
                job = existing.evolve(
                    status="queued",
                    input=job_input,
                    progress=0.0,
                    stage=None,
                    started_at=None,
                    finished_at=None,
                    error=None,
                    result=None,
                )
                self.store.save(job, requeue=True)
            # before the hand-over: once the pool has it, "job running" may be logged at any moment
            event(log, "job queued", job_id=job_id, rerun=existing is not None)
            self._enqueue(job)
            self._publish(job)
        return Submission(job, "computed")

    def _known_outcome(self, job: Job | None) -> str | None:
        """How a resubmission of ``job`` is answered without computing; None: compute again."""
        if job is None:
            return None
        if job.status in ("queued", "running"):
            return "deduplicated"
        if job.status == "succeeded" and job.result is not None:
            if all(self.blobs.get(sha) is not None for sha in job.result.blobs.values()):
                return "cached"
            return None
        if job.status == "failed" and job.error is not None and job.error.code in INPUT_ERROR_CODES:
            return "known-failure"
        return None  # cancelled, timed out, crashed, engine error: try again

    def cancel(self, job_id: str) -> Job | None:
        with self._lock:
            job = self.get(job_id)
            if job is None or job.terminal:
                return job
            self.pool.cancel(job_id)
            job = self._finish(job, "cancelled", error=JobError("cancelled", "the job was cancelled"))
        return job

    def artifact(self, job: Job, name: str) -> Blob | None:
        if job.result is None or name not in job.result.blobs:
            raise LookupError(name)
        blob = self.blobs.get(job.result.blobs[name])
        if blob is None:
            self._recompute(job)
        return blob

    def _recompute(self, job: Job) -> None:
        """A finished result went missing or bad: run the job again from its input."""
        with self._lock:
            current = self.get(job.id)
            if current is None or current.status != "succeeded":
                return
            if self.blobs.get(job.input.sha256) is None:
                self.store.delete(job.id)
                event(log, "job forgotten: result and input gone", logging.WARNING, job_id=job.id)
                raise LookupError(job.id)
            job = current.evolve(
                status="queued", progress=0.0, stage=None, started_at=None, finished_at=None, result=None
            )
            self.store.save(job, requeue=True)
            event(log, "job queued", job_id=job.id, rerun=True, reason="result missing or corrupted")
            self._enqueue(job)
            self._publish(job)

    async def subscribe(self, job_id: str, idle_s: float | None = None) -> AsyncIterator[Job | None]:
        queue: asyncio.Queue[tuple[Job, int]] = asyncio.Queue()
        self._subscribers.setdefault(job_id, set()).add(queue)
        try:
            # Updates published before this read may still be on their way to the queue: the
            # sequence number of the state read tells them apart, so progress never goes back.
            job, seq = self._latest.get(job_id) or (self.get(job_id), -1)
            if job is None:
                return
            yield job
            while not job.terminal:
                try:
                    update, update_seq = await asyncio.wait_for(queue.get(), idle_s)
                except asyncio.TimeoutError:
                    yield None
                    continue
                if update_seq > seq and update != job:
                    job, seq = update, update_seq
                    yield job
        finally:
            subs = self._subscribers.get(job_id)
            if subs is not None:
                subs.discard(queue)
                if not subs:
                    del self._subscribers[job_id]

    async def wait(self, job_id: str, timeout: float) -> Job | None:
        job = self.get(job_id)
        if job is None or job.terminal or timeout <= 0:
            return job

        async def until_terminal() -> None:
            async for _ in self.subscribe(job_id):
                pass

        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(until_terminal(), timeout)
        return self.get(job_id)

    # -- pool events (dispatcher thread) ------------------------------------------------

    def on_started(self, job_id: str) -> None:
        with self._lock:
            job = self.store.get(job_id)
            if job is None or job.status != "queued":
                return
            job = job.evolve(status="running", started_at=utc_now(), attempts=job.attempts + 1)
            self.store.save(job)
            self._live[job_id] = job
            self._publish(job)
        self.metrics.jobs_started.inc()
        event(log, "job running", job_id=job_id, attempt=job.attempts)

    def on_progress(self, job_id: str, payload: dict[str, Any]) -> None:
        with self._lock:
            job = self._live.get(job_id)
            if job is None:
                return
            stage = str(payload.get("stage"))
            changed = stage != job.stage
            job = job.evolve(stage=stage, progress=float(payload.get("progress", job.progress)))
            self._live[job_id] = job
            if changed:
                self.store.save(job)
            self._publish(job)

    def on_done(self, job_id: str, payload: dict[str, Any]) -> None:
        with self._lock:
            job = self._live.get(job_id)
            if job is None or job.status != "running":
                return
            blobs = {}
            for name, info in payload["artifacts"].items():
                if name in ARTIFACTS:
                    self.blobs.put_file(Path(info["path"]), info["sha256"])
                    blobs[name] = info["sha256"]
            summary = payload["summary"]
            result = JobResult(
                pieces=int(summary["pieces"]),
                bytes=int(summary["bytes"]),
                triangles=int(summary["triangles"]),
                volume=summary.get("volume"),
                blobs=blobs,
            )
            job = self._finish(job, "succeeded", result=result)
        self._observe(payload.get("stages", {}))

    def on_failed(self, job_id: str, error: dict[str, Any]) -> None:
        with self._lock:
            job = self._live.get(job_id)
            if job is None or job.status != "running":
                return
            details = error.get("details") or {}
            job = self._finish(job, "failed", error=JobError(str(error["code"]), str(error["message"]), details))
        self._observe(error.get("stages", {}))

    # -- helpers ------------------------------------------------------------------------

    def _finish(self, job: Job, status: str, *, error: JobError | None = None, result: JobResult | None = None) -> Job:
        job = job.evolve(
            status=status,
            finished_at=utc_now(),
            error=error,
            result=result,
            progress=1.0 if status == "succeeded" else job.progress,
        )
        self.store.save(job)
        self._live.pop(job.id, None)
        shutil.rmtree(self.work_dir / job.id, ignore_errors=True)
        code = error.code if error else ""
        self.metrics.jobs_finished.labels(status, code).inc()
        event(log, f"job {status}", job_id=job.id, code=code or None, detail=error.message if error else None)
        self._publish(job)
        return job

    def _observe(self, stages: dict[str, float]) -> None:
        for stage, seconds in stages.items():
            self.metrics.stage_seconds.labels(stage).observe(seconds)
        if stages:
            self.metrics.job_seconds.observe(sum(stages.values()))

    def _enqueue(self, job: Job) -> None:
        payload = {
            "job_id": job.id,
            "input": str(self.blobs.path_of(job.input.sha256)),
            "options": job.options,
            "out_dir": str(self.work_dir / job.id),
            "max_triangles": self.settings.max_triangles,
        }
        self.pool.submit(Task(job.id, payload))

    def _publish(self, job: Job) -> None:
        """Called under ``_lock`` with the change it announces, so the numbers follow the changes."""
        self._published += 1
        seq = self._published
        with self._latest_lock:
            self._latest[job.id] = (job, seq)
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed during shutdown
                loop.call_soon_threadsafe(self._fan_out, job, seq)
                return
        self._forget_finished(job, seq)  # no loop: nothing can be queued for it

    def _fan_out(self, job: Job, seq: int) -> None:
        for queue in self._subscribers.get(job.id, ()):
            queue.put_nowait((job, seq))
        self._forget_finished(job, seq)

    def _forget_finished(self, job: Job, seq: int) -> None:
        if job.terminal:
            with self._latest_lock:
                if self._latest.get(job.id, (job, -1))[1] == seq:  # not a rerun published since
                    del self._latest[job.id]
