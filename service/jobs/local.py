"""The embedded backend: the job core (``core``) on SQLite, a blob directory and a process pool.

Its adapters: ``LocalJobStates`` keeps job state in the SQLite store (a running job's progress
only in memory) and hands every change to subscribers on the event loop;
``PoolRunner`` runs tasks in the pool of worker processes. The pool's reports arrive on its
dispatcher thread (``LocalBackend.on_*``) and go through the core's transitions like any other
change. Changes come from request threads and the dispatcher thread; one lock orders them.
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
from . import core
from .cache import LocalBlobStore
from .core import Change, JobCore
from .model import Job, JobError
from .patterns import PatternStore, patterns_of
from .pool import WorkerPool
from .protocol import FractureTask, ProgressReport, TaskOutcome, TaskSucceeded
from .store import JobStore

if TYPE_CHECKING:
    from ..config import Settings
    from ..metrics import Metrics

log = logging.getLogger("fracture.jobs")


class _QueueUpdates:
    def __init__(self, queue: asyncio.Queue[Job]) -> None:
        self.queue = queue

    async def next(self, timeout: float | None) -> Job | None:
        try:
            return await asyncio.wait_for(self.queue.get(), timeout)
        except asyncio.TimeoutError:
            return None


class LocalJobStates:
    """``core.JobStates`` on the SQLite store, safe from any thread."""

    def __init__(self, store: JobStore, metrics: Metrics) -> None:
        self.store = store
        self.metrics = metrics
        self._lock = threading.RLock()
        #: running jobs as they are now: their progress is kept here, not written to SQLite
        self._live: dict[str, Job] = {}
        self._listeners: dict[str, set[asyncio.Queue[Job]]] = {}
        self._loop: asyncio.AbstractEventLoop | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Where subscribers live; changes are handed to them there."""
        self._loop = loop

    def get(self, job_id: str) -> Job | None:
        # no lock: a read must not wait for a submission that is storing its upload
        return self._live.get(job_id) or self.store.get(job_id)

    def create(self, job: Job) -> bool:
        with self._lock:
            if not self.store.insert(job):
                return False
            self._announce(None, job)
            return True

    def update(self, job_id: str, change: Change) -> tuple[Job | None, bool]:
        with self._lock:
            current = self.get(job_id)
            if current is None:
                return None, False
            new = change(current)
            if new is None:
                return current, False
            if new.status == "running":
                self._live[job_id] = new
                if current.status != "running":
                    # the start (its attempt counted) is durable; its progress is not: a restart
                    # runs the job again from the start, and every read takes ``_live`` first
                    self.store.save(new)
            else:
                self.store.save(new, requeue=new.status == "queued")
                self._live.pop(job_id, None)
            self._announce(current, new)
            return new, True

    def forget(self, job_id: str) -> None:
        with self._lock:
            self.store.delete(job_id)
            self._live.pop(job_id, None)

    async def read(self, job_id: str) -> Job | None:
        return self.get(job_id)

    @contextlib.asynccontextmanager
    async def listen(self, job_id: str) -> AsyncIterator[_QueueUpdates]:
        queue: asyncio.Queue[Job] = asyncio.Queue()
        self._listeners.setdefault(job_id, set()).add(queue)
        try:
            yield _QueueUpdates(queue)
        finally:
            listeners = self._listeners.get(job_id)
            if listeners is not None:
                listeners.discard(queue)
                if not listeners:
                    del self._listeners[job_id]

    def _announce(self, old: Job | None, new: Job) -> None:
        """Count the change and hand it to the loop; under the lock, so hand-overs follow the changes."""
        if new.status == "running" and (old is None or old.status != "running"):
            self.metrics.jobs_started.inc()
        if new.terminal and (old is None or not old.terminal):
            self.metrics.jobs_finished.labels(new.status, new.error.code if new.error else "").inc()
        loop = self._loop
        # no listener, no wake-up of the loop (a new job has none): one that registers after this
        # check reads the state afterwards (``listen`` before ``read``), which holds the change
        if new.id in self._listeners and loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed during shutdown
                loop.call_soon_threadsafe(self._fan_out, new)

    def _fan_out(self, job: Job) -> None:
        for queue in self._listeners.get(job.id, ()):
            queue.put_nowait(job)


class PoolRunner:
    """``core.TaskRunner`` on the process pool."""

    def __init__(
        self, pool: WorkerPool, blobs: LocalBlobStore, patterns: PatternStore, work_dir: Path, limits: dict[str, Any]
    ) -> None:
        self.pool = pool
        self.blobs = blobs
        self.patterns = patterns
        self.work_dir = work_dir
        self.limits = limits

    def send(self, job: Job) -> None:
        task = FractureTask(
            job_id=job.id,
            input_path=str(self.blobs.path_of(job.input.sha256)),
            options=job.options,
            out_dir=str(self.work_dir / job.id),
            limits=self.limits,
            patterns={pid: p.model_dump(mode="json") for pid, p in patterns_of(job.options, self.patterns).items()},
        )
        self.pool.submit(task)

    def stop(self, job_id: str) -> None:
        self.pool.cancel(job_id)

    def queue_depth(self) -> int:
        return self.pool.queued()


class LocalBackend(JobCore):
    def __init__(self, settings: Settings, metrics: Metrics) -> None:
        self.settings = settings
        self.metrics = metrics
        root = settings.data_dir
        root.mkdir(parents=True, exist_ok=True)
        self.work_dir = root / "work"
        self.store = JobStore(root / "jobs.sqlite3")
        self.local_states = LocalJobStates(self.store, metrics)
        blobs = LocalBlobStore(root / "cache", settings.cache_max_bytes, pinned=self.store.pinned_inputs)
        self.pool = WorkerPool(
            settings.workers, settings.job_timeout_s, handler=self, memory_limit_mb=settings.worker_max_memory_mb
        )
        self.pool.restarts = lambda reason: metrics.worker_restarts.labels(reason).inc()
        runner = PoolRunner(self.pool, blobs, self.store.patterns, self.work_dir, settings.engine_limits())
        super().__init__(
            self.local_states,
            runner,
            blobs,
            self.store.patterns,
            queue_max=settings.queue_max,
            max_pieces=settings.max_pieces,
        )
        self.local_blobs = blobs
        self._accepting = False
        metrics.add_gauges(self.gauges)

    # -- lifecycle ----------------------------------------------------------------------

    async def start(self) -> None:
        self.local_states.bind(asyncio.get_running_loop())
        shutil.rmtree(self.work_dir, ignore_errors=True)
        self.work_dir.mkdir(parents=True)
        self.pool.start()
        recovered = 0
        for job in self.store.unfinished():
            if not self.blobs.has(job.input.sha256):
                lost = JobError("engine-error", "the job's input was lost")
                self.states.update(job.id, lambda j, e=lost: core.failed(j, e))  # type: ignore[misc]
                continue
            again, _ = self.states.update(job.id, core.recovered)
            if again is not None and again.status == "queued":
                self.runner.send(again)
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
        await asyncio.to_thread(self.local_blobs.flush)  # every accepted input durable before exit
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
            "cache_bytes": self.local_blobs.total_bytes,
            "cache_evictions": self.local_blobs.evictions,
            "cache_corruptions": self.local_blobs.corruptions,
        }

    # -- pool reports (dispatcher thread) -----------------------------------------------

    def on_started(self, job_id: str) -> None:
        job, changed = self.states.update(job_id, lambda j: core.started(j) if j.status == "queued" else None)
        if changed and job is not None:
            event(log, "job running", job_id=job_id, attempt=job.attempts)

    def on_progress(self, report: ProgressReport) -> None:
        self.states.update(report.job_id, lambda j: core.progressed(j, report.stage, report.progress))

    def on_outcome(self, outcome: TaskOutcome) -> None:
        job_id = outcome.job_id
        for stage, seconds in outcome.stages.items():
            self.metrics.stage_seconds.labels(stage).observe(seconds)
        if outcome.stages:
            self.metrics.job_seconds.observe(sum(outcome.stages.values()))
        current = self.states.get(job_id)
        running = current is not None and current.status == "running"
        if running and isinstance(outcome, TaskSucceeded):
            for artifact in outcome.artifacts.values():
                # a result is a cache entry: verified when served, made again if a crash lost it
                self.local_blobs.put_file(Path(artifact.path), artifact.sha256, durable=False)
        shutil.rmtree(self.work_dir / job_id, ignore_errors=True)
        if not running:
            return

        def ended(job: Job) -> Job | None:
            if job.status != "running":
                return None
            if isinstance(outcome, TaskSucceeded):
                return core.succeeded(job, outcome.job_result())
            return core.failed(job, outcome.error)

        # the job's end is the last thing done here: from it on the event loop answers the job's
        # waiters, and this thread would only hold the GIL they need
        job, changed = self.states.update(job_id, ended)
        if changed and job is not None:
            code = job.error.code if job.error else None
            detail = job.error.message if job.error else None
            event(log, f"job {job.status}", job_id=job_id, code=code, detail=detail)
