"""The job record every backend keeps, and the helpers that build one."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

Status = Literal["queued", "running", "succeeded", "failed", "cancelled"]
TERMINAL: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})
ARTIFACTS = ("zip", "manifest", "preview", "scene")


def utc_now() -> str:
    """An RFC 3339 UTC timestamp with milliseconds, e.g. ``2025-01-31T12:00:00.123Z``."""
    now = time.time()
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now)) + f".{int(now * 1000) % 1000:03d}Z"


def job_id_for(upload_sha: hashlib._Hash, canonical_options: str, engine_version: str) -> str:
    """sha256(upload bytes ‖ 0x00 ‖ canonical options JSON ‖ 0x00 ‖ engine version).

    ``upload_sha`` is the running hash of the upload, which is copied, not consumed.
    """
    h = upload_sha.copy()
    h.update(b"\x00" + canonical_options.encode() + b"\x00" + engine_version.encode())
    return h.hexdigest()


@dataclass(frozen=True)
class JobInput:
    sha256: str
    bytes: int
    format: str
    filename: str | None = None


@dataclass(frozen=True)
class JobError:
    """What went wrong: a problem ``code``, a human message and the counts behind it."""

    code: str
    message: str
    details: dict[str, Any] = field(default_factory=dict)


def timeout_error(timeout_s: float) -> JobError:
    """A job stopped at its time limit, in the same words in both backends."""
    return JobError(
        "job-timeout", f"the job ran past its time limit of {timeout_s:g} s and was stopped", {"timeout_s": timeout_s}
    )


@dataclass(frozen=True)
class JobResult:
    """Summary of a finished job; ``blobs`` maps artifact name → sha256 in the blob store."""

    pieces: int
    bytes: int
    triangles: int
    volume: float | None
    blobs: dict[str, str]

    @property
    def etag(self) -> str:
        return f'"{self.blobs["zip"]}"'


@dataclass(frozen=True)
class Job:
    id: str
    status: Status
    options: dict[str, Any]
    input: JobInput
    created_at: str
    progress: float = 0.0
    stage: str | None = None
    started_at: str | None = None
    finished_at: str | None = None
    error: JobError | None = None
    result: JobResult | None = None
    attempts: int = 0

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    def evolve(self, **changes: Any) -> Job:
        return replace(self, **changes)
