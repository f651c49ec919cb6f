"""Response models (they document the API) and the job resource built from a ``Job``."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from .jobs.model import Job
from .problems import problem_dict


class JobInputOut(BaseModel):
    filename: str | None = Field(description="the client's file name, for display only")
    bytes: int
    format: str = Field(examples=["glb"])


class JobResultOut(BaseModel):
    pieces: int
    bytes: int = Field(description="size of the result zip")
    etag: str = Field(description="the result zip's ETag: its quoted sha256")
    triangles: int
    volume: float | None


class JobLinks(BaseModel):
    self: str
    result: str
    manifest: str
    preview: str
    scene: str
    events: str


class JobResource(BaseModel):
    id: str = Field(description="sha256 of the upload, the canonical options JSON and the engine version")
    status: Literal["queued", "running", "succeeded", "failed", "cancelled"]
    progress: float = Field(ge=0, le=1)
    stage: str | None
    created_at: str
    started_at: str | None
    finished_at: str | None
    options: dict[str, Any] = Field(description="the canonical options the job runs with")
    input: JobInputOut
    error: dict[str, Any] | None = Field(description="a problem object (see the Problem schema)")
    result: JobResultOut | None
    links: JobLinks


class PatternOut(BaseModel):
    name: str
    description: str
    sites: int
    extent: list[float]


class PatternList(BaseModel):
    patterns: list[PatternOut]


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    engine_version: str


class Readiness(BaseModel):
    status: Literal["ready", "not-ready"]
    checks: dict[str, bool]


def job_resource(job: Job) -> dict[str, Any]:
    base = f"/v1/fractures/{job.id}"
    error = None
    if job.error is not None:
        error = problem_dict(job.error.code, job.error.message, job.error.details)
    result = None
    if job.result is not None and job.status == "succeeded":
        r = job.result
        result = {
            "pieces": r.pieces,
            "bytes": r.bytes,
            "etag": r.etag,
            "triangles": r.triangles,
            "volume": r.volume,
        }
    return {
        "id": job.id,
        "status": job.status,
        "progress": round(job.progress, 4),
        "stage": job.stage,
        "created_at": job.created_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
        "options": job.options,
        "input": {"filename": job.input.filename, "bytes": job.input.bytes, "format": job.input.format},
        "error": error,
        "result": result,
        "links": {
            "self": base,
            "result": f"{base}/result",
            "manifest": f"{base}/manifest",
            "preview": f"{base}/preview.png",
            "scene": f"{base}/scene.glb",
            "events": f"{base}/events",
        },
    }
