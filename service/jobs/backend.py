"""The job backend interface the routes use, and how one is chosen.

The embedded backend (``local.LocalBackend``: SQLite + blob directory + process pool) is the
default. A scale-out backend (Celery on Redis, blobs in S3; issue 6) implements the same
``JobBackend`` and is picked when ``FRACTURE_BROKER_URL`` is set.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from starlette.concurrency import run_in_threadpool

from .cache import Blob, BlobStore
from .model import Job

if TYPE_CHECKING:
    from ..config import Settings
    from ..metrics import Metrics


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
    outcome: str


class JobBackend(Protocol):
    @property
    def blobs(self) -> BlobStore: ...

    async def start(self) -> None: ...
    async def stop(self) -> None: ...

    def submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission:
        """Queue ``job_id`` unless it is known; never runs the same id twice at once."""
        ...

    def get(self, job_id: str) -> Job | None: ...
    def cancel(self, job_id: str) -> Job | None: ...
    def subscribe(self, job_id: str, idle_s: float | None = None) -> AsyncIterator[Job | None]:
        """The job now, then each change, ending after a terminal status; None after ``idle_s``
        without a change (a heartbeat)."""
        ...

    async def wait(self, job_id: str, timeout: float) -> Job | None: ...

    def artifact(self, job: Job, name: str) -> Blob | None:
        """The verified blob of a finished job's artifact; None when it is being recomputed.

        Raises ``LookupError`` when the job cannot produce it (no such artifact, or the
        result and the input are both gone).
        """
        ...

    def readiness(self) -> dict[str, bool]: ...
    def accepting(self) -> bool: ...


T = TypeVar("T")


async def call(backend: object, fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` for a route: in a worker thread when the backend's calls block on the network
    (``blocking_io = True``, as the scale-out backend's do: Redis and S3), else right here."""
    if getattr(backend, "blocking_io", False):
        return await run_in_threadpool(fn, *args)
    return fn(*args)


def make_backend(settings: Settings, metrics: Metrics) -> JobBackend:
    if settings.broker_url:
        from ..scaleout.backend import CeleryBackend  # issue 6: Celery + Redis + S3

        return CeleryBackend(settings, metrics)
    from .local import LocalBackend

    return LocalBackend(settings, metrics)
