"""Job records in Redis, shared by every API replica and worker.

One JSON document per job (``<p>:job:<id>``) is the truth; every change is a
compare-and-set (``WATCH``/``MULTI``), so two replicas submitting the same content agree on
one job and a stale worker cannot overwrite a newer attempt. A running job also has an owner
token (``<p>:owner:<id>``) and a lease with a TTL (``<p>:lease:<id>``) that the worker's
heartbeat renews: a job whose lease ran out lost its worker and is requeued by the reaper.
Each change is one of ``service.jobs.core``'s transitions, published whole on ``<p>:ev:<id>``
for the subscribers of every replica, and counted in ``<p>:stats`` in the same transaction
(records by status, jobs started and finished: the cluster-wide metrics of ``stats``).
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from typing import Any

import redis

from ..jobs import core
from ..jobs.model import Job, JobError, JobResult, job_from_record, job_to_record
from .stats import stats_key

#: a compare-and-set decision: ``decide(job, owner, lease_alive)`` → the new record, or None to leave it
Decide = Callable[[Job | None, str | None, bool], Job | None]


def job_to_json(job: Job) -> str:
    return json.dumps(job_to_record(job), separators=(",", ":"), sort_keys=True)


def job_from_json(text: str | bytes) -> Job:
    return job_from_record(json.loads(text))


class Keys:
    def __init__(self, prefix: str) -> None:
        self.p = prefix.rstrip(":")

    def job(self, job_id: str) -> str:
        return f"{self.p}:job:{job_id}"

    def owner(self, job_id: str) -> str:
        return f"{self.p}:owner:{job_id}"

    def lease(self, job_id: str) -> str:
        return f"{self.p}:lease:{job_id}"

    def events(self, job_id: str) -> str:
        return f"{self.p}:ev:{job_id}"

    @property
    def active(self) -> str:
        return f"{self.p}:active"

    @property
    def suspects(self) -> str:
        return f"{self.p}:suspects"

    def lock(self, name: str) -> str:
        return f"{self.p}:lock:{name}"

    def delivery(self, task_id: str) -> str:
        """The owner token a Celery delivery (task id) took, for its worker's parent process."""
        return f"{self.p}:delivery:{task_id}"

    @property
    def stats(self) -> str:
        return stats_key(self.p)


def new_token() -> str:
    return uuid.uuid4().hex


_CREATE = """
if redis.call('SET', KEYS[1], ARGV[1], 'NX') then
  redis.call('SADD', KEYS[2], ARGV[2])
  redis.call('HINCRBY', KEYS[4], 'jobs:queued', 1)
  redis.call('PUBLISH', KEYS[3], ARGV[1])
  return 1
end
return 0
"""


class JobState:
    """Reads and compare-and-set writes of job records (sync client; callers handle RedisError)."""

    def __init__(self, client: redis.Redis, prefix: str, lease_s: float) -> None:
        self.r = client
        self.keys = Keys(prefix)
        self.lease_ms = max(1, int(lease_s * 1000))
        self._create = client.register_script(_CREATE)

    def get(self, job_id: str) -> Job | None:
        raw = self.r.get(self.keys.job(job_id))
        return job_from_json(raw) if raw is not None else None

    def create(self, job: Job) -> bool:
        """Store a new job unless one with its id exists (``SET NX``: one winner across replicas)."""
        k = self.keys
        created = self._create(
            keys=[k.job(job.id), k.active, k.events(job.id), k.stats], args=[job_to_json(job), job.id]
        )
        return bool(created)

    def transact(self, job_id: str, decide: Decide, take_lease_as: str | None = None) -> tuple[Job | None, bool]:
        """Apply ``decide(job, owner, lease_alive)`` atomically; the stored job afterwards, and
        whether it changed. ``decide`` may run several times (another writer changed the job
        meanwhile). A job that is not running has no owner and no lease; a running job's owner
        and lease are ``take_lease_as``'s when given (a worker's claim), else left as they are.
        """
        k = self.keys
        with self.r.pipeline(transaction=True) as pipe:
            while True:
                try:
                    pipe.watch(k.job(job_id), k.owner(job_id), k.lease(job_id))
                    raw = pipe.get(k.job(job_id))
                    owner_raw = pipe.get(k.owner(job_id))
                    alive = bool(pipe.exists(k.lease(job_id)))
                    job = job_from_json(raw) if raw is not None else None
                    owner = owner_raw.decode() if isinstance(owner_raw, bytes) else owner_raw
                    new = decide(job, owner, alive)
                    if new is None:
                        pipe.unwatch()
                        return job, False
                    record = job_to_json(new)
                    pipe.multi()
                    pipe.set(k.job(job_id), record)
                    if new.status != "running":
                        pipe.delete(k.owner(job_id), k.lease(job_id))
                    elif take_lease_as is not None:
                        pipe.set(k.owner(job_id), take_lease_as)
                        pipe.set(k.lease(job_id), take_lease_as, px=self.lease_ms)
                    if new.terminal:
                        pipe.srem(k.active, job_id)
                    else:
                        pipe.sadd(k.active, job_id)
                    _count_change(pipe, k.stats, job, new)
                    # the whole record: every replica's subscribers get each change, in revision order
                    pipe.publish(k.events(job_id), record)
                    pipe.execute()
                    return new, True
                except redis.WatchError:
                    continue

    def update(self, job_id: str, change: core.Change) -> tuple[Job | None, bool]:
        """``change`` (a ``core`` transition) applied to the job, whoever owns it."""
        return self.transact(job_id, lambda job, owner, alive: change(job) if job is not None else None)

    # -- worker side ---------------------------------------------------------------------

    def claim(self, job_id: str, token: str, max_attempts: int) -> tuple[str, Job | None]:
        """Take the job for this delivery: ``("run", job)``, ``("exhausted", job)`` or ``("skip", job)``.

        Skipped: unknown, finished, or running under a live lease (the reaper requeues it
        if that worker dies, so acknowledging this duplicate delivery loses nothing).
        """

        def decide(job: Job | None, owner: str | None, alive: bool) -> Job | None:
            if job is None or (job.status == "running" and alive):
                return None
            return core.claimed(job, max_attempts)

        job, changed = self.transact(job_id, decide, take_lease_as=token)
        if not changed or job is None:
            return "skip", job
        return ("run" if job.status == "running" else "exhausted"), job

    def renew(self, job_id: str, token: str) -> bool:
        """Extend our lease; False when the job is no longer ours (cancelled, requeued, finished)."""
        k = self.keys
        with self.r.pipeline(transaction=True) as pipe:
            try:
                pipe.watch(k.owner(job_id))
                owner = pipe.get(k.owner(job_id))
                if (owner.decode() if isinstance(owner, bytes) else owner) != token:
                    pipe.unwatch()
                    return False
                pipe.multi()
                pipe.set(k.lease(job_id), token, px=self.lease_ms)
                pipe.execute()
                return True
            except redis.WatchError:
                return False

    def progress(self, job_id: str, token: str, stage: str, progress: float) -> bool:
        """Record progress of our attempt; False when the job is no longer ours."""
        ours = True

        def decide(job: Job | None, owner: str | None, alive: bool) -> Job | None:
            nonlocal ours
            ours = job is not None and job.status == "running" and owner == token
            return core.progressed(job, stage, progress) if ours and job is not None else None

        self.transact(job_id, decide)
        return ours

    def succeed(self, job_id: str, result: JobResult) -> Job | None:
        """A complete, stored result ends the job unless it was cancelled or already ended.

        Not tied to the owner: the engine is deterministic, so a late attempt's result is as
        good as the newest one's.
        """
        job, _ = self.transact(job_id, lambda job, owner, alive: core.succeeded(job, result) if job else None)
        return job

    def fail(self, job_id: str, token: str, error: JobError) -> Job | None:
        """Our attempt failed; ignored when the job is no longer ours."""

        def decide(job: Job | None, owner: str | None, alive: bool) -> Job | None:
            return core.failed(job, error) if job is not None and owner == token else None

        job, _ = self.transact(job_id, decide)
        return job

    def delete(self, job_id: str) -> None:
        k = self.keys
        with self.r.pipeline(transaction=True) as pipe:
            while True:
                try:
                    pipe.watch(k.job(job_id))
                    raw = pipe.get(k.job(job_id))
                    pipe.multi()
                    pipe.delete(k.job(job_id), k.owner(job_id), k.lease(job_id))
                    pipe.srem(k.active, job_id)
                    if raw is not None:
                        pipe.hincrby(k.stats, f"jobs:{job_from_json(raw).status}", -1)
                    pipe.execute()
                    return
                except redis.WatchError:
                    continue

    def fail_delivery(self, job_id: str, task_id: str, error: JobError) -> Job | None:
        """Fail the attempt a delivery started, if it is still the job's current one.

        For the worker's parent process when Celery's hard time limit killed the pool process
        running ``task_id``: the child recorded its owner token under the task id at claim time.
        """
        raw = self.r.get(self.keys.delivery(task_id))
        if raw is None:
            return None
        token = raw.decode() if isinstance(raw, bytes) else str(raw)
        return self.fail(job_id, token, error)

    def active_ids(self) -> list[str]:
        return sorted(m.decode() if isinstance(m, bytes) else str(m) for m in self.r.smembers(self.keys.active))

    def active_jobs(self) -> list[Job]:
        ids = self.active_ids()
        if not ids:
            return []
        raws = self.r.mget([self.keys.job(i) for i in ids])
        return [job_from_json(raw) for raw in raws if raw is not None]

    def lock(self, name: str, ttl_s: float) -> bool:
        """A best-effort mutex across processes (``SET NX PX``), released by expiry."""
        return bool(self.r.set(self.keys.lock(name), "1", nx=True, px=max(1, int(ttl_s * 1000))))


def _count_change(pipe: Any, key: str, old: Job | None, new: Job) -> None:
    """The ``<p>:stats`` updates for one record change (queued inside the transaction)."""
    if old is not None and old.status == new.status:
        return
    if old is not None:
        pipe.hincrby(key, f"jobs:{old.status}", -1)
    pipe.hincrby(key, f"jobs:{new.status}", 1)
    if new.status == "running":
        pipe.hincrby(key, "started", 1)
    if new.terminal:
        pipe.hincrby(key, f"finished:{new.status}:{new.error.code if new.error else ''}", 1)
