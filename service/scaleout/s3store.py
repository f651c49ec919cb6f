"""The blob store of the scale-out mode: S3 (boto3) under a per-deployment prefix.

Objects are content-addressed (``<prefix>/blobs/ab/<sha256>``) and written only by a complete
upload (a single PUT or a completed multipart upload is what S3 makes visible), so a reader
never sees half an object; every read is still verified — size and sha256 — before anything
is served, and a bad object is deleted and reported missing (the job is then recomputed).

Each node keeps a bounded read-through copy of what it read or wrote (a ``LocalBlobStore``
under the data directory), so results are served from a verified local file.

The total size in the store is bounded with least-recently-used eviction kept in Redis: a
sorted set of last-access times, a hash of sizes and a byte counter, shared by all nodes.
Inputs of queued and running jobs are pinned.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, cast

import boto3
import redis
from botocore.config import Config
from botocore.exceptions import BotoCoreError, ClientError

from ..jobs.cache import CHUNK, Blob, LocalBlobStore
from ..jobs.errors import Unavailable
from ..logs import event
from . import stats

log = logging.getLogger("fracture.s3store")

REACHABLE_TTL_S = 2.0
RETRY_AFTER_S = 5

_ACCOUNT = """
redis.call('ZADD', KEYS[1], ARGV[3], ARGV[1])
if redis.call('HSETNX', KEYS[2], ARGV[1], ARGV[2]) == 1 then
  return redis.call('INCRBY', KEYS[3], ARGV[2])
end
return tonumber(redis.call('GET', KEYS[3]) or '0')
"""

_FORGET = """
local size = redis.call('HGET', KEYS[2], ARGV[1])
redis.call('ZREM', KEYS[1], ARGV[1])
if size then
  redis.call('HDEL', KEYS[2], ARGV[1])
  redis.call('DECRBY', KEYS[3], size)
end
return 0
"""


def unavailable(what: str, exc: Exception) -> Unavailable:
    return Unavailable(f"{what} is unreachable; retry later ({type(exc).__name__})", retry_after_s=RETRY_AFTER_S)


def _missing(exc: ClientError) -> bool:
    code = str(exc.response.get("Error", {}).get("Code", ""))
    return code in ("404", "NoSuchKey", "NotFound")


def make_s3_client(endpoint_url: str | None, region: str, timeout_s: float = 5.0) -> Any:
    config = Config(
        connect_timeout=timeout_s,
        read_timeout=max(30.0, timeout_s),
        retries={"max_attempts": 2, "mode": "standard"},
        s3={"addressing_style": "path"},  # MinIO and SeaweedFS serve path-style buckets
    )
    return boto3.client("s3", endpoint_url=endpoint_url, region_name=region, config=config)


class S3BlobStore:
    """``BlobStore`` on S3; ``redis_client`` keeps the shared LRU accounting."""

    def __init__(
        self,
        s3: Any,
        bucket: str,
        prefix: str,
        redis_client: redis.Redis,
        redis_prefix: str,
        local: LocalBlobStore,
        max_bytes: int,
        pinned: Callable[[], set[str]] = set,
    ) -> None:
        self.s3 = s3
        self.bucket = bucket
        self.prefix = prefix
        self.r = redis_client
        self.local = local
        self.max_bytes = max_bytes
        self._pinned = pinned
        p = self._redis_prefix = redis_prefix.rstrip(":")
        self._lru_keys = [f"{p}:lru", f"{p}:sizes", f"{p}:bytes"]
        self._evict_lock = f"{p}:lock:evict"
        self._account = redis_client.register_script(_ACCOUNT)
        self._forget = redis_client.register_script(_FORGET)
        self._reach_lock = threading.Lock()
        self._reach: tuple[float, bool] = (0.0, False)
        self.evictions = 0
        self.corruptions = 0

    def key_of(self, sha256: str) -> str:
        name = f"blobs/{sha256[:2]}/{sha256}"
        return f"{self.prefix}/{name}" if self.prefix else name

    # -- BlobStore -----------------------------------------------------------------------

    def new_temp(self) -> BinaryIO:
        return cast(BinaryIO, self.local.new_temp())

    def put_file(self, path: Path, sha256: str) -> Blob:
        """Upload ``path`` (hashing to ``sha256``) unless the store has it; then keep it locally."""
        self.local.path_of(sha256)  # validates the name
        size = path.stat().st_size
        key = self.key_of(sha256)
        try:
            if not self._has(key, size):
                self.s3.upload_file(str(path), self.bucket, key, ExtraArgs={"Metadata": {"sha256": sha256}})
        except (BotoCoreError, ClientError) as exc:
            raise unavailable("the object store", exc) from exc
        self._note(sha256, size)
        return self.local.put_file(path, sha256)

    def put_bytes(self, data: bytes) -> Blob:
        sha = hashlib.sha256(data).hexdigest()
        with self.new_temp() as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        return self.put_file(Path(f.name), sha)

    def get(self, sha256: str) -> Blob | None:
        """The verified blob (a local copy), or None when the store does not have it intact."""
        blob = self.local.get(sha256)
        if blob is not None:
            self._touch(sha256)
            return blob
        key = self.key_of(sha256)
        try:
            obj = self.s3.get_object(Bucket=self.bucket, Key=key)
        except ClientError as exc:
            if _missing(exc):
                self._drop_accounting(sha256)
                return None
            raise unavailable("the object store", exc) from exc
        except BotoCoreError as exc:
            raise unavailable("the object store", exc) from exc
        expected = int(obj.get("ContentLength", -1))
        h = hashlib.sha256()
        size = 0
        with self.new_temp() as f:
            try:
                for chunk in obj["Body"].iter_chunks(CHUNK):
                    h.update(chunk)
                    size += len(chunk)
                    f.write(chunk)
            except (BotoCoreError, ClientError, OSError) as exc:
                Path(f.name).unlink(missing_ok=True)
                raise unavailable("the object store", exc) from exc
            f.flush()
            os.fsync(f.fileno())
        tmp = Path(f.name)
        if h.hexdigest() != sha256 or (expected >= 0 and size != expected):
            tmp.unlink(missing_ok=True)
            self.corruptions += 1
            self._count("corruptions")
            event(
                log,
                "store blob corrupted or truncated, discarded",
                logging.WARNING,
                blob=sha256,
                size=size,
                expected=expected,
            )
            self.discard(sha256)
            return None
        self._touch(sha256)
        return self.local.put_file(tmp, sha256)

    def has(self, sha256: str) -> bool:
        """Whether the store (or this node's copy) has the blob; cheap: no download, no hashing."""
        if self.local.path_of(sha256).exists():
            return True
        try:
            return self._has(self.key_of(sha256), None)
        except (BotoCoreError, ClientError) as exc:
            raise unavailable("the object store", exc) from exc

    def discard(self, sha256: str) -> None:
        self.local.discard(sha256)
        try:
            self.s3.delete_object(Bucket=self.bucket, Key=self.key_of(sha256))
        except (BotoCoreError, ClientError) as exc:
            raise unavailable("the object store", exc) from exc
        self._drop_accounting(sha256)

    def reachable(self) -> bool:
        """``HeadBucket`` answered (cached for a moment: readiness probes come often)."""
        with self._reach_lock:
            at, ok = self._reach
            if time.monotonic() - at < REACHABLE_TTL_S:
                return ok
        try:
            self.s3.head_bucket(Bucket=self.bucket)
            ok = True
        except (BotoCoreError, ClientError):
            ok = False
        with self._reach_lock:
            self._reach = (time.monotonic(), ok)
        return ok

    # -- accounting and eviction ---------------------------------------------------------

    @property
    def total_bytes(self) -> int:
        try:
            return int(self.r.get(self._lru_keys[2]) or 0)
        except redis.RedisError:
            return 0

    def _has(self, key: str, size: int | None) -> bool:
        try:
            head = self.s3.head_object(Bucket=self.bucket, Key=key)
        except ClientError as exc:
            if _missing(exc):
                return False
            raise
        return size is None or int(head.get("ContentLength", -1)) == size

    def _note(self, sha256: str, size: int) -> None:
        try:
            total = int(self._account(keys=self._lru_keys, args=[sha256, size, time.time()]))
        except redis.RedisError as exc:  # the object is stored; only the bookkeeping lags
            event(log, "cache accounting failed", logging.WARNING, blob=sha256, error=str(exc))
            return
        if total > self.max_bytes:
            self.evict(keep={sha256})

    def _count(self, field: str) -> None:
        """Cluster-wide counters (``stats``); ``self.evictions`` etc. are this process's."""
        with contextlib.suppress(redis.RedisError):
            stats.count(self.r, self._redis_prefix, field)

    def _touch(self, sha256: str) -> None:
        with contextlib.suppress(redis.RedisError):
            self.r.zadd(self._lru_keys[0], {sha256: time.time()}, xx=True)

    def _drop_accounting(self, sha256: str) -> None:
        with contextlib.suppress(redis.RedisError):
            self._forget(keys=self._lru_keys, args=[sha256])

    def evict(self, keep: set[str] = frozenset()) -> int:  # type: ignore[assignment]
        """Delete least-recently-used unpinned blobs until the total fits; how many went."""
        if not self.r.set(self._evict_lock, "1", nx=True, px=60_000):
            return 0  # another node is evicting
        gone = 0
        try:
            pinned = self._pinned() | set(keep)
            start = 0
            while self.total_bytes > self.max_bytes:
                batch = self.r.zrange(self._lru_keys[0], start, start + 49)
                if not batch:
                    break
                for raw in batch:
                    sha = raw.decode() if isinstance(raw, bytes) else str(raw)
                    if self.total_bytes <= self.max_bytes:
                        break
                    if sha in pinned:
                        start += 1
                        continue
                    self.discard(sha)
                    gone += 1
                    self.evictions += 1
                    self._count("evictions")
                    event(log, "store blob evicted", blob=sha)
        finally:
            self.r.delete(self._evict_lock)
        return gone
