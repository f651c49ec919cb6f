"""The job layer's own errors: what went wrong, in its words, with no HTTP in sight.

Both backends and the Celery workers raise these; ``service.problems`` maps them to problem
responses in one place (by ``code``, through ``STATUS_BY_CODE``), so a worker process never
imports the web stack. A failed *job* is not an exception: it is a ``model.JobError`` in the
job's record. Bad options (an unknown saved pattern, say) are the engine's ``OptionsError``.

    JobLayerError
    ├── QueueFull          too many jobs waiting; retry later            (queue-full)
    ├── Unavailable        Redis, the object store or the broker is away (service-unavailable)
    ├── UnknownArtifact    the job has no such file, or can never have it again (not-found)
    ├── ResultRecomputing  the stored result was lost; it is being made again (not-ready)
    └── UnknownPattern     no saved pattern with that id                 (not-found)
"""

from __future__ import annotations

from typing import Any


class JobLayerError(Exception):
    """Base class; ``code`` is the problem code, ``retry_after_s`` a hint for the client."""

    code = "internal-error"

    def __init__(self, message: str, *, retry_after_s: float | None = None, **details: Any) -> None:
        super().__init__(message)
        self.message = message
        self.retry_after_s = retry_after_s
        self.details = details


class QueueFull(JobLayerError):
    code = "queue-full"


class Unavailable(JobLayerError):
    """A backing service cannot be reached; nothing was lost, the same call works once it is back."""

    code = "service-unavailable"


class UnknownArtifact(JobLayerError):
    code = "not-found"


class ResultRecomputing(JobLayerError):
    code = "not-ready"


class UnknownPattern(JobLayerError):
    code = "not-found"
