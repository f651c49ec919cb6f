"""The job record every backend keeps, and its one serializer (``job_to_record`` / ``job_from_record``).

How a record changes (the job policy) is ``core``; where it is kept, the backends' business.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

from fracture.errors import FractureError, InputError

Status = Literal["queued", "running", "succeeded", "failed", "cancelled"]
TERMINAL: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})
ARTIFACTS = ("zip", "manifest", "preview", "scene")


def _codes(cls: type[FractureError]) -> set[str]:
    return {cls.code}.union(*(_codes(sub) for sub in cls.__subclasses__()))


#: job error codes caused by the input (the engine's InputError family): a resubmission gives
#: the same answer, so it is not rerun
INPUT_ERROR_CODES = frozenset(_codes(InputError))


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

    @property
    def caused_by_input(self) -> bool:
        """The same input and options would fail the same way: the failure is worth remembering."""
        return self.code in INPUT_ERROR_CODES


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
    #: bumped by every change, in the same atomic step (``core``): a subscriber drops any update
    #: that is not newer than what it has, however late the update arrives
    revision: int = 0

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    def evolve(self, **changes: Any) -> Job:
        return replace(self, **changes)


def job_to_record(job: Job) -> dict[str, Any]:
    """The job as plain JSON-ready data (the Redis document; the SQLite columns)."""
    return asdict(job)


def job_from_record(record: dict[str, Any]) -> Job:
    """The inverse of ``job_to_record``; a record written before ``revision`` existed reads as 0."""
    data = dict(record)
    data["input"] = JobInput(**data["input"])
    data["error"] = JobError(**data["error"]) if data.get("error") else None
    data["result"] = JobResult(**data["result"]) if data.get("result") else None
    data["revision"] = int(data.get("revision") or 0)
    return Job(**data)
