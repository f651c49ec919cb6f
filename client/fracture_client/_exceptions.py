"""The SDK's exceptions, one class per problem type of the service.

The service answers errors as ``application/problem+json`` with ``type = /problems/<code>``;
``error_from_problem`` turns such a body back into the class below that owns the code.
A job that fails *after* it was accepted carries the same problem object in its ``error``
field, and ``Job.wait()`` / ``Job.result()`` raise the same class for it (with ``.job`` set), so
``except MeshNotClosedError`` works whether the service refused the upload at once (``Prefer:
wait``) or failed the job later.

    FractureClientError                 anything this package raises on purpose
    ├── WaitTimeoutError                Job.wait(timeout=…) ran out (also a TimeoutError)
    ├── MissingDependencyError          pieces_as_trimesh() without the [trimesh] extra
    └── FractureAPIError                talking to the service went wrong
        ├── APIConnectionError          no HTTP response at all
        │   ├── APITimeoutError         connect / read / write timed out
        │   └── DownloadIntegrityError  the bytes do not match the ETag (sha256); retried
        ├── APIResponseValidationError  a response that is not what the contract says
        ├── JobFailedError              the job failed on the service's side (job-timeout,
        │   │                           worker-crashed, out-of-memory, engine-error); .reason,
        │   │                           .status_code, .job
        │   └── JobCancelledError       the job was cancelled
        └── APIStatusError              an HTTP error status; .status_code, .problem, .request_id
            ├── BadRequestError             400, 422 invalid-request, 405 method-not-allowed
            ├── AuthenticationError         401 unauthorized
            ├── NotFoundError               404 not-found
            ├── NotReadyError               409 not-ready (result of an unfinished job)
            ├── TooLargeError               413 too-large (triangles), payload-too-large (bytes)
            │   └── PayloadTooLargeError    413 payload-too-large
            ├── UnsupportedFileError        415/422 unsupported-format, unreadable-file,
            │   │                           unsupported-feature, no-mesh
            │   ├── UnsupportedFormatError
            │   ├── UnreadableFileError
            │   ├── UnsupportedFeatureError
            │   └── NoMeshError
            ├── InvalidMeshError            422 the triangles are not a closed solid
            │   ├── MeshNotClosedError      .boundary_edges, .holes
            │   ├── MeshNotManifoldError    .nonmanifold_edges
            │   ├── MeshInsideOutError
            │   ├── ZeroVolumeError
            │   ├── NonFiniteCoordinatesError .count
            │   └── MeshSelfIntersectingError repair's hole fills would cross the surface
            ├── InvalidOptionsError         422 invalid-options; .errors = [{field, message}]
            ├── UnprocessableEntityError    422 invalid-input, or a code this SDK does not know
            ├── RateLimitError              429; .retry_after
            │   └── QueueFullError          429 queue-full (503 from older services); .retry_after
            └── InternalServerError         5xx
                └── ServiceUnavailableError 503 service-unavailable; .retry_after

Example::

    from fracture_client import FractureClient, MeshNotClosedError, FractureAPIError

    try:
        FractureClient().fracture("open_box.glb")
    except MeshNotClosedError as exc:
        print(f"{exc.boundary_edges} boundary edges in {exc.holes} holes; retry with repair=True")
    except FractureAPIError as exc:
        print("fracture failed:", exc)
"""

from __future__ import annotations

import email.utils
import time
from typing import TYPE_CHECKING, Any

import httpx

from ._constants import PROBLEM_TYPE_PREFIX

if TYPE_CHECKING:
    from ._jobs import AsyncJob, Job

__all__ = [
    "APIConnectionError",
    "APIResponseValidationError",
    "APIStatusError",
    "APITimeoutError",
    "AuthenticationError",
    "BadRequestError",
    "DownloadIntegrityError",
    "FractureAPIError",
    "FractureClientError",
    "InternalServerError",
    "InvalidMeshError",
    "InvalidOptionsError",
    "JobCancelledError",
    "JobFailedError",
    "MeshInsideOutError",
    "MeshNotClosedError",
    "MeshNotManifoldError",
    "MeshSelfIntersectingError",
    "MissingDependencyError",
    "NoMeshError",
    "NonFiniteCoordinatesError",
    "NotFoundError",
    "NotReadyError",
    "PayloadTooLargeError",
    "QueueFullError",
    "RateLimitError",
    "ServiceUnavailableError",
    "TooLargeError",
    "UnprocessableEntityError",
    "UnreadableFileError",
    "UnsupportedFeatureError",
    "UnsupportedFileError",
    "UnsupportedFormatError",
    "WaitTimeoutError",
    "ZeroVolumeError",
]


class FractureClientError(Exception):
    """Base of every exception this package raises on purpose."""


class WaitTimeoutError(FractureClientError, TimeoutError):
    """``Job.wait(timeout=…)`` ran out before the job finished; the job keeps running."""

    def __init__(self, message: str, *, job: Job | AsyncJob | None = None) -> None:
        super().__init__(message)
        self.job = job


class MissingDependencyError(FractureClientError, ImportError):
    """An optional dependency is needed (``pip install "fracture-client[trimesh]"``)."""


class FractureAPIError(FractureClientError):
    """Base of the errors that come from talking to the service.

    ``problem`` is the RFC 9457 body (``{}`` when there was none), ``request_id`` the id the
    service gave the request (for its logs), ``code`` the problem's stable slug.
    """

    def __init__(
        self,
        message: str,
        *,
        request: httpx.Request | None = None,
        problem: dict[str, Any] | None = None,
        request_id: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.request = request
        self.problem: dict[str, Any] = dict(problem or {})
        self.request_id = request_id or _str_or_none(self.problem.get("request_id"))
        self.code: str | None = _code_of(self.problem)

    @property
    def type(self) -> str | None:
        """The problem ``type`` URI, e.g. ``/problems/mesh-not-closed``."""
        return _str_or_none(self.problem.get("type"))

    @property
    def detail(self) -> str | None:
        return _str_or_none(self.problem.get("detail"))

    def __str__(self) -> str:
        if self.request_id:
            return f"{self.message} (request id {self.request_id})"
        return self.message


class APIConnectionError(FractureAPIError):
    """The service could not be reached or dropped the connection."""

    def __init__(self, message: str = "connection error", *, request: httpx.Request | None = None) -> None:
        super().__init__(message, request=request)


class APITimeoutError(APIConnectionError):
    """A request timed out (connect, read, write or pool)."""

    def __init__(self, message: str = "request timed out", *, request: httpx.Request | None = None) -> None:
        super().__init__(message, request=request)


class DownloadIntegrityError(APIConnectionError):
    """A downloaded result does not hash to its ETag: damaged in transit (retried like one)."""


class APIResponseValidationError(FractureAPIError):
    """The service answered something the contract does not allow (bad JSON, missing id…)."""

    def __init__(self, message: str, *, response: httpx.Response | None = None) -> None:
        super().__init__(message, request=response.request if response is not None else None)
        self.response = response


class JobFailedError(FractureAPIError):
    """The job failed for a reason that is not the input's fault.

    ``reason`` is the problem's detail (e.g. "job exceeded 300 s"), ``code`` one of
    ``job-timeout``, ``worker-crashed``, ``out-of-memory``, ``engine-error``, ``status_code`` the
    problem's status (500; 409 for a cancelled job), ``request_id`` the id of the request that
    reported the failure, ``job`` the job as last seen. Submitting the same job again runs it
    again (the service does not keep these).

    Example::

        try:
            client.fracture("huge.glb", pieces=500)
        except JobFailedError as exc:
            print(exc.code, exc.reason)   # job-timeout  the job exceeded 300 s
    """

    def __init__(
        self, message: str, *, problem: dict[str, Any] | None = None, job: Job | AsyncJob | None = None
    ) -> None:
        super().__init__(message, problem=problem)
        self.job = job
        self.status_code: int | None = _int_or_none(self.problem.get("status"))

    @property
    def reason(self) -> str:
        """Why the job failed, in the service's words."""
        return self.detail or _str_or_none(self.problem.get("title")) or self.message


class JobCancelledError(JobFailedError):
    """The job was cancelled (``DELETE /v1/fractures/{id}``) before it finished."""


class APIStatusError(FractureAPIError):
    """The service answered with an error status.

    ``response`` is None when the error came from a failed job's ``error`` field rather than
    from a response; ``status_code`` is then the problem's ``status``.
    """

    status_code: int

    def __init__(
        self,
        message: str,
        *,
        response: httpx.Response | None,
        problem: dict[str, Any] | None = None,
        status_code: int | None = None,
        job: Job | AsyncJob | None = None,
    ) -> None:
        request_id = None
        request = None
        if response is not None:
            request_id = response.headers.get("x-request-id")
            request = response.request if _has_request(response) else None
        super().__init__(message, request=request, problem=problem, request_id=request_id)
        self.response = response
        if status_code is None:
            if response is not None:
                status_code = response.status_code
            else:
                status_code = _int_or_none(self.problem.get("status")) or 0
        self.status_code = status_code
        self.job = job

    @property
    def details(self) -> dict[str, Any]:
        """The problem's extension members (everything but type, title, status, detail…)."""
        std = {"type", "title", "status", "detail", "instance", "code", "request_id"}
        out = {k: v for k, v in self.problem.items() if k not in std}
        nested = self.problem.get("details")
        if isinstance(nested, dict):
            out.pop("details", None)
            out = {**nested, **out}
        return out

    def _detail_value(self, key: str) -> Any:
        return self.details.get(key)


class BadRequestError(APIStatusError):
    """400, 422 ``invalid-request``, 405 ``method-not-allowed``: the request itself is malformed
    (not the mesh, not the options), e.g. a multipart body without ``mesh``."""


class AuthenticationError(APIStatusError):
    """401: the API key is missing or wrong (the service has keys configured)."""


class NotFoundError(APIStatusError):
    """404: no such job (or route)."""


class NotReadyError(APIStatusError):
    """409: the job has no result yet."""


class TooLargeError(APIStatusError):
    """413: the mesh has too many triangles (``too-large``) or the upload too many bytes."""

    @property
    def limit(self) -> int | None:
        return _int_or_none(self._detail_value("limit"))


class PayloadTooLargeError(TooLargeError):
    """413 ``payload-too-large``: the upload is over the service's byte limit."""


class UnsupportedFileError(APIStatusError):
    """415/422: the file is not a mesh format the service reads, or is broken."""


class UnsupportedFormatError(UnsupportedFileError):
    """415: not glTF/GLB/zip/OBJ/STL/PLY."""


class UnreadableFileError(UnsupportedFileError):
    """422: a known format, but truncated or inconsistent."""


class UnsupportedFeatureError(UnsupportedFileError):
    """422: a valid file using something the service cannot decode (Draco, meshopt)."""


class NoMeshError(UnsupportedFileError):
    """422: a valid file without triangles."""


class InvalidMeshError(APIStatusError):
    """422: triangles, but not a closed, manifold solid. ``repair=True`` may fix it."""


class MeshNotClosedError(InvalidMeshError):
    """422 ``mesh-not-closed``: the surface has holes.

    ``boundary_edges`` and ``holes`` are the counts the service reported.
    """

    @property
    def boundary_edges(self) -> int | None:
        return _int_or_none(self._detail_value("boundary_edges"))

    @property
    def holes(self) -> int | None:
        return _int_or_none(self._detail_value("holes"))


class MeshNotManifoldError(InvalidMeshError):
    """422 ``mesh-not-manifold``: edges shared by more than two faces."""

    @property
    def nonmanifold_edges(self) -> int | None:
        return _int_or_none(self._detail_value("nonmanifold_edges"))


class MeshInsideOutError(InvalidMeshError):
    """422 ``mesh-inside-out``: negative volume (inverted winding)."""


class ZeroVolumeError(InvalidMeshError):
    """422 ``zero-volume``: a flat or empty solid."""


class NonFiniteCoordinatesError(InvalidMeshError):
    """422 ``non-finite-coordinates``: NaN or infinite positions."""

    @property
    def count(self) -> int | None:
        return _int_or_none(self._detail_value("count"))


class InvalidOptionsError(APIStatusError):
    """422 ``invalid-options``: an unknown option or a value out of range.

    ``errors`` lists ``{"field": "sites.radius", "message": "…"}`` for each problem.
    """

    @property
    def errors(self) -> list[dict[str, Any]]:
        errs = self._detail_value("errors")
        return [e for e in errs if isinstance(e, dict)] if isinstance(errs, list) else []

    @property
    def fields(self) -> list[str]:
        return [str(e.get("field")) for e in self.errors]


class UnprocessableEntityError(APIStatusError):
    """422 ``invalid-input`` (the engine's generic input error), or a code this SDK version does
    not know."""


class RateLimitError(APIStatusError):
    """429: too many requests. ``retry_after`` is the server's hint in seconds (or None)."""

    @property
    def retry_after(self) -> float | None:
        if self.response is not None:
            parsed = parse_retry_after(self.response.headers.get("retry-after"))
            if parsed is not None:
                return parsed
        return _float_or_none(self._detail_value("retry_after"))


class QueueFullError(RateLimitError):
    """429 ``queue-full`` (503 from services before 429): the service's job queue is full; try
    again after ``retry_after``. Raised once ``max_retries`` retries (each after the server's
    ``Retry-After``) have all been refused too."""


class InternalServerError(APIStatusError):
    """5xx: the service failed."""


class ServiceUnavailableError(InternalServerError):
    """503 ``service-unavailable``: the broker or the store is down."""

    @property
    def retry_after(self) -> float | None:
        if self.response is not None:
            return parse_retry_after(self.response.headers.get("retry-after"))
        return None


class MeshSelfIntersectingError(InvalidMeshError):
    """422 ``mesh-self-intersecting``: with ``repair``, the hole fills would cross the mesh's own
    surface, so there is no exact solid to cut."""


#: problem code -> class; codes not listed fall back to the status (``_BY_STATUS``)
_BY_CODE: dict[str, type[APIStatusError]] = {
    "invalid-options": InvalidOptionsError,
    "unsupported-format": UnsupportedFormatError,
    "unreadable-file": UnreadableFileError,
    "unsupported-feature": UnsupportedFeatureError,
    "no-mesh": NoMeshError,
    "too-large": TooLargeError,
    "payload-too-large": PayloadTooLargeError,
    "mesh-not-closed": MeshNotClosedError,
    "mesh-not-manifold": MeshNotManifoldError,
    "mesh-inside-out": MeshInsideOutError,
    "zero-volume": ZeroVolumeError,
    "non-finite-coordinates": NonFiniteCoordinatesError,
    "mesh-self-intersecting": MeshSelfIntersectingError,
    "invalid-mesh": InvalidMeshError,
    "queue-full": QueueFullError,
    "service-unavailable": ServiceUnavailableError,
    "invalid-input": UnprocessableEntityError,
    "invalid-request": BadRequestError,
    "method-not-allowed": BadRequestError,
    "not-found": NotFoundError,
    "not-ready": NotReadyError,
    "unauthorized": AuthenticationError,
    "internal-error": InternalServerError,
    "engine-error": InternalServerError,
    "fracture-error": InternalServerError,
    "job-timeout": InternalServerError,
    "worker-crashed": InternalServerError,
    "out-of-memory": InternalServerError,
}

#: codes that only appear as a failed job's error: the service's fault, not the input's, so a
#: resubmission runs the job again (``out-of-memory``: a worker over FRACTURE_WORKER_MAX_MEMORY_MB)
JOB_FAILURE_CODES = frozenset(
    {
        "job-timeout",
        "worker-crashed",
        "out-of-memory",
        "engine-error",
        "fracture-error",
        "internal-error",
        "cancelled",
    }
)

_BY_STATUS: dict[int, type[APIStatusError]] = {
    400: BadRequestError,
    401: AuthenticationError,
    403: AuthenticationError,
    404: NotFoundError,
    409: NotReadyError,
    413: TooLargeError,
    415: UnsupportedFormatError,
    422: UnprocessableEntityError,
    429: RateLimitError,
    503: ServiceUnavailableError,
}


def error_class_for(code: str | None, status: int) -> type[APIStatusError]:
    """The exception class for a problem ``code`` (preferred) or an HTTP ``status``."""
    if code and code in _BY_CODE:
        return _BY_CODE[code]
    if status in _BY_STATUS:
        return _BY_STATUS[status]
    if status >= 500:
        return InternalServerError
    return APIStatusError


def error_from_response(response: httpx.Response) -> APIStatusError:
    """Build the typed error for an error ``response`` (its body must have been read)."""
    problem: dict[str, Any] = {}
    try:
        body = response.json()
    except (ValueError, UnicodeDecodeError):
        body = None
    if isinstance(body, dict):
        problem = body
        # FastAPI's own errors ({"detail": ...}) are not problem+json; keep them readable
        if "type" not in problem and "detail" in problem and not isinstance(problem["detail"], str):
            problem = {"detail": str(problem["detail"]), "raw": problem["detail"]}
    code = _code_of(problem)
    cls = error_class_for(code, response.status_code)
    return cls(_message(problem, response.status_code, response.reason_phrase), response=response, problem=problem)


def error_from_job_problem(problem: dict[str, Any], job: Job | AsyncJob) -> FractureAPIError:
    """The exception to raise for a job that ended ``failed`` or ``cancelled``."""
    code = _code_of(problem)
    status = _int_or_none(problem.get("status")) or 0
    message = _message(problem, status, "job failed")
    if code == "cancelled" or job.status == "cancelled":
        return JobCancelledError(message if problem else "job was cancelled", problem=problem, job=job)
    if code in JOB_FAILURE_CODES or not code or (status >= 500 and code not in _BY_CODE):
        return JobFailedError(message, problem=problem, job=job)
    cls = error_class_for(code, status or 422)
    return cls(message, response=None, problem=problem, status_code=status or None, job=job)


def parse_retry_after(value: str | None) -> float | None:
    """Seconds from a ``Retry-After`` header (delta-seconds or an HTTP date), or None."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def _message(problem: dict[str, Any], status: int, fallback: str) -> str:
    title = _str_or_none(problem.get("title"))
    detail = _str_or_none(problem.get("detail"))
    code = _code_of(problem)
    head = f"{status} {code}" if status and code else (code or (f"{status}" if status else ""))
    text = detail or title or fallback
    return f"{head}: {text}" if head else text


def _code_of(problem: dict[str, Any]) -> str | None:
    code = problem.get("code")
    if isinstance(code, str) and code:
        return code
    typ = problem.get("type")
    if isinstance(typ, str) and PROBLEM_TYPE_PREFIX in typ:
        return typ.rsplit(PROBLEM_TYPE_PREFIX, 1)[1].strip("/") or None
    return None


def _has_request(response: httpx.Response) -> bool:
    try:
        response.request  # noqa: B018 - raises when the response was built without one
    except RuntimeError:
        return False
    return True


def _str_or_none(v: Any) -> str | None:
    return v if isinstance(v, str) and v else None


def _int_or_none(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return None


def _float_or_none(v: Any) -> float | None:
    if isinstance(v, bool):
        return None
    return float(v) if isinstance(v, int | float) else None
