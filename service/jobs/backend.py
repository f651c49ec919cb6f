"""The job backend the routes use, and how one is chosen.

Both backends are a ``core.JobCore`` (the job policy) on their own adapters: the embedded
default (``local.LocalBackend``: SQLite, a blob directory, a process pool) and the scale-out
one (``service.scaleout.backend.CeleryBackend``: Redis, S3, Celery), picked when
``FRACTURE_BROKER_URL`` is set. ``JobBackend`` is what the routes may call on either.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Protocol

from fracture.options import FractureOptions, SavedPattern

from .cache import Blob, BlobStore
from .core import Submission, Upload
from .model import Job
from .patterns import StoredPattern

if TYPE_CHECKING:
    from ..config import Settings
    from ..metrics import Metrics


class JobBackend(Protocol):
    #: the blocking methods below are called in a worker thread (``service.deps.call``)
    blocking_io: bool

    @property
    def blobs(self) -> BlobStore: ...

    async def start(self) -> None: ...
    async def stop(self) -> None: ...
    def readiness(self) -> dict[str, bool]: ...
    def accepting(self) -> bool: ...

    def submit(self, upload: Upload, job_id: str, options: dict[str, object]) -> Submission: ...
    def get(self, job_id: str) -> Job | None: ...
    def cancel(self, job_id: str) -> Job | None: ...
    def artifact(self, job: Job, name: str) -> Blob: ...
    def subscribe(self, job_id: str, idle_s: float | None = None) -> AsyncIterator[Job | None]: ...
    async def wait(self, job_id: str, timeout: float) -> Job | None: ...

    def save_pattern(self, pattern: SavedPattern) -> tuple[StoredPattern, bool]: ...
    def pattern(self, pattern_id: str) -> StoredPattern | None: ...
    def saved_patterns(self) -> list[StoredPattern]: ...
    def resolve_patterns(self, options: FractureOptions) -> FractureOptions: ...


def make_backend(settings: Settings, metrics: Metrics) -> JobBackend:
    if settings.broker_url:
        from ..scaleout.backend import CeleryBackend

        return CeleryBackend(settings, metrics)
    from .local import LocalBackend

    return LocalBackend(settings, metrics)
