"""The job policy, written once for both backends.

What a submission, a cancel, a lost result and a worker's report do to a job, and how a
subscriber follows a job, live here. What differs between the backends is behind two narrow
ports:

- ``JobStates``, where job state lives: SQLite in this process (``local.LocalJobStates``) or
  Redis, shared by every replica and worker (``service.scaleout.backend.RedisJobStates``). It
  reads a job, creates one once (one winner when two submissions race), changes one atomically
  (a compare-and-set around a transition below) and lets a subscriber listen to its changes.
- ``TaskRunner``, how tasks run: the process pool (``local.PoolRunner``) or Celery workers on any
  machine (``service.scaleout.backend.CeleryRunner``). It sends a queued job, stops a cancelled
  one and says how many wait.

The transitions are pure functions of a job (``rerun``, ``retry``, ``started``, ``progressed``,
``succeeded``, ``failed``, ``cancelled``, ``claimed``); the embedded pool's reports and the
Celery workers' writes to Redis both go through them. Each bumps the job's ``revision`` in the
same atomic change, so a subscriber keeps only updates newer than what it has: progress never
goes backwards for a late subscriber, whichever order the updates reach it in (the embedded
backend's fan-outs wait in the event loop's queue; Redis pub/sub and re-reads interleave).

Policy in one paragraph: a job id is the content hash, so a second submission of a queued or
running job joins it (``deduplicated``), of a succeeded job whose artifacts are all stored is
answered from them (``cached``), of a job that failed on its input gets that failure again
(``known-failure``); anything else (cancelled, timed out, crashed, engine error, result lost)
runs again, as a fresh run (``rerun``).

A lost worker is where the backends' knowledge differs, not their rule. The embedded pool sees
its worker process die under the job and fails the job at once (``worker-crashed``: most likely
the job's own doing). A scale-out lease that runs out may be a lost machine, so the job is
retried (``retry``, attempts counted) and fails as ``worker-crashed`` after ``max_attempts``
starts (``claimed``), as a job the embedded service was running each time it died does at start
(``recovered``). Either way a resubmission runs it again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

from fracture.options import FractureOptions, SavedPattern

from ..logs import event
from . import patterns as saved_patterns
from .cache import Blob, BlobStore
from .errors import QueueFull, ResultRecomputing, Unavailable, UnknownArtifact
from .model import Job, JobError, JobInput, JobResult, utc_now
from .patterns import PatternStore, StoredPattern

log = logging.getLogger("fracture.jobs")

#: how often a submission retries when the job changed between its read and its write
SUBMIT_TRIES = 5
#: starts of one job (worker lost, service stopped) before it fails as ``worker-crashed``
MAX_ATTEMPTS = 3
QUEUE_FULL_RETRY_AFTER_S = 5

Outcome = Literal["computed", "deduplicated", "cached", "known-failure"]


@dataclass(frozen=True)
class Upload:
    """An upload streamed to a temp file (fsynced) of the blob store."""

    path: Path
    sha256: str
    size: int
    format: str
    filename: str | None = None


@dataclass(frozen=True)
class Submission:
    job: Job
    #: "computed" (a new computation was queued), "deduplicated" (joined a job in flight),
    #: "cached" (the result was already there) or "known-failure" (it failed on its input before)
    outcome: Outcome


# -- ports ----------------------------------------------------------------------------------

#: a transition: the job as it should be, or None to leave it as it is
Change = Callable[[Job], Job | None]


class Updates(Protocol):
    async def next(self, timeout: float | None) -> Job | None:
        """The job after its next change, or what the state holds after a quiet moment (which may
        be no change at all); None when there is nothing to say within ``timeout``."""
        ...


class JobStates(Protocol):
    """Where job state lives. Methods block on I/O (call them off the event loop) except
    ``read`` and ``listen``, which are the event loop's."""

    def get(self, job_id: str) -> Job | None: ...

    def create(self, job: Job) -> bool:
        """Store a new job; False when one with its id exists (then nothing is written)."""
        ...

    def update(self, job_id: str, change: Change) -> tuple[Job | None, bool]:
        """Apply ``change`` atomically to the stored job; the job afterwards and whether it changed."""
        ...

    def forget(self, job_id: str) -> None: ...

    async def read(self, job_id: str) -> Job | None: ...

    def listen(self, job_id: str) -> AbstractAsyncContextManager[Updates]:
        """Changes of ``job_id`` from now on (enter before reading the current state)."""
        ...


class TaskRunner(Protocol):
    """How tasks run."""

    def send(self, job: Job) -> None:
        """Hand a queued job to a worker; may raise ``Unavailable`` (the job stays queued)."""
        ...

    def stop(self, job_id: str) -> None:
        """Drop a cancelled job from the queue, or stop the worker running it."""
        ...

    def queue_depth(self) -> int: ...


# -- transitions ----------------------------------------------------------------------------


def _next(job: Job, **changes: object) -> Job:
    return job.evolve(revision=job.revision + 1, **changes)


def new_job(job_id: str, options: dict[str, object], job_input: JobInput) -> Job:
    return Job(id=job_id, status="queued", options=options, input=job_input, created_at=utc_now(), revision=1)


def rerun(job: Job, job_input: JobInput | None = None) -> Job:
    """Queued for a fresh run (submitted again, or its result was lost): a new count of attempts."""
    return _next(
        job,
        status="queued",
        input=job_input or job.input,
        progress=0.0,
        stage=None,
        started_at=None,
        finished_at=None,
        error=None,
        result=None,
        attempts=0,
    )


def retry(job: Job) -> Job:
    """Queued again after its worker was lost (or the service stopped): the attempts still count."""
    return _next(job, status="queued", progress=0.0, stage=None, started_at=None, finished_at=None)


def gave_up(job: Job) -> Job:
    message = (
        f"the job was started {job.attempts} times and never finished: its worker died, the service "
        "stopped or it exceeded the hard time limit each time"
    )
    return _finished(job, "failed", error=JobError("worker-crashed", message, {"attempts": job.attempts}))


def started(job: Job) -> Job | None:
    if job.terminal:
        return None
    return _next(job, status="running", started_at=utc_now(), attempts=job.attempts + 1, progress=0.0, stage=None)


def claimed(job: Job, max_attempts: int = MAX_ATTEMPTS) -> Job | None:
    """Started once more, or failed when it has had its attempts (what a lost worker means)."""
    if job.terminal:
        return None
    return gave_up(job) if job.attempts >= max_attempts else started(job)


def recovered(job: Job, max_attempts: int = MAX_ATTEMPTS) -> Job:
    """A job found queued or running when the service starts: queued again, unless it was
    running each of the last ``max_attempts`` times the service died (it may be the cause)."""
    if job.status == "running" and job.attempts >= max_attempts:
        return gave_up(job)
    return retry(job)


def progressed(job: Job, stage: str, progress: float) -> Job | None:
    if job.status != "running":
        return None
    progress = max(job.progress, progress)
    if job.stage == stage and progress - job.progress < 1e-4:
        return None
    return _next(job, stage=stage, progress=progress)


def _finished(job: Job, status: str, *, error: JobError | None = None, result: JobResult | None = None) -> Job:
    return _next(
        job,
        status=status,
        finished_at=utc_now(),
        error=error,
        result=result,
        progress=1.0 if status == "succeeded" else job.progress,
    )


def succeeded(job: Job, result: JobResult) -> Job | None:
    return None if job.terminal else _finished(job, "succeeded", result=result)


def failed(job: Job, error: JobError) -> Job | None:
    return None if job.terminal else _finished(job, "failed", error=error)


def cancelled(job: Job) -> Job | None:
    return None if job.terminal else _finished(job, "cancelled", error=JobError("cancelled", "the job was cancelled"))


# -- the policy -----------------------------------------------------------------------------


class JobCore:
    """What the routes call, over the two ports. A backend is a ``JobCore`` built on its adapters
    plus its own start, stop, readiness and gauges."""

    #: the routes call the blocking methods (``get``, ``submit``, ``cancel``, ``artifact``, the
    #: patterns) in a worker thread: every backend's ports do I/O
    blocking_io = True

    def __init__(
        self,
        states: JobStates,
        runner: TaskRunner,
        blobs: BlobStore,
        patterns: PatternStore,
        *,
        queue_max: int,
        max_pieces: int,
    ) -> None:
        self.states = states
        self.runner = runner
        self.blobs = blobs
        self.patterns = patterns
        self.queue_max = queue_max
        self.max_pieces = max_pieces

    # -- jobs ---------------------------------------------------------------------------

    def get(self, job_id: str) -> Job | None:
        return self.states.get(job_id)

    def known_outcome(self, job: Job | None) -> Outcome | None:
        """How a resubmission of ``job`` is answered without computing; None: compute (again)."""
        if job is None:
            return None
        if job.status in ("queued", "running"):
            return "deduplicated"
        if job.status == "succeeded" and job.result is not None:
            return "cached" if all(self.blobs.has(sha) for sha in job.result.blobs.values()) else None
        if job.status == "failed" and job.error is not None and job.error.caused_by_input:
            return "known-failure"
        return None  # cancelled, timed out, crashed, engine error: try again

    def submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission:
        """Queue ``job_id`` unless it is known; never runs the same id twice at once."""
        try:
            return self._submit(upload, job_id, options)
        finally:
            upload.path.unlink(missing_ok=True)  # stored (moved) by now, or not needed

    def _submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission:
        job_input = JobInput(upload.sha256, upload.size, upload.format, upload.filename)
        stored = False
        for _ in range(SUBMIT_TRIES):
            existing = self.states.get(job_id)
            outcome = self.known_outcome(existing)
            if existing is not None and outcome is not None:
                return Submission(existing, outcome)
            if self.runner.queue_depth() >= self.queue_max:
                raise QueueFull(
                    f"the queue is full ({self.queue_max} jobs waiting); retry later",
                    retry_after_s=QUEUE_FULL_RETRY_AFTER_S,
                )
            if not stored:
                self.blobs.put_file(upload.path, upload.sha256)
                stored = True
            job = self._queue(job_id, options, job_input, existing)
            if job is None:
                continue  # another submission created or changed it a moment ago: look again
            # before the hand-over: once a worker has it, "job running" may be logged at any moment
            event(log, "job queued", job_id=job_id, rerun=existing is not None)
            self.runner.send(job)
            return Submission(job, "computed")
        raise Unavailable("the job kept changing while it was submitted; retry", retry_after_s=1)

    def _queue(self, job_id: str, options: dict[str, object], job_input: JobInput, existing: Job | None) -> Job | None:
        """Store ``job_id`` as queued (new, or ``existing`` run again); None when it changed first."""
        if existing is None:
            job = new_job(job_id, options, job_input)
            return job if self.states.create(job) else None
        rerun_job, changed = self.states.update(job_id, lambda j: rerun(j, job_input) if j == existing else None)
        return rerun_job if changed else None

    def cancel(self, job_id: str) -> Job | None:
        """Cancel a queued or running job; a finished one is returned as it is."""
        current = self.states.get(job_id)
        if current is None or current.terminal:
            return current
        # stopped first: a queued task dropped from the queue cannot start in between
        self.runner.stop(job_id)
        job, changed = self.states.update(job_id, cancelled)
        if changed:
            event(log, "job cancelled", job_id=job_id, code="cancelled")
        return job

    def artifact(self, job: Job, name: str) -> Blob:
        """The verified blob of a succeeded job's artifact ``name``.

        Raises ``UnknownArtifact`` when the job has no such file (or can never have it again:
        the result and the input are both gone), ``ResultRecomputing`` when the stored file was
        damaged or evicted and the job has been queued to make it again.
        """
        if job.result is None or name not in job.result.blobs:
            raise UnknownArtifact(f"this job has no {name} (see the job's options.output)")
        blob = self.blobs.get(job.result.blobs[name])
        if blob is None:
            self._recompute(job)
            raise ResultRecomputing(
                "the stored result was damaged or evicted; it is being recomputed", retry_after_s=1, job_status="queued"
            )
        return blob

    def _recompute(self, job: Job) -> None:
        if not self.blobs.has(job.input.sha256):
            current = self.states.get(job.id)
            if current is not None and current.status == "succeeded":
                self.states.forget(job.id)
                event(log, "job forgotten: result and input gone", logging.WARNING, job_id=job.id)
            raise UnknownArtifact("this job's result and its input are gone: submit the mesh again")
        requeued, changed = self.states.update(job.id, lambda j: rerun(j) if j.status == "succeeded" else None)
        if changed and requeued is not None:
            event(log, "job queued", job_id=job.id, rerun=True, reason="result missing or corrupted")
            self.runner.send(requeued)

    async def subscribe(self, job_id: str, idle_s: float | None = None) -> AsyncIterator[Job | None]:
        """The job now, then each change, ending after a terminal status; None after ``idle_s``
        without a change (a heartbeat). Updates not newer than the last one yielded are dropped."""
        async with self.states.listen(job_id) as updates:
            job = await self.states.read(job_id)
            if job is None:
                return
            yield job
            quiet_since = time.monotonic()
            while not job.terminal:
                timeout = None if idle_s is None else max(0.0, quiet_since + idle_s - time.monotonic())
                update = await updates.next(timeout)
                if update is not None and update.revision > job.revision:
                    job = update
                    quiet_since = time.monotonic()
                    yield job
                elif idle_s is not None and time.monotonic() - quiet_since >= idle_s:
                    quiet_since = time.monotonic()
                    yield None

    async def wait(self, job_id: str, timeout: float) -> Job | None:
        """The job once it has ended, or as it is after ``timeout`` seconds (on the event loop)."""
        if timeout <= 0:
            return await self.states.read(job_id)
        last: Job | None = None

        async def until_terminal() -> None:
            nonlocal last
            async for update in self.subscribe(job_id):  # the job now, then each change
                last = update

        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(until_terminal(), timeout)
        if last is not None and last.terminal:
            return last  # the job as it ended, from the subscription: no second read of the state
        return await self.states.read(job_id)

    # -- saved patterns -----------------------------------------------------------------

    def save_pattern(self, pattern: SavedPattern) -> tuple[StoredPattern, bool]:
        """Store ``pattern`` under its content id; the stored pattern and whether it is new."""
        saved_patterns.check(pattern, self.max_pieces)
        return self.patterns.save(pattern)

    def pattern(self, pattern_id: str) -> StoredPattern | None:
        return self.patterns.get(pattern_id)

    def saved_patterns(self) -> list[StoredPattern]:
        return self.patterns.all()

    def resolve_patterns(self, options: FractureOptions) -> FractureOptions:
        """``options`` with each saved pattern it names (by id or display name) named by its id,
        so the job id covers the pattern's content; an unknown name is an ``OptionsError``."""
        return saved_patterns.resolve(options, self.patterns, self.max_pieces)
