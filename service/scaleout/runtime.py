"""The connections one scale-out process holds: Redis, job state, the S3 store, saved patterns, Celery."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import redis
from celery import Celery

from ..config import Settings
from ..jobs.cache import LocalBlobStore
from .celery_app import make_celery
from .patterns import S3PatternStore
from .s3store import S3BlobStore, make_s3_client
from .settings import ScaleoutSettings, parse_store_url
from .state import JobState


@dataclass
class Runtime:
    settings: Settings
    so: ScaleoutSettings
    redis: redis.Redis
    state: JobState
    store: S3BlobStore
    patterns: S3PatternStore
    celery: Celery

    def pinned_inputs(self) -> set[str]:
        """Inputs of queued and running jobs: never evicted."""
        return {job.input.sha256 for job in self.state.active_jobs()}


def redis_client(settings: Settings, so: ScaleoutSettings, **options: Any) -> redis.Redis:
    """A Redis client on the broker URL with the configured timeouts (``options`` go to redis-py)."""
    return redis.Redis.from_url(
        settings.broker_url or "",
        socket_timeout=so.redis_timeout_s,
        socket_connect_timeout=so.redis_timeout_s,
        **options,
    )


def build_runtime(settings: Settings, so: ScaleoutSettings | None = None, cache_dir: Path | None = None) -> Runtime:
    """``cache_dir``: this process's own copy of store blobs (default ``<data dir>/store-cache``)."""
    so = so or ScaleoutSettings()
    if not settings.broker_url or not settings.store_url:
        raise ValueError("scale-out mode needs FRACTURE_BROKER_URL and FRACTURE_STORE_URL")
    bucket, prefix = parse_store_url(settings.store_url)
    client = redis_client(settings, so, health_check_interval=10, retry_on_timeout=False)
    state = JobState(client, so.redis_prefix, so.lease_s)
    local = LocalBlobStore(cache_dir or settings.data_dir / "store-cache", so.local_cache_max_bytes)
    s3 = make_s3_client(so.s3_endpoint_url, so.s3_region, so.redis_timeout_s + 3)
    patterns = S3PatternStore(s3, bucket, prefix, client, so.redis_prefix)
    runtime = Runtime(settings, so, client, state, None, patterns, make_celery(settings, so))  # type: ignore[arg-type]
    runtime.store = S3BlobStore(
        s3, bucket, prefix, client, so.redis_prefix, local, settings.cache_max_bytes, pinned=runtime.pinned_inputs
    )
    return runtime
