"""The one place that turns errors into ``application/problem+json`` (RFC 9457).

Engine errors (``fracture.errors.FractureError.code``), the job layer's
(``service.jobs.errors.JobLayerError.code``) and the routes' own (``ServiceError``) share one
table, ``STATUS_BY_CODE``; docs/contract.md lists the same codes. The problem ``type`` is
``/problems/<code>``. Job errors (timeout, crash, cancel) use the same shape inside the job
resource.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from fracture.errors import FractureError

from .jobs.errors import JobLayerError
from .logs import request_id_var

PROBLEM_MEDIA_TYPE = "application/problem+json"

#: code → (HTTP status, title)
STATUS_BY_CODE: dict[str, tuple[int, str]] = {
    "invalid-options": (422, "Invalid options"),
    "invalid-input": (422, "Invalid input"),
    "unsupported-format": (415, "Unsupported file format"),
    "unreadable-file": (422, "Unreadable file"),
    "unsupported-feature": (422, "Unsupported glTF feature"),
    "no-mesh": (422, "No mesh in the file"),
    "too-large": (413, "Mesh too large"),
    "payload-too-large": (413, "Upload too large"),
    "invalid-mesh": (422, "Invalid mesh"),
    "mesh-not-closed": (422, "Mesh is not closed"),
    "mesh-not-manifold": (422, "Mesh is not manifold"),
    "mesh-inside-out": (422, "Mesh is inside out"),
    "zero-volume": (422, "Mesh has zero volume"),
    "mesh-self-intersecting": (422, "Mesh intersects itself"),  # as loaded, or where repair would fill
    "non-finite-coordinates": (422, "Mesh has non-finite coordinates"),
    "engine-error": (500, "Engine error"),
    "fracture-error": (500, "Engine error"),
    "queue-full": (429, "Queue full"),  # "slow down", not "this instance is down" (that is 503)
    "service-unavailable": (503, "Service unavailable"),
    "not-found": (404, "Not found"),
    "not-ready": (409, "Result not ready"),
    "unauthorized": (401, "Unauthorized"),
    "invalid-request": (422, "Invalid request"),
    "method-not-allowed": (405, "Method not allowed"),
    "job-timeout": (500, "Job timed out"),
    "worker-crashed": (500, "Worker crashed"),
    "out-of-memory": (500, "Out of memory"),
    "cancelled": (409, "Job cancelled"),
    "internal-error": (500, "Internal server error"),
}


class Problem(BaseModel):
    """An RFC 9457 problem; ``details`` fields of the error are merged in at the top level."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"additionalProperties": True})

    type: str = Field(description="`/problems/<code>`", examples=["/problems/mesh-not-closed"])
    title: str
    status: int
    detail: str
    code: str = Field(description="stable machine-readable kind of error")
    request_id: str | None = None


def problem_dict(code: str, detail: str, details: dict[str, Any] | None = None) -> dict[str, Any]:
    """The problem body for ``code``; unknown codes are reported as engine errors."""
    status, title = STATUS_BY_CODE.get(code, STATUS_BY_CODE["engine-error"])
    body: dict[str, Any] = {}
    for key, value in (details or {}).items():
        if key not in ("type", "title", "status", "detail", "code", "request_id"):
            body[key] = value
    body.update(type=f"/problems/{code}", title=title, status=status, detail=detail, code=code)
    return body


class ServiceError(Exception):
    """An error the service answers with a problem; ``headers`` go on the response."""

    code = "internal-error"

    def __init__(self, detail: str, *, headers: dict[str, str] | None = None, **details: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.details = details
        self.headers = headers or {}

    @property
    def status(self) -> int:
        return STATUS_BY_CODE[self.code][0]


class NotFound(ServiceError):
    code = "not-found"


class NotReady(ServiceError):
    code = "not-ready"


class Unauthorized(ServiceError):
    code = "unauthorized"


class PayloadTooLarge(ServiceError):
    code = "payload-too-large"


class UnsupportedFormat(ServiceError):
    code = "unsupported-format"


class InvalidOptions(ServiceError):
    code = "invalid-options"


class InvalidRequest(ServiceError):
    code = "invalid-request"


class ServiceUnavailable(ServiceError):
    code = "service-unavailable"


class JobProblem(ServiceError):
    """A job that failed on its input, answered directly (``Prefer: wait``)."""

    def __init__(self, error: dict[str, Any]) -> None:
        super().__init__(str(error.get("detail", "")))
        self.error = error

    @property
    def status(self) -> int:
        return int(self.error.get("status", 500))


def problem_response(
    code: str,
    detail: str,
    details: dict[str, Any] | None = None,
    *,
    status: int | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    body = problem_dict(code, detail, details)
    if status is not None:
        body["status"] = status
    body["request_id"] = request_id_var.get()
    return JSONResponse(body, status_code=body["status"], headers=headers, media_type=PROBLEM_MEDIA_TYPE)


def response_for(error: ServiceError) -> JSONResponse:
    if isinstance(error, JobProblem):
        body = dict(error.error)
        body["request_id"] = request_id_var.get()
        return JSONResponse(body, status_code=error.status, media_type=PROBLEM_MEDIA_TYPE)
    return problem_response(error.code, error.detail, error.details, headers=error.headers)


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries declaring the problem schema for ``statuses``."""
    titles = {s: t for s, t in sorted(STATUS_BY_CODE.values(), reverse=True)}
    return {
        status: {
            "description": titles.get(status, "Problem"),
            "content": {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for status in statuses
    }


def install_handlers(app: FastAPI) -> None:
    """Answer our errors, the engine's and FastAPI's with a problem (unexpected ones: see
    ``middleware.RequestContext``)."""

    async def service_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ServiceError)
        return response_for(exc)

    async def validation_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        errors = [
            {
                "field": ".".join(str(p) for p in e.get("loc", ())[1:]) or "(request)",
                "message": e.get("msg", ""),
            }
            for e in exc.errors()
        ]
        summary = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return problem_response("invalid-request", f"invalid request: {summary}", {"errors": errors})

    async def http_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        code = {404: "not-found", 405: "method-not-allowed", 401: "unauthorized", 413: "payload-too-large"}
        name = code.get(exc.status_code, "invalid-request")
        return problem_response(name, str(exc.detail), status=exc.status_code, headers=dict(exc.headers or {}))

    async def engine_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, FractureError)
        return problem_response(exc.code, exc.message, exc.details)

    async def job_layer_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, JobLayerError)
        retry = {"Retry-After": f"{exc.retry_after_s:g}"} if exc.retry_after_s is not None else None
        return problem_response(exc.code, exc.message, exc.details, headers=retry)

    app.add_exception_handler(ServiceError, service_error)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(FractureError, engine_error)
    app.add_exception_handler(JobLayerError, job_layer_error)
