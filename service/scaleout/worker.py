"""The Celery worker side: ``celery -A service.scaleout.worker:app worker``.

The task ``fracture.run(job_id)`` claims the job in Redis, fetches the input (and the saved
patterns its options name) from the store, runs the engine through
``service.jobs.worker.run_task`` (the same code and the same ``protocol`` the embedded pool
uses), uploads the artifacts and only then marks the job succeeded. While it runs, a heartbeat
renews the job's lease; a cancelled or requeued job is noticed at the next progress report and
abandoned. This process never imports the web stack (tests/scaleout/test_worker_imports.py).

Time limits: the soft limit (``FRACTURE_JOB_TIMEOUT_S``) raises inside the engine; the hard
limit (30 s later) kills the pool process, and the worker's parent then fails the job as
``job-timeout`` too (``_hard_time_limit``), as the embedded default does; it is not a crash.
The stage timings go to the cluster-wide histograms in Redis (``stats``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import redis
from celery import Celery, signals
from celery.exceptions import Reject, SoftTimeLimitExceeded, TimeLimitExceeded

from ..config import load_settings
from ..jobs.errors import Unavailable
from ..jobs.model import JobError, JobResult, timeout_error
from ..jobs.patterns import patterns_of
from ..jobs.protocol import FractureTask, ProgressReport, TaskSucceeded
from ..jobs.worker import limit_memory, run_task
from ..logs import configure, event
from . import stats
from .celery_app import TASK_NAME, make_celery, visibility_timeout_s
from .runtime import Runtime, build_runtime, redis_client
from .settings import ScaleoutSettings
from .state import JobState, new_token

log = logging.getLogger("fracture.scaleout.worker")

T = TypeVar("T")
#: how long a finished job waits for Redis or the store to come back before giving up
#: (the lease then runs out and the reaper runs the job again)
OUTAGE_PATIENCE_S = 300.0
PROGRESS_INTERVAL_S = 0.2


class _Abandon(BaseException):
    """The job is no longer ours (cancelled, requeued): unwind through the engine at once."""


class _Heartbeat(threading.Thread):
    def __init__(self, rt: Runtime, job_id: str, token: str) -> None:
        super().__init__(name=f"lease-{job_id[:8]}", daemon=True)
        self.rt, self.job_id, self.token = rt, job_id, token
        self.interval = max(0.2, rt.so.lease_s / 3)
        self.lost = False
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.wait(self.interval):
            try:
                if not self.rt.state.renew(self.job_id, self.token):
                    self.lost = True
                    return
            except redis.RedisError:
                continue  # Redis is away; the lease may lapse, which is then the truth

    def stop(self) -> None:
        self._stop_event.set()


class _ProgressSink:
    """Where ``run_task`` reports progress (the embedded pool's pipe, here): to Redis."""

    def __init__(self, rt: Runtime, job_id: str, token: str, heartbeat: _Heartbeat) -> None:
        self.rt, self.job_id, self.token, self.heartbeat = rt, job_id, token, heartbeat
        self.abandoned = False
        self._last = 0.0
        self._stage: str | None = None

    def __call__(self, report: ProgressReport) -> None:
        if self.heartbeat.lost:
            self.abandoned = True
            raise _Abandon
        now = time.monotonic()
        if report.stage == self._stage and now - self._last < PROGRESS_INTERVAL_S:
            return
        self._stage, self._last = report.stage, now
        try:
            ours = self.rt.state.progress(self.job_id, self.token, report.stage, report.progress)
        except redis.RedisError:
            return  # progress is best effort; the result write waits for Redis
        if not ours:
            self.abandoned = True
            raise _Abandon


def _patiently(what: str, fn: Callable[[], T]) -> T:
    """``fn()``, retried while Redis or the store is unreachable (up to ``OUTAGE_PATIENCE_S``)."""
    deadline = time.monotonic() + OUTAGE_PATIENCE_S
    delay = 0.5
    while True:
        try:
            return fn()
        except (redis.RedisError, Unavailable) as exc:
            if time.monotonic() > deadline:
                raise
            event(log, f"{what}: waiting for the backend", logging.WARNING, error=str(exc))
            time.sleep(delay)
            delay = min(delay * 2, 5.0)


def run_job(rt: Runtime, job_id: str, delivery: str | None = None) -> str:
    """Run one delivery (Celery task id ``delivery``) of ``job_id``; what happened, for logs and tests."""
    token = new_token()
    if delivery is not None:
        # before the claim: the parent must be able to fail this attempt if the hard limit kills us
        with contextlib.suppress(redis.RedisError):
            rt.redis.set(rt.state.keys.delivery(delivery), token, ex=int(visibility_timeout_s(rt.settings, rt.so)) + 60)
    try:
        verdict, job = rt.state.claim(job_id, token, rt.so.max_attempts)
    except redis.RedisError as exc:
        # not claimed: put the task back (or, with Redis gone, leave it to the visibility timeout)
        raise Reject(str(exc), requeue=True) from exc
    if verdict != "run" or job is None:
        event(log, f"delivery {verdict}", job_id=job_id, status=job.status if job else None)
        return verdict
    event(log, "job running", job_id=job_id, attempt=job.attempts, pid=os.getpid())
    heartbeat = _Heartbeat(rt, job_id, token)
    heartbeat.start()
    work = Path(tempfile.mkdtemp(prefix=f"{job_id[:16]}-", dir=_work_root(rt)))
    try:
        blob = _patiently("fetch input", lambda: rt.store.get(job.input.sha256))
        if blob is None or blob.path is None:
            _patiently(
                "record failure",
                lambda: rt.state.fail(
                    job_id, token, JobError("engine-error", "the job's input is no longer in the store")
                ),
            )
            return "failed"
        sink = _ProgressSink(rt, job_id, token, heartbeat)
        saved = _patiently("fetch saved patterns", lambda: patterns_of(job.options, rt.patterns))
        task = FractureTask(
            job_id=job_id,
            input_path=str(blob.path),
            options=job.options,
            out_dir=str(work / "out"),
            limits=rt.settings.engine_limits(),
            patterns={pid: pattern.model_dump(mode="json") for pid, pattern in saved.items()},
        )
        started = time.monotonic()
        try:
            # the soft time limit is raised inside the engine: the job's timeout, handled below
            outcome = run_task(task, sink, passthrough=(SoftTimeLimitExceeded,))
        except _Abandon:
            outcome = None
        if sink.abandoned or outcome is None or (not isinstance(outcome, TaskSucceeded) and heartbeat.lost):
            event(log, "job abandoned: no longer ours", job_id=job_id)
            return "abandoned"
        with contextlib.suppress(redis.RedisError):  # metrics are best effort
            stats.observe_durations(rt.redis, rt.so.redis_prefix, outcome.stages)
        if isinstance(outcome, TaskSucceeded):
            result = _store_result(rt, outcome)
            _patiently("record result", lambda: rt.state.succeed(job_id, result))
            event(log, "job succeeded", job_id=job_id, seconds=round(time.monotonic() - started, 3))
            return "succeeded"
        error = outcome.error
        _patiently("record failure", lambda: rt.state.fail(job_id, token, error))
        event(log, "job failed", job_id=job_id, code=error.code)
        return "failed"
    except SoftTimeLimitExceeded:
        error = timeout_error(rt.settings.job_timeout_s)
        _patiently("record failure", lambda: rt.state.fail(job_id, token, error))
        event(log, "job failed", job_id=job_id, code=error.code)
        return "failed"
    finally:
        heartbeat.stop()
        shutil.rmtree(work, ignore_errors=True)
        if delivery is not None:
            with contextlib.suppress(redis.RedisError):
                rt.redis.delete(rt.state.keys.delivery(delivery))


def _store_result(rt: Runtime, outcome: TaskSucceeded) -> JobResult:
    """Upload the artifacts (in parallel: each is a round trip or several) before the job ends."""
    artifacts = list(outcome.artifacts.items())
    with ThreadPoolExecutor(max_workers=len(artifacts) or 1) as pool:
        uploads = [
            pool.submit(_patiently, f"upload {name}", lambda a=a: rt.store.put_file(Path(a.path), a.sha256))
            for name, a in artifacts
        ]
        for future in uploads:
            future.result()
    return outcome.job_result()


def _work_root(rt: Runtime) -> Path:
    root = rt.settings.data_dir / "work"
    root.mkdir(parents=True, exist_ok=True)
    return root


# -- the process-wide app ---------------------------------------------------------------

_runtime: Runtime | None = None
_runtime_pid = 0


def runtime() -> Runtime:
    """This process's connections, made on first use (after the prefork pool forked us)."""
    global _runtime, _runtime_pid
    if _runtime is None or _runtime_pid != os.getpid():
        settings = load_settings()
        caches = settings.data_dir / "worker-cache"
        _remove_dead_caches(caches)
        cache = caches / str(os.getpid())
        shutil.rmtree(cache, ignore_errors=True)
        _runtime = build_runtime(settings, ScaleoutSettings(), cache_dir=cache)
        _runtime_pid = os.getpid()
    return _runtime


def _remove_dead_caches(root: Path) -> None:
    """Copies left by pool processes that were killed (named by their pid)."""
    if not root.is_dir():
        return
    for entry in root.iterdir():
        if entry.name.isdigit():
            try:
                os.kill(int(entry.name), 0)
            except ProcessLookupError:
                shutil.rmtree(entry, ignore_errors=True)
            except PermissionError:
                pass


def _make_app() -> Celery:
    settings = load_settings()
    celery_app = make_celery(settings, ScaleoutSettings())

    @celery_app.task(name=TASK_NAME, bind=True)
    def fracture_run(self: Any, job_id: str) -> str:
        return run_job(runtime(), job_id, delivery=self.request.id)

    return celery_app


app = _make_app()


_parent_state: JobState | None = None


@signals.task_failure.connect
def _hard_time_limit(
    sender: Any = None,
    task_id: str | None = None,
    exception: BaseException | None = None,
    args: Any = None,
    **_: object,
) -> None:
    """In the worker's main process: the hard time limit killed the pool process running ``task_id``.

    Celery acknowledges such a task (it is not redelivered), so without this the job would
    stay "running" until its lease ran out and then be retried as if its worker had crashed.
    """
    global _parent_state
    if not isinstance(exception, TimeLimitExceeded) or not task_id or not args:
        return
    settings = load_settings()
    if _parent_state is None:
        so = ScaleoutSettings()
        _parent_state = JobState(redis_client(settings, so), so.redis_prefix, so.lease_s)
    job_id = str(args[0])
    error = timeout_error(settings.job_timeout_s)
    state = _parent_state
    try:
        job = _patiently("record hard time limit", lambda: state.fail_delivery(job_id, task_id, error))
        with contextlib.suppress(redis.RedisError):
            state.r.delete(state.keys.delivery(task_id))
    except redis.RedisError as exc:
        event(
            log,
            "hard time limit not recorded; the reaper will retry the job",
            logging.WARNING,
            job_id=job_id,
            error=str(exc),
        )
        return
    event(
        log,
        "job failed: hard time limit",
        logging.WARNING,
        job_id=job_id,
        code=error.code,
        recorded=job is not None and job.status == "failed",
    )


@signals.setup_logging.connect
def _logging(**_: object) -> None:
    configure(load_settings().log_level)


class _Presence(threading.Thread):
    """The worker's entry in ``<p>:workers`` (a sorted set of last-seen times) for the gauges."""

    def __init__(self, hostname: str) -> None:
        super().__init__(name="presence", daemon=True)
        self.hostname = hostname

    def run(self) -> None:
        so = ScaleoutSettings()
        settings = load_settings()
        client = redis_client(settings, so)
        key = so.redis_prefix.rstrip(":") + ":workers"
        while True:
            try:
                client.zadd(key, {self.hostname: time.time()})
                client.zremrangebyscore(key, "-inf", time.time() - 3600)
            except redis.RedisError:
                pass
            time.sleep(5)


@signals.worker_ready.connect
def _announce(sender: Any = None, **_: object) -> None:
    _Presence(str(getattr(sender, "hostname", os.getpid()))).start()


@signals.worker_process_init.connect
def _warm(**_: object) -> None:
    """Connect and import the engine before the first task, not during it; then cap memory.

    ``FRACTURE_WORKER_MAX_MEMORY_MB`` caps this pool process's address space (RLIMIT_AS) as the
    embedded worker does (``service.jobs.worker.limit_memory``), after the imports and the
    connections, so the limit is what a job may grow to. A job over it fails ``out-of-memory``
    (``run_task`` turns the ``MemoryError`` into that error); native code that cannot allocate
    may kill the process instead, and the job then runs again after its lease, as after a crash.
    """
    import fracture  # noqa: F401

    rt = runtime()
    limit_memory(rt.settings.worker_max_memory_mb)


@signals.worker_process_shutdown.connect
def _cleanup(**_: object) -> None:
    if _runtime is not None and _runtime_pid == os.getpid():
        shutil.rmtree(_runtime.store.local.root, ignore_errors=True)
