"""Saved fracture patterns in scale-out mode, readable by every API replica and worker.

The object store holds each pattern (``<prefix>/patterns/<id>.json``): the durable copy, as
inputs and results are. Redis holds the index, ``<p>:patterns``: id → the pattern, when it was
saved and a save number, so listing and resolving a name need no object reads. A Redis that
lost its data (it keeps none without persistence) is re-indexed from the store on first use.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import redis
from botocore.exceptions import BotoCoreError, ClientError

from fracture.options import SavedPattern

from ..jobs.model import utc_now
from ..jobs.patterns import StoredPattern
from ..logs import event
from .s3store import unavailable

log = logging.getLogger("fracture.scaleout.patterns")


class S3PatternStore:
    """``service.jobs.patterns.PatternStore`` on the object store, indexed in Redis."""

    def __init__(self, s3: Any, bucket: str, prefix: str, client: redis.Redis, redis_prefix: str) -> None:
        self.s3 = s3
        self.bucket = bucket
        self.prefix = prefix
        self.r = client
        p = redis_prefix.rstrip(":")
        self.index_key = f"{p}:patterns"
        self.seq_key = f"{p}:patterns:seq"

    def key_of(self, pattern_id: str) -> str:
        name = f"patterns/{pattern_id}.json"
        return f"{self.prefix}/{name}" if self.prefix else name

    def save(self, pattern: SavedPattern) -> tuple[StoredPattern, bool]:
        stored = StoredPattern(pattern.id, pattern, utc_now())
        body = pattern.model_dump_json()
        try:
            # the store first: an index entry always has its durable copy
            self.s3.put_object(
                Bucket=self.bucket,
                Key=self.key_of(stored.id),
                Body=body.encode(),
                Metadata={"saved-at": stored.saved_at},
            )
        except (BotoCoreError, ClientError) as exc:
            raise unavailable("the object store", exc) from exc
        try:
            seq = int(self.r.incr(self.seq_key))
            entry = json.dumps({"pattern": body, "saved_at": stored.saved_at, "seq": seq})
            created = bool(self.r.hset(self.index_key, stored.id, entry))
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc
        return stored, created

    def get(self, pattern_id: str) -> StoredPattern | None:
        try:
            raw = self.r.hget(self.index_key, pattern_id)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc
        if raw is not None:
            return _stored(pattern_id, raw)
        return self._from_store(pattern_id)

    def all(self) -> list[StoredPattern]:
        try:
            entries = self.r.hgetall(self.index_key)
            if not entries:
                self._reindex()
                entries = self.r.hgetall(self.index_key)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc
        ranked = sorted(((json.loads(raw)["seq"], _text(pid), raw) for pid, raw in entries.items()), reverse=True)
        return [_stored(pid, raw) for _, pid, raw in ranked]

    def _from_store(self, pattern_id: str) -> StoredPattern | None:
        """A pattern the index lacks (Redis lost it), read from its durable copy and indexed again."""
        try:
            obj = self.s3.get_object(Bucket=self.bucket, Key=self.key_of(pattern_id))
            body = obj["Body"].read().decode()
        except ClientError as exc:
            if str(exc.response.get("Error", {}).get("Code", "")) in ("404", "NoSuchKey", "NotFound"):
                return None
            raise unavailable("the object store", exc) from exc
        except BotoCoreError as exc:
            raise unavailable("the object store", exc) from exc
        pattern = SavedPattern.model_validate_json(body)
        if pattern.id != pattern_id:  # a damaged copy: not that pattern
            event(log, "saved pattern damaged in the store", logging.WARNING, pattern_id=pattern_id)
            return None
        saved_at = obj.get("Metadata", {}).get("saved-at") or obj["LastModified"].strftime("%Y-%m-%dT%H:%M:%S.000Z")
        stored = StoredPattern(pattern_id, pattern, saved_at)
        try:
            entry = json.dumps({"pattern": body, "saved_at": stored.saved_at, "seq": 0})
            self.r.hsetnx(self.index_key, pattern_id, entry)
        except redis.RedisError as exc:
            raise unavailable("Redis", exc) from exc
        return stored

    def _reindex(self) -> None:
        prefix = self.key_of("")
        try:
            pages = self.s3.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=prefix)
            keys = [obj["Key"] for page in pages for obj in page.get("Contents", [])]
        except (BotoCoreError, ClientError) as exc:
            raise unavailable("the object store", exc) from exc
        for key in keys:
            self._from_store(key[len(prefix) :].removesuffix(".json"))


def _text(value: bytes | str) -> str:
    return value.decode() if isinstance(value, bytes) else value


def _stored(pattern_id: bytes | str, raw: bytes | str) -> StoredPattern:
    entry = json.loads(raw)
    return StoredPattern(_text(pattern_id), SavedPattern.model_validate_json(entry["pattern"]), entry["saved_at"])
