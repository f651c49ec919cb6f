"""``CeleryBackend``: the job core (``service.jobs.core``) on Redis, S3 and Celery.

Every API replica is stateless: job records live in Redis (``state``), blobs in S3
(``s3store``), computation in Celery workers (``worker``). The adapters: ``RedisJobStates``
(job state and its changes, for every replica) and ``CeleryRunner`` (tasks to the broker).
Redis or the store being unreachable is ``Unavailable`` (503 + ``Retry-After``) and a failing
``/readyz``; nothing is cached across the outage, so the service recovers by itself when they
return.

The reaper (one replica at a time, under a Redis lock) is the safety net of at-least-once
delivery: a running job whose lease ran out lost its worker and is queued again (``core.retry``);
a queued job with no task in the broker (the publish failed after the record was written) gets
its task sent again.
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

from ..jobs import core
from ..jobs.core import Change, JobCore
from ..jobs.errors import Unavailable
from ..jobs.model import Job
from ..logs import event
from .celery_app import TASK_NAME
from .runtime import Runtime, build_runtime
from .s3store import RETRY_AFTER_S, S3BlobStore, unavailable
from .settings import ScaleoutSettings
from .state import JobState, job_from_json
from .stats import job_counts, read, use_cluster_metrics

if TYPE_CHECKING:
    from ..config import Settings
    from ..metrics import Metrics

log = logging.getLogger("fracture.scaleout")

_JOB_ID = re.compile(rb"[0-9a-f]{64}")
#: how long a subscriber waits on pub/sub before it reads the job again (pub/sub is fire-and-forget)
POLL_S = 1.0
#: reaper passes a queued job must be missing from the broker before its task is sent again
SUSPECT_PASSES = 2
WORKER_SEEN_S = 15.0


class _PubSubUpdates:
    """A job's changes as published (the whole record), or as Redis holds it after a quiet moment."""

    def __init__(self, states: RedisJobStates, pubsub: Any, channel: str, job_id: str) -> None:
        self.states, self.pubsub, self.channel, self.job_id = states, pubsub, channel, job_id

    async def next(self, timeout: float | None) -> Job | None:
        wait = POLL_S if timeout is None else min(POLL_S, timeout)
        try:
            if self.pubsub.subscribed:
                message = await self.pubsub.get_message(ignore_subscribe_messages=True, timeout=wait)
                if message is not None and message.get("type") == "message":
                    with contextlib.suppress(ValueError, KeyError, TypeError):  # not a record: read it
                        return job_from_json(message["data"])
            else:
                await asyncio.sleep(wait)
                await self.pubsub.subscribe(self.channel)
            return await self.states.aget(self.job_id)
        except redis.RedisError:
            await self.pubsub.reset()
            return None  # Redis is away: the stream stays open with heartbeats


class RedisJobStates:
    """``core.JobStates`` on Redis (``state.JobState``); Redis errors are ``Unavailable``."""

    def __init__(self, state: JobState) -> None:
        self.state = state
        self.aredis: aioredis.Redis | None = None  # the event loop's own client, made at start

    def get(self, job_id: str) -> Job | None:
        try:
            return self.state.get(job_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    def create(self, job: Job) -> bool:
        try:
            return self.state.create(job)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    def update(self, job_id: str, change: Change) -> tuple[Job | None, bool]:
        try:
            return self.state.update(job_id, change)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    def forget(self, job_id: str) -> None:
        try:
            self.state.delete(job_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    async def aget(self, job_id: str) -> Job | None:
        """Never a blocking call on the event loop: its own async client."""
        assert self.aredis is not None, "backend not started"
        raw = await self.aredis.get(self.state.keys.job(job_id))
        return job_from_json(raw) if raw is not None else None

    async def read(self, job_id: str) -> Job | None:
        try:
            return await self.aget(job_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc

    @contextlib.asynccontextmanager
    async def listen(self, job_id: str) -> AsyncIterator[_PubSubUpdates]:
        assert self.aredis is not None, "backend not started"
        channel = self.state.keys.events(job_id)
        pubsub = self.aredis.pubsub()
        try:
            with contextlib.suppress(redis.RedisError):  # not subscribed: the updates poll and retry
                await pubsub.subscribe(channel)
            yield _PubSubUpdates(self, pubsub, channel, job_id)
        finally:
            with contextlib.suppress(Exception):
                await pubsub.aclose()


class CeleryRunner:
    """``core.TaskRunner`` on Celery: the task is the job id; the worker reads the rest from Redis."""

    def __init__(self, rt: Runtime) -> None:
        self.rt = rt

    def send(self, job: Job) -> None:
        """Publish the task; a failed publish leaves the job queued for the reaper to resend."""
        try:
            self.rt.celery.send_task(
                TASK_NAME, args=[job.id], task_id=f"{job.id}.{uuid.uuid4().hex[:12]}", queue=self.rt.so.queue
            )
        except (OperationalError, redis.RedisError, OSError) as exc:
            event(log, "task publish failed; the reaper will resend it", logging.WARNING, job_id=job.id, error=str(exc))
            raise Unavailable(
                "the broker is unreachable; the job is recorded and will run when it is back",
                retry_after_s=RETRY_AFTER_S,
            ) from exc

    def stop(self, job_id: str) -> None:
        """Nothing to send: the cancel took the job's lease, so its worker's next progress report
        or heartbeat finds the job no longer its own and abandons it."""

    def queue_depth(self) -> int:
        try:
            return int(self.rt.redis.llen(self.rt.so.queue))
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc


class CeleryBackend(JobCore):
    def __init__(self, settings: Settings, metrics: Metrics, runtime: Runtime | None = None) -> None:
        self.settings = settings
        self.metrics = metrics
        self.rt = runtime or build_runtime(settings, ScaleoutSettings())
        self.so = self.rt.so
        self.state = self.rt.state
        self.redis_states = RedisJobStates(self.state)
        super().__init__(
            self.redis_states,
            CeleryRunner(self.rt),
            self.rt.store,
            self.rt.patterns,
            queue_max=settings.queue_max,
            max_pieces=settings.max_pieces,
        )
        self.s3_blobs: S3BlobStore = self.rt.store
        self._reaper: asyncio.Task[None] | None = None
        self._accepting = False
        self._suspects: dict[str, int] = {}
        metrics.add_gauges(self.gauges)
        use_cluster_metrics(metrics, self.rt.redis, self.so.redis_prefix)

    # -- lifecycle ----------------------------------------------------------------------

    async def start(self) -> None:
        self.redis_states.aredis = aioredis.Redis.from_url(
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
        if self.redis_states.aredis is not None:
            await self.redis_states.aredis.aclose()
        self.rt.redis.close()

    def accepting(self) -> bool:
        return self._accepting

    def readiness(self) -> dict[str, bool]:
        try:
            redis_ok = bool(self.rt.redis.ping())
        except redis.RedisError:
            redis_ok = False
        return {"accepting": self._accepting, "redis": redis_ok, "store": self.s3_blobs.reachable()}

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
            "cache_bytes": self.s3_blobs.total_bytes,
            "cache_evictions": int(values.get("evictions", 0)),
            "cache_corruptions": int(values.get("corruptions", 0)),
        }

    # -- reaper -------------------------------------------------------------------------

    def _broker_job_ids(self) -> set[bytes]:
        """Job ids with a task waiting in the queue or delivered and not yet acknowledged."""
        r = self.rt.redis
        found: set[bytes] = set()
        for item in r.lrange(self.so.queue, 0, -1):
            found.update(_JOB_ID.findall(_bytes(item)))
        for item in r.hvals("unacked"):  # kombu's Redis transport keeps delivered tasks here
            found.update(_JOB_ID.findall(_bytes(item)))
        return found

    async def _reap_forever(self) -> None:
        while True:
            await asyncio.sleep(self.so.reaper_interval_s)
            try:
                await asyncio.to_thread(self.reap_once)
            except (redis.RedisError, Unavailable, OperationalError) as exc:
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
        jobs: dict[str, Job] = {j.id: j for j in self.state.active_jobs()}
        for job_id in ids:
            job = jobs.get(job_id)
            if job is None or job.terminal:
                self.state.r.srem(self.state.keys.active, job_id)
                self._suspects.pop(job_id, None)
                continue
            if job.status == "running":
                requeued, changed = self.state.transact(
                    job_id, lambda j, owner, alive: core.retry(j) if j and j.status == "running" and not alive else None
                )
                if changed and requeued is not None:
                    event(
                        log,
                        "job requeued: its worker stopped renewing the lease",
                        logging.WARNING,
                        job_id=job_id,
                        attempts=requeued.attempts,
                    )
                    self._send_quietly(requeued)
                    done["requeued"] += 1
                continue
            if job_id.encode() in in_broker:
                self._suspects.pop(job_id, None)
                continue
            self._suspects[job_id] = self._suspects.get(job_id, 0) + 1
            if self._suspects[job_id] >= SUSPECT_PASSES:
                event(log, "job task missing from the broker; sent again", logging.WARNING, job_id=job_id)
                self._send_quietly(job)
                self._suspects.pop(job_id, None)
                done["resent"] += 1
        for gone in set(self._suspects) - set(ids):
            self._suspects.pop(gone, None)
        return done

    def _send_quietly(self, job: Job) -> None:
        with contextlib.suppress(Unavailable):
            self.runner.send(job)


def _bytes(value: bytes | str) -> bytes:
    return value if isinstance(value, bytes) else value.encode()


def _redact(url: str | None) -> str | None:
    return re.sub(r"//[^@/]*@", "//***@", url) if url else url
