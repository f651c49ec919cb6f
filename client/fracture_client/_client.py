"""The public clients: :class:`FractureClient` (sync) and :class:`AsyncFractureClient`.

Both take the same arguments and have the same methods; the endpoint logic that does no I/O
(building requests, reading responses) lives in ``_Endpoints`` and is shared.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import AsyncGenerator, Generator, Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Protocol, TypeVar

import httpx

from . import _constants as C
from ._base_client import AsyncAPIClient, Files, RequestOptions, SyncAPIClient
from ._exceptions import (
    APIConnectionError,
    APIResponseValidationError,
    APIStatusError,
    DownloadIntegrityError,
)
from ._files import FileInput, to_upload
from ._jobs import AsyncJob, AsyncProgressCallback, Job, ProgressCallback
from ._models import (
    FractureOptions,
    JobState,
    Manifest,
    NoiseOptions,
    OptionFields,
    PatternInfo,
    SavedPattern,
    ServiceOptions,
    StoredPattern,
    merge_options,
    with_option_fields,
)
from ._result import FractureResult
from ._streaming import ServerSentEvent, aiter_sse, iter_sse

if TYPE_CHECKING:
    from typing_extensions import Unpack

__all__ = ["AsyncFractureClient", "FractureClient"]

_FRACTURES = f"{C.API_PREFIX}/fractures"
_PATTERNS = f"{C.API_PREFIX}/patterns"
_OPTIONS = f"{C.API_PREFIX}/options"


def _job_path(job_id: str, suffix: str = "") -> str:
    if not job_id or "/" in job_id or job_id in (".", ".."):
        raise ValueError(f"not a job id: {job_id!r}")
    return f"{_FRACTURES}/{job_id}{suffix}"


def _pattern_path(pattern_id: str) -> str:
    if not pattern_id or "/" in pattern_id or pattern_id in (".", ".."):
        raise ValueError(f"not a pattern id: {pattern_id!r}")
    return f"{_PATTERNS}/{pattern_id}"


def _etag_of_file(path: Path) -> str | None:
    """The ETag the service would give ``path`` (``"<sha256>"``), or None when absent."""
    if not path.is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(C.CHUNK_SIZE), b""):
            h.update(chunk)
    return f'"{h.hexdigest()}"'


class _FromDict(Protocol):
    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Any: ...


_Model = TypeVar("_Model", bound=_FromDict)


def _parsed(model: type[_Model], data: Any, what: str, response: httpx.Response | None) -> _Model:
    """``model.from_dict(data)``, or the SDK's validation error saying that ``what`` was malformed."""
    if not isinstance(data, Mapping):
        raise APIResponseValidationError(f"expected the {what} as a JSON object", response=response)
    try:
        return model.from_dict(data)  # type: ignore[no-any-return]
    except (TypeError, ValueError) as exc:
        raise APIResponseValidationError(f"malformed {what}: {exc}", response=response) from exc


class _Digest:
    """sha256 of a download, checked against the response's ETag when that is a sha256."""

    def __init__(self, response: httpx.Response) -> None:
        tag = response.headers.get("etag", "").removeprefix("W/").strip('"')
        self.expected = tag.lower() if len(tag) == 64 and all(c in "0123456789abcdefABCDEF" for c in tag) else None
        self.request = response.request
        self._h = hashlib.sha256()

    def update(self, chunk: bytes) -> None:
        self._h.update(chunk)

    def verify(self) -> None:
        if self.expected is not None and self._h.hexdigest() != self.expected:
            raise DownloadIntegrityError(
                f"downloaded zip does not match its ETag (sha256 {self._h.hexdigest()[:12]}… != {self.expected[:12]}…)",
                request=self.request,
            )


class _Endpoints:
    """Request builders and response readers shared by both clients (no I/O)."""

    @staticmethod
    def _submit_request(
        file: FileInput,
        *,
        filename: str | None,
        options: FractureOptions | Mapping[str, Any] | None,
        overrides: Mapping[str, Any],
        wait: float | None,
        timeout: float | httpx.Timeout | None,
    ) -> RequestOptions:
        upload = to_upload(file, filename)
        opts = merge_options(options, overrides)

        def files(stack: contextlib.ExitStack) -> Files:
            return {"mesh": (upload.filename, upload.open(stack), upload.content_type)}

        headers: dict[str, str] = {}
        if wait is not None and wait > 0:
            headers["Prefer"] = f"wait={int(wait)}"
            if timeout is None:
                timeout = httpx.Timeout(max(float(wait) + 30.0, C.DEFAULT_TIMEOUT.read or 60.0), connect=5.0)
        return RequestOptions(
            "POST",
            _FRACTURES,
            files=files,
            data={"options": json.dumps(opts, separators=(",", ":"), sort_keys=True)},
            headers=headers,
            timeout=timeout,
        )

    @staticmethod
    def _state(data: Any, response: httpx.Response | None = None) -> JobState:
        return _parsed(JobState, data, "job resource", response)

    @classmethod
    def _states_from_event(cls, sse: ServerSentEvent) -> JobState | None:
        if sse.event not in ("progress", "done", "message", "status") or not sse.data.strip():
            return None
        try:
            data = sse.json()
        except ValueError:
            return None
        if isinstance(data, Mapping) and isinstance(data.get("job"), Mapping):
            data = data["job"]
        if not isinstance(data, Mapping) or "id" not in data or "status" not in data:
            return None
        return cls._state(data)

    @staticmethod
    def _events_request(job_id: str, read_timeout: float) -> RequestOptions:
        return RequestOptions(
            "GET",
            _job_path(job_id, "/events"),
            headers={"Accept": "text/event-stream", "Cache-Control": "no-cache"},
            timeout=httpx.Timeout(read_timeout, connect=5.0),
            max_retries=0,
        )

    @staticmethod
    def _download_request(job_id: str, etag: str | None) -> RequestOptions:
        headers = {"Accept": "application/zip"}
        if etag:
            headers["If-None-Match"] = etag
        return RequestOptions("GET", _job_path(job_id, "/result"), headers=headers)

    @staticmethod
    def _save_pattern_request(
        sites: SavedPattern | Sequence[Sequence[float]],
        name: str | None,
        description: str,
        noise: NoiseOptions | Mapping[str, Any] | None,
    ) -> RequestOptions:
        if isinstance(sites, SavedPattern):
            pattern = sites
        else:
            pattern = SavedPattern(sites=sites, name=name, description=description or None, noise=noise)
        # retried like any request: the pattern's id is its content hash, so a second save is a no-op
        return RequestOptions("POST", _PATTERNS, json=pattern.to_dict())

    @staticmethod
    def _pattern_list(data: Any, response: httpx.Response | None = None) -> list[PatternInfo]:
        items = data.get("patterns", data.get("items")) if isinstance(data, Mapping) else data
        if not isinstance(items, list):
            raise APIResponseValidationError("expected a list of patterns", response=response)
        return [PatternInfo.from_dict(p) for p in items if isinstance(p, Mapping)]

    @staticmethod
    def _stored_pattern(data: Any, response: httpx.Response | None = None) -> StoredPattern:
        return _parsed(StoredPattern, data, "saved pattern", response)

    @staticmethod
    def _options_info(data: Any, response: httpx.Response | None = None) -> ServiceOptions:
        return _parsed(ServiceOptions, data, "options description", response)

    @staticmethod
    def _check_event_stream(response: httpx.Response) -> None:
        ctype = response.headers.get("content-type", "")
        if "text/event-stream" not in ctype:
            raise APIStatusError(
                f"/events answered {ctype or 'no content type'}, not an event stream",
                response=response,
                status_code=406,
            )


class FractureClient(SyncAPIClient, _Endpoints):
    """Client of the fracture service.

    ``base_url`` defaults to ``$FRACTURE_URL`` (else ``http://127.0.0.1:8000``), ``api_key`` to
    ``$FRACTURE_API_KEY``. ``timeout`` is per request (seconds or an ``httpx.Timeout``);
    ``max_retries`` retries connection errors, 408, 429 and 5xx with exponential backoff and
    jitter, honouring ``Retry-After`` (safe for uploads: the job id is the content hash).

    Example::

        from fracture_client import FractureClient, ImpactSites

        with FractureClient() as client:
            result = client.fracture(
                "assets/plank.glb",
                pieces=20,
                sites=ImpactSites(point=(0.0, 0.1, 0.0), radius=0.2),
                density=700.0,
            )
            result.save("build/plank")
    """

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: float | httpx.Timeout | None = None,
        max_retries: int | None = None,
        default_headers: Mapping[str, str] | None = None,
        http_client: httpx.Client | None = None,
    ) -> None:
        super().__init__(
            base_url=base_url,
            api_key=api_key,
            timeout=timeout,
            max_retries=max_retries,
            default_headers=default_headers,
            http_client=http_client,
        )

    # ---- jobs

    @with_option_fields
    def submit(
        self,
        file: FileInput,
        *,
        options: FractureOptions | Mapping[str, Any] | None = None,
        filename: str | None = None,
        wait: float | None = None,
        timeout: float | httpx.Timeout | None = None,
        **option_fields: Unpack[OptionFields],
    ) -> Job:
        """Upload a mesh and start (or find) its fracture job.

        ``file`` is a path, bytes or a binary file object (glTF/GLB, a zip of a ``.gltf``, OBJ,
        STL, PLY). The option keywords are the fields of :class:`FractureOptions` (``pieces``,
        ``seed``, ``sites``, ``collision``, ``levels``, ``noise``…; unset: the service's default)
        and override those in ``options``. ``wait`` asks the service to
        hold the response up to that many seconds (``Prefer: wait``), so that small jobs come
        back finished and bad input raises at once. ``job.cached`` is True when the service
        answered 200: it already had the result (or, with ``wait``, finished within it).

        >>> job = client.submit("rock.glb", pieces=8, seed=3)       # doctest: +SKIP
        >>> job.status                                              # doctest: +SKIP
        'queued'
        """
        request = self._submit_request(
            file, filename=filename, options=options, overrides=option_fields, wait=wait, timeout=timeout
        )
        response = self.request(request)
        return Job(self, self._state(self.parse_json(response), response), cached=response.status_code == 200)

    def retrieve(self, job_id: str) -> Job:
        """The job with this id (``GET /v1/fractures/{id}``), e.g. one submitted by another
        process: the id is the content hash, so it is all a later run needs.

        >>> client.retrieve(job_id).wait(timeout=60).status         # doctest: +SKIP
        'succeeded'
        """
        return Job(self, self._get_state(job_id))

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued or running job; returns it as it is afterwards."""
        return Job(self, self._cancel_state(job_id))

    def manifest(self, job_id: str) -> Manifest:
        """The typed manifest of a finished job, without downloading the zip."""
        data = self.get_json(_job_path(job_id, "/manifest"))
        if not isinstance(data, Mapping):
            raise APIResponseValidationError("manifest is not a JSON object")
        return Manifest.from_dict(data)

    def preview_png(self, job_id: str) -> bytes:
        """The exploded-view preview image of a finished job."""
        return self.request(RequestOptions("GET", _job_path(job_id, "/preview.png"))).content

    def result(
        self, job_id: str, path: str | os.PathLike[str] | None = None, *, timeout: float | None = None
    ) -> FractureResult:
        """Wait for the job, download its zip and open it (see :meth:`Job.result`)."""
        return self.retrieve(job_id).result(path, timeout=timeout)

    def download(self, job_id: str, path: str | os.PathLike[str]) -> Path:
        """Stream the result zip of a finished job to ``path`` (atomically); returns the path.

        The bytes are checked against the ETag (the zip's sha256). When ``path`` already holds
        the same zip the service answers 304 and nothing is transferred.
        """
        target = Path(path)
        etag = _etag_of_file(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        part = target.with_name(target.name + ".part")
        try:
            with open(part, "w+b") as out:
                changed = self._fetch_result(job_id, out, etag)
            if changed:
                os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)
        return target

    def _fetch_result(self, job_id: str, out: IO[bytes], if_none_match: str | None) -> bool:
        """Stream the zip into ``out`` (emptied before each try); False when unchanged (304)."""
        attempt = 0
        while True:
            out.seek(0)
            out.truncate()
            try:
                with self.stream(self._download_request(job_id, if_none_match)) as response:
                    if response.status_code == 304:
                        return False
                    digest = _Digest(response)
                    for chunk in response.iter_bytes(C.CHUNK_SIZE):
                        out.write(chunk)
                        digest.update(chunk)
                    digest.verify()
                return True
            except APIConnectionError:
                if attempt >= self.max_retries:
                    raise
                self.sleep(self.retry_delay(attempt))
                attempt += 1

    @with_option_fields
    def fracture(
        self,
        file: FileInput,
        *,
        path: str | os.PathLike[str] | None = None,
        timeout: float | None = None,
        on_progress: ProgressCallback | None = None,
        options: FractureOptions | Mapping[str, Any] | None = None,
        filename: str | None = None,
        **option_fields: Unpack[OptionFields],
    ) -> FractureResult:
        """Submit, wait and download in one call; ``path`` keeps the zip there. The option
        keywords are those of :meth:`submit`.

        >>> with client.fracture("duck.glb", pieces=8) as result:   # doctest: +SKIP
        ...     result.save("build/duck")
        """
        job = self.submit(file, options=options, filename=filename, **option_fields)
        job.wait(timeout, on_progress=on_progress)
        return job.result(path)

    # ---- service

    def patterns(self) -> list[PatternInfo]:
        """The fracture patterns this service has, built-in and saved (``GET /v1/patterns``).

        >>> [p.name for p in client.patterns() if p.kind == "builtin"]   # doctest: +SKIP
        ['brick', 'chunks', 'clustered', 'radial', 'shatter', 'slabs', 'slice', 'splinter']
        """
        response = self.request(RequestOptions("GET", _PATTERNS))
        return self._pattern_list(self.parse_json(response), response)

    def pattern(self, pattern_id: str) -> StoredPattern:
        """A saved pattern with its sites (``GET /v1/patterns/{id}``)."""
        response = self.request(RequestOptions("GET", _pattern_path(pattern_id)))
        return self._stored_pattern(self.parse_json(response), response)

    def save_pattern(
        self,
        sites: SavedPattern | Sequence[Sequence[float]],
        name: str | None = None,
        description: str = "",
        noise: NoiseOptions | Mapping[str, Any] | None = None,
    ) -> StoredPattern:
        """Save a fracture pattern of your own (``POST /v1/patterns``) and use it in any job by id
        or ``name``, like a built-in one.

        ``sites`` are in the pattern's unit frame (about ±1; a job places them by point, scale and
        rotation), or a whole :class:`SavedPattern`. ``noise`` is used by jobs that give none.
        Saving the same sites and noise again gives the same id (and updates name and
        description).

        >>> wall = client.save_pattern([(x / 4, y / 4, 0) for x in range(-3, 4) for y in range(-3, 4)],
        ...                            name="wall-grid")                              # doctest: +SKIP
        >>> client.fracture("wall.glb", sites=wall.place(scale=2.0))                  # doctest: +SKIP
        """
        response = self.request(self._save_pattern_request(sites, name, description, noise))
        return self._stored_pattern(self.parse_json(response), response)

    def options_info(self) -> ServiceOptions:
        """The options this service takes: their JSON schema, defaults and the service's limits
        (``GET /v1/options``)."""
        response = self.request(RequestOptions("GET", _OPTIONS))
        return self._options_info(self.parse_json(response), response)

    def health(self) -> bool:
        """True when ``/healthz`` answers 2xx (no retries)."""
        try:
            self.request(RequestOptions("GET", "/healthz", max_retries=0))
        except (APIConnectionError, APIStatusError):
            return False
        return True

    # ---- used by Job

    def _get_state(self, job_id: str) -> JobState:
        response = self.request(RequestOptions("GET", _job_path(job_id)))
        return self._state(self.parse_json(response), response)

    def _cancel_state(self, job_id: str) -> JobState:
        response = self.request(RequestOptions("DELETE", _job_path(job_id)))
        if response.status_code == 204 or not response.content:
            return self._get_state(job_id)
        return self._state(self.parse_json(response), response)

    def _iter_event_states(self, job_id: str, *, read_timeout: float) -> Generator[JobState, None, None]:
        with self.stream(self._events_request(job_id, read_timeout)) as response:
            self._check_event_stream(response)
            try:
                for sse in iter_sse(response):
                    state = self._states_from_event(sse)
                    if state is not None:
                        yield state
            except httpx.ReadTimeout:
                return  # a quiet stream (long queue, long stage): the caller polls and reopens it
            except httpx.TransportError as exc:
                raise self._connection_error(exc, response.request) from exc

    def _open_result(self, job_id: str, state: JobState, path: str | os.PathLike[str] | None) -> FractureResult:
        etag = state.result.etag if state.result else None
        if path is not None:
            return FractureResult(self.download(job_id, path), job=state, etag=etag)
        spool: IO[bytes] = tempfile.SpooledTemporaryFile(max_size=C.SPOOL_MAX_MEMORY)  # noqa: SIM115
        try:
            self._fetch_result(job_id, spool, None)
        except BaseException:
            spool.close()
            raise
        return FractureResult(spool, job=state, etag=etag, cleanup=True)


class AsyncFractureClient(AsyncAPIClient, _Endpoints):
    """Async client of the fracture service; same arguments and methods as
    :class:`FractureClient`, awaitable.

    Example::

        import asyncio
        from fracture_client import AsyncFractureClient

        async def main() -> None:
            async with AsyncFractureClient() as client:
                jobs = [await client.submit(p, pieces=10) for p in ("a.glb", "b.glb")]
                for job in jobs:
                    (await job.result(f"build/{job.id[:8]}.zip")).close()

        asyncio.run(main())
    """

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: float | httpx.Timeout | None = None,
        max_retries: int | None = None,
        default_headers: Mapping[str, str] | None = None,
        http_client: httpx.AsyncClient | None = None,
    ) -> None:
        super().__init__(
            base_url=base_url,
            api_key=api_key,
            timeout=timeout,
            max_retries=max_retries,
            default_headers=default_headers,
            http_client=http_client,
        )

    @with_option_fields
    async def submit(
        self,
        file: FileInput,
        *,
        options: FractureOptions | Mapping[str, Any] | None = None,
        filename: str | None = None,
        wait: float | None = None,
        timeout: float | httpx.Timeout | None = None,
        **option_fields: Unpack[OptionFields],
    ) -> AsyncJob:
        """Upload a mesh and start (or find) its job; see :meth:`FractureClient.submit`."""
        request = self._submit_request(
            file, filename=filename, options=options, overrides=option_fields, wait=wait, timeout=timeout
        )
        response = await self.request(request)
        return AsyncJob(self, self._state(self.parse_json(response), response), cached=response.status_code == 200)

    async def retrieve(self, job_id: str) -> AsyncJob:
        """The job with this id; see :meth:`FractureClient.retrieve`."""
        return AsyncJob(self, await self._get_state(job_id))

    async def cancel(self, job_id: str) -> AsyncJob:
        """Cancel a queued or running job; see :meth:`FractureClient.cancel`."""
        return AsyncJob(self, await self._cancel_state(job_id))

    async def manifest(self, job_id: str) -> Manifest:
        """The typed manifest of a finished job; see :meth:`FractureClient.manifest`."""
        data = await self.get_json(_job_path(job_id, "/manifest"))
        if not isinstance(data, Mapping):
            raise APIResponseValidationError("manifest is not a JSON object")
        return Manifest.from_dict(data)

    async def preview_png(self, job_id: str) -> bytes:
        """The exploded-view preview image of a finished job."""
        return (await self.request(RequestOptions("GET", _job_path(job_id, "/preview.png")))).content

    async def result(
        self, job_id: str, path: str | os.PathLike[str] | None = None, *, timeout: float | None = None
    ) -> FractureResult:
        """Wait for the job, download its zip and open it; see :meth:`FractureClient.result`."""
        return await (await self.retrieve(job_id)).result(path, timeout=timeout)

    async def download(self, job_id: str, path: str | os.PathLike[str]) -> Path:
        """Stream the result zip to ``path``; see :meth:`FractureClient.download`."""
        target = Path(path)
        etag = _etag_of_file(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        part = target.with_name(target.name + ".part")
        try:
            with open(part, "w+b") as out:
                changed = await self._fetch_result(job_id, out, etag)
            if changed:
                os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)
        return target

    async def _fetch_result(self, job_id: str, out: IO[bytes], if_none_match: str | None) -> bool:
        attempt = 0
        while True:
            out.seek(0)
            out.truncate()
            try:
                async with self.stream(self._download_request(job_id, if_none_match)) as response:
                    if response.status_code == 304:
                        return False
                    digest = _Digest(response)
                    async for chunk in response.aiter_bytes(C.CHUNK_SIZE):
                        out.write(chunk)
                        digest.update(chunk)
                    digest.verify()
                return True
            except APIConnectionError:
                if attempt >= self.max_retries:
                    raise
                await self.sleep(self.retry_delay(attempt))
                attempt += 1

    @with_option_fields
    async def fracture(
        self,
        file: FileInput,
        *,
        path: str | os.PathLike[str] | None = None,
        timeout: float | None = None,
        on_progress: AsyncProgressCallback | None = None,
        options: FractureOptions | Mapping[str, Any] | None = None,
        filename: str | None = None,
        **option_fields: Unpack[OptionFields],
    ) -> FractureResult:
        """Submit, wait and download in one call; see :meth:`FractureClient.fracture`."""
        job = await self.submit(file, options=options, filename=filename, **option_fields)
        await job.wait(timeout, on_progress=on_progress)
        return await job.result(path)

    async def patterns(self) -> list[PatternInfo]:
        """The fracture patterns, built-in and saved; see :meth:`FractureClient.patterns`."""
        response = await self.request(RequestOptions("GET", _PATTERNS))
        return self._pattern_list(self.parse_json(response), response)

    async def pattern(self, pattern_id: str) -> StoredPattern:
        """A saved pattern with its sites; see :meth:`FractureClient.pattern`."""
        response = await self.request(RequestOptions("GET", _pattern_path(pattern_id)))
        return self._stored_pattern(self.parse_json(response), response)

    async def save_pattern(
        self,
        sites: SavedPattern | Sequence[Sequence[float]],
        name: str | None = None,
        description: str = "",
        noise: NoiseOptions | Mapping[str, Any] | None = None,
    ) -> StoredPattern:
        """Save a fracture pattern of your own; see :meth:`FractureClient.save_pattern`."""
        response = await self.request(self._save_pattern_request(sites, name, description, noise))
        return self._stored_pattern(self.parse_json(response), response)

    async def options_info(self) -> ServiceOptions:
        """The options this service takes, their defaults and limits; see
        :meth:`FractureClient.options_info`."""
        response = await self.request(RequestOptions("GET", _OPTIONS))
        return self._options_info(self.parse_json(response), response)

    async def health(self) -> bool:
        """True when ``/healthz`` answers 2xx (no retries)."""
        try:
            await self.request(RequestOptions("GET", "/healthz", max_retries=0))
        except (APIConnectionError, APIStatusError):
            return False
        return True

    async def _get_state(self, job_id: str) -> JobState:
        response = await self.request(RequestOptions("GET", _job_path(job_id)))
        return self._state(self.parse_json(response), response)

    async def _cancel_state(self, job_id: str) -> JobState:
        response = await self.request(RequestOptions("DELETE", _job_path(job_id)))
        if response.status_code == 204 or not response.content:
            return await self._get_state(job_id)
        return self._state(self.parse_json(response), response)

    async def _iter_event_states(self, job_id: str, *, read_timeout: float) -> AsyncGenerator[JobState, None]:
        async with self.stream(self._events_request(job_id, read_timeout)) as response:
            self._check_event_stream(response)
            try:
                async for sse in aiter_sse(response):
                    state = self._states_from_event(sse)
                    if state is not None:
                        yield state
            except httpx.ReadTimeout:
                return  # a quiet stream: the caller polls and reopens it
            except httpx.TransportError as exc:
                raise self._connection_error(exc, response.request) from exc

    async def _open_result(self, job_id: str, state: JobState, path: str | os.PathLike[str] | None) -> FractureResult:
        etag = state.result.etag if state.result else None
        if path is not None:
            return FractureResult(await self.download(job_id, path), job=state, etag=etag)
        spool: IO[bytes] = tempfile.SpooledTemporaryFile(max_size=C.SPOOL_MAX_MEMORY)  # noqa: SIM115
        try:
            await self._fetch_result(job_id, spool, None)
        except BaseException:
            spool.close()
            raise
        return FractureResult(spool, job=state, etag=etag, cleanup=True)
