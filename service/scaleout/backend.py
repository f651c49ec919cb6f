"""``CeleryBackend``: the ``JobBackend`` of the scale-out mode.

Every API replica is stateless: job records live in Redis (``state``), blobs in S3
(``s3store``), computation in Celery workers (``worker``). Redis or the store being
unreachable turns into ``ServiceUnavailable`` (503 + ``Retry-After``) and a failing
``/readyz``; nothing is cached across the outage, so the service recovers by itself when
they return.

The reaper (one replica at a time, under a Redis lock) is the safety net of at-least-once
delivery: a running job whose lease ran out lost its worker and is queued again; a queued
job with no task in the broker (the publish failed after the record was written) gets its
task sent again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import time
import uuid
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Any

import redis
import redis.asyncio as aioredis
from kombu.exceptions import OperationalError

from ..jobs.backend import Submission, Upload
from ..jobs.cache import Blob
from ..jobs.model import Job, JobInput, utc_now
from ..logs import event
from ..problems import INPUT_ERROR_CODES, QueueFull, ServiceUnavailable
from .celery_app import TASK_NAME
from .runtime import Runtime, build_runtime
from .s3store import RETRY_AFTER_S, S3BlobStore, unavailable
from .settings import ScaleoutSettings
from .state import job_from_json
from .stats import job_counts, read, use_cluster_metrics

if TYPE_CHECKING:
    from ..config import Settings
    from ..metrics import Metrics

log = logging.getLogger("fracture.scaleout")

_JOB_ID = re.compile(rb"[0-9a-f]{64}")
#: how often a subscriber re-reads the job even without an event (pub/sub is fire-and-forget)
POLL_S = 1.0
SUBMIT_TRIES = 5
#: reaper passes a queued job must be missing from the broker before its task is sent again
SUSPECT_PASSES = 2
WORKER_SEEN_S = 15.0


class CeleryBackend:
    #: the routes call ``get``/``submit``/``cancel``/``readiness`` (and scrape the gauges) in a
    #: worker thread: they talk to Redis and S3 (``service.jobs.backend.call``)
    blocking_io = True

    def __init__(self, settings: Settings, metrics: Metrics, runtime: Runtime | None = None) -> None:
        self.settings = settings
        self.metrics = metrics
        self.rt = runtime or build_runtime(settings, ScaleoutSettings())
        self.so = self.rt.so
        self.state = self.rt.state
        self._aredis: aioredis.Redis | None = None
        self._reaper: asyncio.Task[None] | None = None
        self._accepting = False
        self._suspects: dict[str, int] = {}
        metrics.add_gauges(self.gauges)
        use_cluster_metrics(metrics, self.rt.redis, self.so.redis_prefix)

    @property
    def blobs(self) -> S3BlobStore:
        return self.rt.store

    # -- lifecycle ----------------------------------------------------------------------

    async def start(self) -> None:
        self._aredis = aioredis.Redis.from_url(
            self.settings.broker_url or "",
            socket_timeout=None,
            socket_connect_timeout=self.so.redis_timeout_s,
        )
        self._reaper = asyncio.create_task(self._reap_forever(), name="fracture-reaper")
        self._accepting = True
        event(
            log,
            "scale-out backend started",
            broker=_redact(self.settings.broker_url),
            store=self.settings.store_url,
            queue=self.so.queue,
        )

    async def stop(self) -> None:
        self._accepting = False
        if self._reaper is not None:
            self._reaper.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reaper
        if self._aredis is not None:
            await self._aredis.aclose()
        self.rt.redis.close()

    def accepting(self) -> bool:
        return self._accepting

    def readiness(self) -> dict[str, bool]:
        try:
            redis_ok = bool(self.rt.redis.ping())
        except redis.RedisError:
            redis_ok = False
        return {"accepting": self._accepting, "redis": redis_ok, "store": self.blobs.reachable()}

    def gauges(self) -> dict[str, object]:
        """Read at scrape time from Redis: the same numbers on every replica (``stats``)."""
        try:
            values = read(self.rt.redis, self.so.redis_prefix)
            depth = int(self.rt.redis.llen(self.so.queue))
            alive = int(self.rt.redis.zcount(self.state.keys.p + ":workers", time.time() - WORKER_SEEN_S, "+inf"))
        except redis.RedisError:
            values, depth, alive = {}, 0, 0
        counts = job_counts(values)
        return {
            "jobs": counts,
            "queue_depth": depth,
            "workers_busy": counts.get("running", 0),
            "workers_alive": alive,
            "cache_bytes": self.blobs.total_bytes,
            "cache_evictions": int(values.get("evictions", 0)),
            "cache_corruptions": int(values.get("corruptions", 0)),
        }

    # -- requests -----------------------------------------------------------------------

    def get(self, job_id: str) -> Job | None:
        try:
            return self.state.get(job_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    def submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission:
        try:
            return self._submit(upload, job_id, options)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc
        finally:
            upload.path.unlink(missing_ok=True)

    def _submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission:
        stored = False
        job_input = JobInput(upload.sha256, upload.size, upload.format, upload.filename)
        for _ in range(SUBMIT_TRIES):
            existing = self.state.get(job_id)
            outcome = self._known_outcome(existing)
            if existing is not None and outcome is not None:
                return Submission(existing, outcome)
            if self.queue_depth() >= self.settings.queue_max:
                raise QueueFull(
                    f"the queue is full ({self.settings.queue_max} jobs waiting); retry later",
                    headers={"Retry-After": "5"},
                )
            if not stored:
                self.blobs.put_file(upload.path, upload.sha256)
                stored = True
            if existing is None:
                job = Job(id=job_id, status="queued", options=options, input=job_input, created_at=utc_now())
                if not self.state.create(job):
                    continue  # another replica created it a moment ago: answer with that one
            else:
                requeued = self.state.requeue(
                    job_id,
                    expect=lambda j, alive, before=existing: j == before,  # type: ignore[misc]
                    change=lambda j: j.evolve(input=job_input),
                )
                if requeued is None:
                    continue  # it changed meanwhile; look again
                job = requeued
            self._send(job_id)
            event(log, "job queued", job_id=job_id, rerun=existing is not None)
            return Submission(job, "computed")
        raise ServiceUnavailable("the job kept changing while it was submitted; retry", headers={"Retry-After": "1"})

    def _known_outcome(self, job: Job | None) -> str | None:
        """Same rules as the embedded backend: what a resubmission gets without computing."""
        if job is None:
            return None
        if job.status in ("queued", "running"):
            return "deduplicated"
        if job.status == "succeeded" and job.result is not None:
            if all(self.blobs.exists(sha) for sha in job.result.blobs.values()):
                return "cached"
            return None
        if job.status == "failed" and job.error is not None and job.error.code in INPUT_ERROR_CODES:
            return "known-failure"
        return None

    def cancel(self, job_id: str) -> Job | None:
        try:
            job = self.state.cancel(job_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc
        if job is not None and job.status == "cancelled":
            event(log, "job cancelled", job_id=job_id)
        return job

    def artifact(self, job: Job, name: str) -> Blob | None:
        if job.result is None or name not in job.result.blobs:
            raise LookupError(name)
        blob = self.blobs.get(job.result.blobs[name])
        if blob is None:
            try:
                self._recompute(job)
            except redis.RedisError as exc:
                raise unavailable("Redis", exc) from exc
        return blob

    def _recompute(self, job: Job) -> None:
        """A finished result went missing or bad: run the job again from its input."""
        if not self.blobs.exists(job.input.sha256):
            current = self.state.get(job.id)
            if current is not None and current.status == "succeeded":
                self.state.delete(job.id)
                event(log, "job forgotten: result and input gone", logging.WARNING, job_id=job.id)
            raise LookupError(job.id)
        requeued = self.state.requeue(job.id, expect=lambda j, alive: j.status == "succeeded")
        if requeued is not None:
            self._send(job.id)
            event(log, "job queued", job_id=job.id, rerun=True, reason="result missing or corrupted")

    async def subscribe(self, job_id: str, idle_s: float | None = None) -> AsyncIterator[Job | None]:
        assert self._aredis is not None, "backend not started"
        channel = self.state.keys.events(job_id)
        pubsub = self._aredis.pubsub()
        try:
            with contextlib.suppress(redis.RedisError):
                await pubsub.subscribe(channel)
            job = await self._aget(job_id)
            if job is None:
                return
            yield job
            quiet_since = time.monotonic()
            while not job.terminal:
                try:
                    if pubsub.subscribed:
                        await pubsub.get_message(ignore_subscribe_messages=True, timeout=POLL_S)
                    else:
                        await asyncio.sleep(POLL_S)
                        await pubsub.subscribe(channel)
                    current = await self._aget(job_id)
                except redis.RedisError:
                    await pubsub.reset()
                    current = job  # Redis is away: keep the stream open with heartbeats
                if current is None:
                    return
                if current != job:
                    job = current
                    quiet_since = time.monotonic()
                    yield job
                elif idle_s is not None and time.monotonic() - quiet_since >= idle_s:
                    quiet_since = time.monotonic()
                    yield None
        finally:
            with contextlib.suppress(Exception):
                await pubsub.aclose()

    async def _aget(self, job_id: str) -> Job | None:
        assert self._aredis is not None
        raw = await self._aredis.get(self.state.keys.job(job_id))
        return job_from_json(raw) if raw is not None else None

    async def wait(self, job_id: str, timeout: float) -> Job | None:
        """Wait on the event loop's own (async) Redis client: never a blocking call here."""
        job = await self._aget_or_unavailable(job_id)
        if job is None or job.terminal or timeout <= 0:
            return job

        async def until_terminal() -> None:
            async for _ in self.subscribe(job_id):
                pass

        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(until_terminal(), timeout)
        return await self._aget_or_unavailable(job_id)

    async def _aget_or_unavailable(self, job_id: str) -> Job | None:
        try:
            return await self._aget(job_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    # -- broker -------------------------------------------------------------------------

    def queue_depth(self) -> int:
        return int(self.rt.redis.llen(self.so.queue))

    def _send(self, job_id: str) -> None:
        """Publish the task; a failed publish leaves the job queued for the reaper to resend."""
        try:
            self.rt.celery.send_task(
                TASK_NAME, args=[job_id], task_id=f"{job_id}.{uuid.uuid4().hex[:12]}", queue=self.so.queue
            )
        except (OperationalError, redis.RedisError, OSError) as exc:
            event(log, "task publish failed; the reaper will resend it", logging.WARNING, job_id=job_id, error=str(exc))
            raise ServiceUnavailable(
                "the broker is unreachable; the job is recorded and will run when it is back",
                headers={"Retry-After": RETRY_AFTER_S},
            ) from exc

    def _broker_job_ids(self) -> set[bytes]:
        """Job ids with a task waiting in the queue or delivered and not yet acknowledged."""
        r = self.rt.redis
        found: set[bytes] = set()
        for item in r.lrange(self.so.queue, 0, -1):
            found.update(_JOB_ID.findall(_bytes(item)))
        for item in r.hvals("unacked"):  # kombu's Redis transport keeps delivered tasks here
            found.update(_JOB_ID.findall(_bytes(item)))
        return found

    # -- reaper -------------------------------------------------------------------------

    async def _reap_forever(self) -> None:
        while True:
            await asyncio.sleep(self.so.reaper_interval_s)
            try:
                await asyncio.to_thread(self.reap_once)
            except (redis.RedisError, ServiceUnavailable, OperationalError) as exc:
                event(log, "reaper pass skipped", logging.DEBUG, error=str(exc))
            except Exception:
                log.exception("reaper pass failed")

    def reap_once(self) -> dict[str, int]:
        """One pass; counts of what it did. Only one replica per interval does the work."""
        done = {"requeued": 0, "resent": 0}
        if not self.state.lock("reaper", self.so.reaper_interval_s * 0.8):
            return done
        in_broker = self._broker_job_ids()
        ids = self.state.active_ids()
        jobs: dict[str, Any] = {j.id: j for j in self.state.active_jobs()}
        for job_id in ids:
            job = jobs.get(job_id)
            if job is None or job.terminal:
                self.state.r.srem(self.state.keys.active, job_id)
                self._suspects.pop(job_id, None)
                continue
            if job.status == "running":
                requeued = self.state.requeue(job_id, expect=lambda j, alive: j.status == "running" and not alive)
                if requeued is not None:
                    event(
                        log,
                        "job requeued: its worker stopped renewing the lease",
                        logging.WARNING,
                        job_id=job_id,
                        attempts=requeued.attempts,
                    )
                    self._send_quietly(job_id)
                    done["requeued"] += 1
                continue
            if job_id.encode() in in_broker:
                self._suspects.pop(job_id, None)
                continue
            self._suspects[job_id] = self._suspects.get(job_id, 0) + 1
            if self._suspects[job_id] >= SUSPECT_PASSES:
                event(log, "job task missing from the broker; sent again", logging.WARNING, job_id=job_id)
                self._send_quietly(job_id)
                self._suspects.pop(job_id, None)
                done["resent"] += 1
        for gone in set(self._suspects) - set(ids):
            self._suspects.pop(gone, None)
        return done

    def _send_quietly(self, job_id: str) -> None:
        with contextlib.suppress(ServiceUnavailable):
            self._send(job_id)


def _bytes(value: bytes | str) -> bytes:
    return value if isinstance(value, bytes) else value.encode()


def _redact(url: str | None) -> str | None:
    return re.sub(r"//[^@/]*@", "//***@", url) if url else url
