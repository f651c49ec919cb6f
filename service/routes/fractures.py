"""``/v1/fractures``: submit, status, results, progress events, cancel.

Every GET of a job or an artifact has its HEAD (the same headers, no body), so a build server
can ask whether a result exists and what its ETag is without downloading it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Header, Request, Response
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse

import fracture
from fracture.errors import OptionsError

from ..config import Settings
from ..deps import BackendDep, MetricsDep, SettingsDep, call, require_api_key
from ..jobs.backend import JobBackend
from ..jobs.cache import Blob
from ..jobs.core import Submission, Upload
from ..jobs.model import Job, job_id_for
from ..problems import JobProblem, NotFound, NotReady, ServiceUnavailable, problem_dict, problem_responses
from ..schemas import REF_TEMPLATE, JobResource, job_resource
from ..uploads import RAW_TYPES, Received, options_from, receive

router = APIRouter(prefix="/v1/fractures", tags=["fractures"], dependencies=[Depends(require_api_key)])

IMMUTABLE = "public, max-age=31536000, immutable"
SSE_HEARTBEAT_S = 15.0
_PREFER_WAIT = re.compile(r"(?:^|[,;\s])wait\s*=\s*(\d+(?:\.\d+)?)", re.IGNORECASE)

_binary = {"schema": {"type": "string", "format": "binary"}}
SUBMIT_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "multipart with a `mesh` file and an `options` JSON field, or the file itself "
        "(options as query parameters); the format is read from the bytes",
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["mesh"],
                    "properties": {
                        "mesh": {"type": "string", "format": "binary"},
                        "options": {
                            "type": "string",
                            "description": "fracture options as a JSON object",
                            "contentMediaType": "application/json",
                            "contentSchema": {"$ref": REF_TEMPLATE.format(model="FractureOptions")},
                        },
                    },
                }
            },
            **{media: _binary for media in sorted(RAW_TYPES)},
        },
    },
    "parameters": [
        {
            "name": "options",
            "in": "query",
            "required": False,
            "schema": {"type": "string"},
            "description": "fracture options as a JSON object",
        },
        {
            "name": "pieces",
            "in": "query",
            "required": False,
            "schema": {"type": "integer"},
            "description": "any option can be given as a query parameter (JSON value; dotted names nest)",
        },
        {"name": "seed", "in": "query", "required": False, "schema": {"type": "integer"}},
    ],
}
#: one server-sent event, as OpenAPI 3.1 tools read a `text/event-stream` schema
SSE_EVENT = {
    "type": "object",
    "required": ["event", "data"],
    "properties": {
        "event": {"type": "string", "enum": ["progress", "done"]},
        "data": {"type": "string", "contentMediaType": "application/json", "description": "the job resource"},
    },
}
#: OpenAPI links: where a job resource's id leads (clients and schemathesis follow them)
JOB_LINKS = {
    name: {"operationId": operation, "parameters": {"job_id": "$response.body#/id"}}
    for name, operation in (
        ("self", "get_job"),
        ("result", "get_result"),
        ("manifest", "get_manifest"),
        ("preview", "get_preview"),
        ("scene", "get_scene"),
        ("events", "job_events"),
        ("cancel", "cancel_job"),
    )
}
JOB_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "model": JobResource,
        "description": "the result is already there (or the job ended within `wait`)",
        "links": JOB_LINKS,
    },
    202: {
        "model": JobResource,
        "description": "queued or running; poll `Location` or follow `links.events`",
        "headers": {"Location": {"schema": {"type": "string"}}},
        "links": JOB_LINKS,
    },
}


def _prefer_wait(prefer: str | None, settings: Settings) -> float:
    match = _PREFER_WAIT.search(prefer or "")
    return min(float(match.group(1)), settings.wait_max_s) if match else 0.0


def _check_limits(options: fracture.FractureOptions, settings: Settings) -> None:
    sites = getattr(options.sites, "points", None)
    count, field = (len(sites), "sites.points") if sites is not None else (options.pieces, "pieces")
    if count > settings.max_pieces:
        message = f"at most {settings.max_pieces} pieces on this server"
        raise OptionsError(f"invalid options: {field}: {message}", errors=[{"field": field, "message": message}])
    if options.levels:
        # pieces over all levels, counted up front (a saved pattern by its request's pieces: the
        # engine counts again at each level), so a job that would be refused is refused now
        from fracture.levels import check_levels

        check_levels(options, fracture.Limits(max_pieces_total=settings.max_pieces_total))


def _submit_job(backend: JobBackend, received: Received, options: fracture.FractureOptions) -> Submission:
    """The job of a received upload, submitted: its saved patterns resolved (so that the job id
    covers their content) and its id made. Both steps may do I/O: one worker thread runs them."""
    options = backend.resolve_patterns(options)
    canonical = options.canonical_json()
    job_id = job_id_for(received.hasher, canonical, fracture.ENGINE_VERSION)
    upload = Upload(received.path, received.hasher.hexdigest(), received.size, received.format, received.filename)
    return backend.submit(upload, job_id, json.loads(canonical))


def _job_response(job: Job, status: int, extra: dict[str, str] | None = None) -> JSONResponse:
    headers = {"Location": f"/v1/fractures/{job.id}", **(extra or {})}
    return JSONResponse(job_resource(job), status_code=status, headers=headers)


def _find_job(backend: JobBackend, job_id: str) -> Job:
    job = backend.get(job_id) if re.fullmatch(r"[0-9a-f]{64}", job_id) else None
    if job is None:
        raise NotFound(f"no fracture job {job_id[:80]!r}")
    return job


async def _get_job(backend: BackendDep, job_id: str) -> Job:
    return await call(backend, _find_job, backend, job_id)


@router.post(
    "",
    status_code=202,
    response_model=None,
    summary="Submit a mesh to fracture",
    responses={**JOB_RESPONSES, **problem_responses(401, 413, 415, 422, 429, 503)},
    openapi_extra=SUBMIT_BODY,
)
async def submit(
    request: Request,
    backend: BackendDep,
    settings: SettingsDep,
    metrics: MetricsDep,
    prefer: Annotated[str | None, Header(description="`wait=N`: wait up to N s for the job to end")] = None,
) -> Response:
    if not backend.accepting():
        raise ServiceUnavailable("the service is shutting down; retry shortly", headers={"Retry-After": "5"})
    received = await receive(request, backend.blobs, settings.max_upload_bytes)
    try:
        options = fracture.parse_options(options_from(request.query_params, received))
        _check_limits(options, settings)
        submission = await call(backend, _submit_job, backend, received, options)
    except BaseException:
        received.path.unlink(missing_ok=True)
        metrics.submissions.labels("rejected").inc()
        raise
    metrics.submissions.labels(submission.outcome).inc()
    if submission.outcome == "cached":
        metrics.cache_hits.inc()
    elif submission.outcome == "computed":
        metrics.cache_misses.inc()
    job = submission.job
    extra: dict[str, str] = {}
    wait = _prefer_wait(prefer, settings)
    if prefer and _PREFER_WAIT.search(prefer):
        extra["Preference-Applied"] = f"wait={wait:g}"
        if not job.terminal:
            job = await backend.wait(job.id, wait) or job
        if job.status == "failed" and job.error is not None and job.error.caused_by_input:
            raise JobProblem(problem_dict(job.error.code, job.error.message, job.error.details))
    return _job_response(job, 200 if job.terminal else 202, extra)


def _job_etag(resource: dict[str, Any]) -> str:
    """A weak ETag of the job resource: its content, less the request id its error carries
    (which differs per request), so an unchanged job revalidates with 304."""
    body = resource
    if resource.get("error"):
        body = {**resource, "error": {k: v for k, v in resource["error"].items() if k != "request_id"}}
    digest = hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return f'W/"{digest[:32]}"'


async def _job_resource_response(request: Request, backend: BackendDep, job_id: str) -> Response:
    resource = job_resource(await _get_job(backend, job_id))
    headers = {"ETag": _job_etag(resource), "Cache-Control": "no-cache"}
    if _etag_matches(request.headers.get("if-none-match"), headers["ETag"]):
        return Response(status_code=304, headers=headers)
    return JSONResponse(resource, headers=headers)


_JOB_HEADERS = {
    "ETag": {"schema": {"type": "string"}, "description": "weak: changes whenever the job does"},
    "Content-Length": {"schema": {"type": "integer"}},
}


@router.get(
    "/{job_id}",
    response_model=JobResource,
    summary="The job resource",
    responses={
        200: {"description": "the job", "headers": _JOB_HEADERS},
        304: {"description": "not modified (`If-None-Match` matched the ETag)"},
        **problem_responses(401, 404),
    },
)
async def get_job(job_id: str, request: Request, backend: BackendDep) -> Response:
    return await _job_resource_response(request, backend, job_id)


@router.head(
    "/{job_id}",
    response_class=Response,
    summary="The job resource's headers (ETag, Content-Length), no body",
    responses={
        200: {"description": "the job exists", "headers": _JOB_HEADERS},
        304: {"description": "not modified (`If-None-Match` matched the ETag)"},
        **problem_responses(401, 404),
    },
)
async def head_job(job_id: str, request: Request, backend: BackendDep) -> Response:
    return await _job_resource_response(request, backend, job_id)


@router.delete(
    "/{job_id}",
    response_model=JobResource,
    summary="Cancel a queued or running job (a finished job is returned unchanged)",
    responses=problem_responses(401, 404),
)
async def cancel_job(job_id: str, backend: BackendDep) -> JSONResponse:
    await _get_job(backend, job_id)
    job = await call(backend, backend.cancel, job_id)
    if job is None:
        raise NotFound(f"no fracture job {job_id!r}")
    return JSONResponse(job_resource(job))


def _etag_matches(header: str | None, etag: str) -> bool:
    """``If-None-Match`` against ``etag``, by weak comparison (RFC 9110 13.1.2)."""
    if not header:
        return False
    if header.strip() == "*":
        return True
    return any(tag.strip().removeprefix("W/") == etag.removeprefix("W/") for tag in header.split(","))


class BlobFileResponse(FileResponse):
    """``FileResponse`` (ranges, HEAD, a client that goes away) read a MiB at a time: each read is
    a hop to a worker thread, and Starlette's 64 KiB made a 1.4 MB zip 23 of them, ~5 ms of its
    download here; a MiB held per download in flight is the price."""

    chunk_size = 1 << 20


#: a plain GET of a file up to this size is read whole, in the hop that finds and verifies it,
#: and sent as one body: no hops of ``FileResponse``'s own (open, reads, close); most results are
#: smaller, and 16 downloads in flight hold at most 64 MiB
WHOLE_READ_BYTES = 4 << 20


@dataclass(frozen=True)
class _StoredArtifact:
    blob: Blob
    #: the local file's ``stat`` (``FileResponse`` would make it a hop of its own)
    stat: os.stat_result | None = None
    #: the whole file, when asked for and at most ``WHOLE_READ_BYTES``
    data: bytes | None = None


def _stored_artifact(backend: JobBackend, job_id: str, name: str, read_whole: bool) -> _StoredArtifact:
    """A succeeded job's artifact ``name``: the job read, its blob verified and, for a local file,
    its ``stat`` and (``read_whole``) its bytes, all in one worker thread."""
    job = _find_job(backend, job_id)
    if job.status != "succeeded":
        retry = {"Retry-After": "1"} if not job.terminal else {}
        raise NotReady(f"the job is {job.status}; there is no result (yet)", headers=retry, job_status=job.status)
    blob = backend.artifact(job, name)
    if blob.path is None:
        return _StoredArtifact(blob)
    try:
        with open(blob.path, "rb") as f:
            stat = os.fstat(f.fileno())
            data = f.read() if read_whole and stat.st_size <= WHOLE_READ_BYTES else None
    except FileNotFoundError:  # evicted since it was verified: answered as a missing blob is
        return _StoredArtifact(backend.artifact(job, name))
    return _StoredArtifact(blob, stat, data)


async def _artifact(
    request: Request,
    backend: BackendDep,
    metrics: MetricsDep,
    job_id: str,
    name: str,
    media_type: str,
    download_name: str | None = None,
) -> Response:
    # a range, a HEAD or a revalidation is FileResponse's (or a 304): no need for the bytes here
    read_whole = request.method == "GET" and not {"range", "if-none-match"} & set(request.headers.keys())
    stored = await call(backend, _stored_artifact, backend, job_id, name, read_whole)
    blob = stored.blob
    etag = f'"{blob.sha256}"'
    headers = {"ETag": etag, "Cache-Control": IMMUTABLE}
    if _etag_matches(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=headers)
    if request.method != "HEAD":
        metrics.bytes_served.labels(name).inc(blob.size)
    if download_name:
        headers["Content-Disposition"] = f'attachment; filename="{download_name}"'
    if blob.path is not None:  # a HEAD gets FileResponse's headers (Content-Length from the file), no body
        file_response = BlobFileResponse(blob.path, media_type=media_type, headers=headers, stat_result=stored.stat)
        if stored.data is not None and stored.stat is not None:
            # FileResponse's headers (made from the stat, no I/O), with the body in hand
            return Response(stored.data, headers=dict(file_response.headers))
        return file_response
    headers["Content-Length"] = str(blob.size)
    return StreamingResponse(blob.iter_bytes(), media_type=media_type, headers=headers)


_ARTIFACT_HEADERS = {
    "ETag": {"schema": {"type": "string"}, "description": "the file's quoted sha256"},
    "Content-Length": {"schema": {"type": "integer"}},
}


def _binary_response(media_type: str, description: str) -> dict[int | str, dict[str, Any]]:
    return {
        200: {"description": description, "content": {media_type: _binary}, "headers": _ARTIFACT_HEADERS},
        304: {"description": "not modified (`If-None-Match` matched the ETag)"},
        **problem_responses(401, 404, 409),
    }


def _head_response(what: str) -> dict[int | str, dict[str, Any]]:
    return {
        200: {"description": f"{what} is there: its headers, no body", "headers": _ARTIFACT_HEADERS},
        304: {"description": "not modified (`If-None-Match` matched the ETag)"},
        **problem_responses(401, 404, 409),
    }


@router.get(
    "/{job_id}/result",
    response_class=Response,
    summary="The result zip",
    responses=_binary_response("application/zip", "the result zip (immutable)"),
)
async def get_result(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    # job_id is a known job's id here (64 hex digits), so it is safe in the header
    return await _artifact(request, backend, metrics, job_id, "zip", "application/zip", f"{job_id}.zip")


@router.head(
    "/{job_id}/result", response_class=Response, summary="The result zip's headers", responses=_head_response("the zip")
)
async def head_result(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "zip", "application/zip", f"{job_id}.zip")


@router.get(
    "/{job_id}/manifest",
    response_class=Response,
    summary="manifest.json of the result",
    responses={
        **_binary_response("application/json", "the manifest"),
        200: {
            "description": "the manifest",
            "content": {"application/json": {"schema": {"$ref": REF_TEMPLATE.format(model="Manifest")}}},
        },
    },
)
async def get_manifest(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "manifest", "application/json")


@router.head(
    "/{job_id}/manifest",
    response_class=Response,
    summary="The manifest's headers",
    responses=_head_response("the manifest"),
)
async def head_manifest(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "manifest", "application/json")


@router.get(
    "/{job_id}/preview.png",
    response_class=Response,
    summary="The exploded-view preview",
    responses=_binary_response("image/png", "preview.png"),
)
async def get_preview(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "preview", "image/png")


@router.head(
    "/{job_id}/preview.png",
    response_class=Response,
    summary="The preview's headers",
    responses=_head_response("the preview"),
)
async def head_preview(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "preview", "image/png")


@router.get(
    "/{job_id}/scene.glb",
    response_class=Response,
    summary="All pieces in place, one GLB",
    responses=_binary_response("model/gltf-binary", "scene.glb"),
)
async def get_scene(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "scene", "model/gltf-binary")


@router.head(
    "/{job_id}/scene.glb", response_class=Response, summary="scene.glb's headers", responses=_head_response("scene.glb")
)
async def head_scene(job_id: str, request: Request, backend: BackendDep, metrics: MetricsDep) -> Response:
    return await _artifact(request, backend, metrics, job_id, "scene", "model/gltf-binary")


@router.get(
    "/{job_id}/events",
    response_class=StreamingResponse,
    summary="Progress as server-sent events",
    responses={
        200: {
            "description": "`event: progress` (data: the job resource) for each change, then `event: done`",
            "content": {"text/event-stream": {"schema": SSE_EVENT}},
        },
        **problem_responses(401, 404),
    },
)
async def job_events(job_id: str, backend: BackendDep) -> StreamingResponse:
    await _get_job(backend, job_id)

    async def stream() -> AsyncIterator[str]:
        async for job in backend.subscribe(job_id, SSE_HEARTBEAT_S):
            if job is None:
                yield ": keep-alive\n\n"
                continue
            data = json.dumps(job_resource(job), separators=(",", ":"))
            yield f"event: progress\ndata: {data}\n\n"
            if job.terminal:
                yield f"event: done\ndata: {data}\n\n"

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
