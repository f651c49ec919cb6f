"""The worker protocol: the task a worker runs and what it reports, as typed, versioned messages.

Both ways of running tasks speak it: the embedded pool sends a ``FractureTask`` down a pipe and
reads the worker's messages back (``pool``, ``worker``); a Celery worker builds the same task
from the job record and reads the same outcome (``service.scaleout.worker``). On the wire a
message is a plain dict, ``{"v": PROTOCOL_VERSION, "kind": ..., ...}``, made and read only by
``encode`` and ``decode`` here, so the two ends cannot disagree about a field's place.

    FractureTask    → worker     the job to run
    WorkerReady     ← worker     the engine is imported; jobs can come
    ProgressReport  ← worker     stage and overall progress (throttled)
    TaskSucceeded   ← worker     the artifacts written and the result summary
    TaskFailed      ← worker     the job error; ``restart`` asks for a fresh process
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from .model import JobError, JobResult

PROTOCOL_VERSION = 2


class ProtocolError(ValueError):
    """A message this side cannot read (another version, or not a message at all)."""


@dataclass(frozen=True)
class FractureTask:
    job_id: str
    #: the input blob on this machine's disk
    input_path: str
    #: the job's canonical options (saved patterns named by id)
    options: dict[str, Any]
    #: where the worker writes the artifacts for its caller to store
    out_dir: str
    #: the engine's ``fracture.Limits`` for this job, by field (the service's settings)
    limits: dict[str, Any]
    #: the saved patterns the options name: id → ``SavedPattern`` JSON
    patterns: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class WorkerReady:
    pid: int


@dataclass(frozen=True)
class ProgressReport:
    job_id: str
    stage: str
    #: overall progress 0..1 (the stages share it evenly)
    progress: float


@dataclass(frozen=True)
class Artifact:
    path: str
    sha256: str
    size: int


@dataclass(frozen=True)
class ResultSummary:
    pieces: int
    bytes: int
    triangles: int
    volume: float | None


@dataclass(frozen=True)
class TaskSucceeded:
    job_id: str
    #: artifact name (``model.ARTIFACTS``) → the file written
    artifacts: dict[str, Artifact]
    summary: ResultSummary
    #: seconds per engine stage
    stages: dict[str, float] = field(default_factory=dict)

    def job_result(self) -> JobResult:
        """The job's result once the artifacts are stored under their sha256 (the one place a
        ``JobResult`` is made)."""
        s = self.summary
        blobs = {name: artifact.sha256 for name, artifact in self.artifacts.items()}
        return JobResult(pieces=s.pieces, bytes=s.bytes, triangles=s.triangles, volume=s.volume, blobs=blobs)


@dataclass(frozen=True)
class TaskFailed:
    job_id: str
    error: JobError
    stages: dict[str, float] = field(default_factory=dict)
    #: the worker exits after this message (after running out of memory a fresh process is safer)
    restart: bool = False


Message = FractureTask | WorkerReady | ProgressReport | TaskSucceeded | TaskFailed
TaskOutcome = TaskSucceeded | TaskFailed

_KINDS: dict[str, type[Message]] = {
    "task": FractureTask,
    "ready": WorkerReady,
    "progress": ProgressReport,
    "succeeded": TaskSucceeded,
    "failed": TaskFailed,
}
_KIND_OF = {cls: kind for kind, cls in _KINDS.items()}


def encode(message: Message) -> dict[str, Any]:
    return {"v": PROTOCOL_VERSION, "kind": _KIND_OF[type(message)], **asdict(message)}


def decode(data: object) -> Message:
    if not isinstance(data, dict) or data.get("v") != PROTOCOL_VERSION or data.get("kind") not in _KINDS:
        shown = {k: data[k] for k in ("v", "kind") if k in data} if isinstance(data, dict) else type(data).__name__
        raise ProtocolError(f"not a version {PROTOCOL_VERSION} worker message: {shown}")
    body = {k: v for k, v in data.items() if k not in ("v", "kind")}
    kind = data["kind"]
    try:
        if kind == "succeeded":
            body["artifacts"] = {name: Artifact(**a) for name, a in body["artifacts"].items()}
            body["summary"] = ResultSummary(**body["summary"])
        elif kind == "failed":
            body["error"] = JobError(**body["error"])
        return _KINDS[kind](**body)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ProtocolError(f"malformed {kind} message: {exc}") from None
