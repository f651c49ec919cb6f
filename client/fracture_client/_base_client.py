"""The private core shared by :class:`FractureClient` and :class:`AsyncFractureClient`.

``BaseClient`` holds everything that does no I/O: settings resolution, headers, the retry
policy (which responses to retry, how long to sleep), request building and error mapping.
``SyncAPIClient`` and ``AsyncAPIClient`` add the request loop on top of ``httpx.Client`` /
``httpx.AsyncClient``; the public clients (``_client.py``) only add the fracture endpoints.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import platform
import random
import time
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import IO, Any, TypeVar

import httpx

from . import _constants as C
from ._exceptions import (
    APIConnectionError,
    APIResponseValidationError,
    APIStatusError,
    APITimeoutError,
    error_from_response,
    parse_retry_after,
)
from ._version import __version__

__all__ = ["AsyncAPIClient", "BaseClient", "RequestOptions", "SyncAPIClient"]

#: a multipart ``files`` mapping for httpx: name -> (filename, bytes | file, content type)
FileTuple = tuple[str, "bytes | IO[bytes]", str]
Files = dict[str, FileTuple]

_SelfT = TypeVar("_SelfT")


@dataclass
class RequestOptions:
    """One logical request; rebuilt into a fresh ``httpx.Request`` on every attempt.

    ``files`` is a factory so that a file opened from a path is reopened (and rewound) when the
    upload is retried; the ExitStack it receives closes whatever it opened.
    """

    method: str
    url: str
    params: Mapping[str, Any] | None = None
    json: Any = None
    data: Mapping[str, Any] | None = None
    content: bytes | None = None
    files: Callable[[contextlib.ExitStack], Files] | None = None
    headers: Mapping[str, str] = field(default_factory=dict)
    timeout: float | httpx.Timeout | None = None
    max_retries: int | None = None


class BaseClient:
    """Settings, headers and the retry policy; no I/O."""

    base_url: str
    api_key: str | None
    timeout: httpx.Timeout
    max_retries: int

    def __init__(
        self,
        *,
        base_url: str | None,
        api_key: str | None,
        timeout: float | httpx.Timeout | None,
        max_retries: int | None,
        default_headers: Mapping[str, str] | None,
    ) -> None:
        url = base_url or os.environ.get(C.ENV_BASE_URL) or C.DEFAULT_BASE_URL
        self.base_url = url.rstrip("/")
        self.api_key = api_key if api_key is not None else (os.environ.get(C.ENV_API_KEY) or None)
        if timeout is None:
            self.timeout = C.DEFAULT_TIMEOUT
        elif isinstance(timeout, httpx.Timeout):
            self.timeout = timeout
        else:
            self.timeout = httpx.Timeout(float(timeout), connect=min(float(timeout), C.DEFAULT_TIMEOUT.connect or 5.0))
        self.max_retries = C.DEFAULT_MAX_RETRIES if max_retries is None else int(max_retries)
        if self.max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self._default_headers = dict(default_headers or {})

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_url={self.base_url!r})"

    # ---- headers

    @property
    def user_agent(self) -> str:
        """``fracture-client/<version> httpx/<version> python/<version>``."""
        return f"fracture-client/{__version__} httpx/{httpx.__version__} python/{platform.python_version()}"

    def default_headers(self) -> dict[str, str]:
        """Headers sent with every request: User-Agent, Accept, the API key, ``default_headers``."""
        headers = {"User-Agent": self.user_agent, "Accept": "application/json, application/problem+json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        headers.update(self._default_headers)
        return headers

    # ---- retry policy

    @staticmethod
    def should_retry(response: httpx.Response) -> bool:
        """Retry 408, 429 and 5xx, unless the server says ``X-Should-Retry: false``."""
        hint = response.headers.get("x-should-retry")
        if hint == "true":
            return True
        if hint == "false":
            return False
        return response.status_code in C.RETRYABLE_STATUSES

    @staticmethod
    def retry_delay(attempt: int, response: httpx.Response | None = None) -> float:
        """Seconds to sleep before retry number ``attempt`` (0-based).

        The server's ``Retry-After`` wins when it is given and at most ``MAX_RETRY_AFTER``;
        otherwise exponential backoff from ``INITIAL_RETRY_DELAY``, capped at
        ``MAX_RETRY_DELAY``, with up to 25 % jitter so that many clients do not retry in step.
        """
        if response is not None:
            after = parse_retry_after(response.headers.get("retry-after"))
            if after is not None and after <= C.MAX_RETRY_AFTER:
                return after + random.uniform(0, min(0.25, after * 0.1 + 0.05))
        delay = min(C.INITIAL_RETRY_DELAY * (2.0**attempt), C.MAX_RETRY_DELAY)
        return delay * (1.0 - 0.25 * random.random())

    def _retries_for(self, options: RequestOptions) -> int:
        return self.max_retries if options.max_retries is None else options.max_retries

    def _build_request(
        self, http: httpx.Client | httpx.AsyncClient, options: RequestOptions, stack: contextlib.ExitStack
    ) -> httpx.Request:
        headers = self.default_headers()
        headers.update(options.headers)
        kwargs: dict[str, Any] = {"params": options.params, "headers": headers}
        if options.files is not None:
            kwargs["files"] = options.files(stack)
            if options.data is not None:
                kwargs["data"] = dict(options.data)
        elif options.json is not None:
            kwargs["json"] = options.json
        elif options.content is not None:
            kwargs["content"] = options.content
        if options.timeout is not None:
            kwargs["timeout"] = options.timeout
        return http.build_request(options.method, options.url, **kwargs)

    @staticmethod
    def _connection_error(exc: httpx.TransportError, request: httpx.Request | None) -> APIConnectionError:
        if isinstance(exc, httpx.TimeoutException):
            return APITimeoutError(f"request timed out: {exc}", request=request)
        return APIConnectionError(f"connection error: {exc or type(exc).__name__}", request=request)

    @staticmethod
    def parse_json(response: httpx.Response) -> Any:
        """The body as JSON, or :class:`APIResponseValidationError`."""
        try:
            return response.json()
        except (ValueError, UnicodeDecodeError) as exc:
            raise APIResponseValidationError(
                f"expected JSON from {response.request.method} {response.request.url}, got "
                f"{response.headers.get('content-type', 'no content type')}",
                response=response,
            ) from exc


class SyncAPIClient(BaseClient):
    """The request loop over ``httpx.Client`` with retries."""

    def __init__(
        self,
        *,
        base_url: str | None,
        api_key: str | None,
        timeout: float | httpx.Timeout | None,
        max_retries: int | None,
        default_headers: Mapping[str, str] | None,
        http_client: httpx.Client | None,
    ) -> None:
        super().__init__(
            base_url=base_url,
            api_key=api_key,
            timeout=timeout,
            max_retries=max_retries,
            default_headers=default_headers,
        )
        self._owns_http = http_client is None
        self._http = http_client or httpx.Client(base_url=self.base_url, timeout=self.timeout, follow_redirects=True)
        if http_client is not None and not str(http_client.base_url):
            http_client.base_url = httpx.URL(self.base_url)

    @property
    def http_client(self) -> httpx.Client:
        """The underlying ``httpx.Client`` (for event hooks, proxies…)."""
        return self._http

    def close(self) -> None:
        """Close the connection pool (when the client created it)."""
        if self._owns_http:
            self._http.close()

    def __enter__(self: _SelfT) -> _SelfT:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def sleep(self, seconds: float) -> None:
        """How the client waits between retries and polls (replaceable in tests)."""
        time.sleep(seconds)

    def request(self, options: RequestOptions) -> httpx.Response:
        """Send with retries; returns the read response or raises the typed error."""
        with self.stream(options) as response:
            response.read()
            return response

    @contextlib.contextmanager
    def stream(self, options: RequestOptions) -> Iterator[httpx.Response]:
        """Send with retries; yields the (unread) successful response and closes it after."""
        retries = self._retries_for(options)
        attempt = 0
        while True:
            with contextlib.ExitStack() as stack:
                request = self._build_request(self._http, options, stack)
                try:
                    response = self._http.send(request, stream=True)
                except httpx.TransportError as exc:
                    if attempt < retries:
                        self.sleep(self.retry_delay(attempt))
                        attempt += 1
                        continue
                    raise self._connection_error(exc, request) from exc
            if response.is_error:
                if attempt < retries and self.should_retry(response):
                    delay = self.retry_delay(attempt, response)
                    response.close()
                    self.sleep(delay)
                    attempt += 1
                    continue
                try:
                    response.read()
                except httpx.TransportError as exc:
                    raise self._connection_error(exc, response.request) from exc
                finally:
                    response.close()
                raise error_from_response(response)
            try:
                yield response
            except httpx.TransportError as exc:
                raise self._connection_error(exc, response.request) from exc
            finally:
                response.close()
            return

    def get_json(self, url: str, **kwargs: Any) -> Any:
        """``GET url`` with retries, parsed as JSON."""
        return self.parse_json(self.request(RequestOptions("GET", url, **kwargs)))


class AsyncAPIClient(BaseClient):
    """The request loop over ``httpx.AsyncClient`` with retries."""

    def __init__(
        self,
        *,
        base_url: str | None,
        api_key: str | None,
        timeout: float | httpx.Timeout | None,
        max_retries: int | None,
        default_headers: Mapping[str, str] | None,
        http_client: httpx.AsyncClient | None,
    ) -> None:
        super().__init__(
            base_url=base_url,
            api_key=api_key,
            timeout=timeout,
            max_retries=max_retries,
            default_headers=default_headers,
        )
        self._owns_http = http_client is None
        self._http = http_client or httpx.AsyncClient(
            base_url=self.base_url, timeout=self.timeout, follow_redirects=True
        )
        if http_client is not None and not str(http_client.base_url):
            http_client.base_url = httpx.URL(self.base_url)

    @property
    def http_client(self) -> httpx.AsyncClient:
        """The underlying ``httpx.AsyncClient``."""
        return self._http

    async def close(self) -> None:
        """Close the connection pool (when the client created it)."""
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self: _SelfT) -> _SelfT:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()  # type: ignore[attr-defined]

    async def sleep(self, seconds: float) -> None:
        """How the client waits between retries and polls (replaceable in tests)."""
        await asyncio.sleep(seconds)

    async def request(self, options: RequestOptions) -> httpx.Response:
        """Send with retries; returns the read response or raises the typed error."""
        async with self.stream(options) as response:
            await response.aread()
            return response

    @contextlib.asynccontextmanager
    async def stream(self, options: RequestOptions) -> AsyncIterator[httpx.Response]:
        """Send with retries; yields the (unread) successful response and closes it after."""
        retries = self._retries_for(options)
        attempt = 0
        while True:
            with contextlib.ExitStack() as stack:
                request = self._build_request(self._http, options, stack)
                try:
                    response = await self._http.send(request, stream=True)
                except httpx.TransportError as exc:
                    if attempt < retries:
                        await self.sleep(self.retry_delay(attempt))
                        attempt += 1
                        continue
                    raise self._connection_error(exc, request) from exc
            if response.is_error:
                if attempt < retries and self.should_retry(response):
                    delay = self.retry_delay(attempt, response)
                    await response.aclose()
                    await self.sleep(delay)
                    attempt += 1
                    continue
                try:
                    await response.aread()
                except httpx.TransportError as exc:
                    raise self._connection_error(exc, response.request) from exc
                finally:
                    await response.aclose()
                raise error_from_response(response)
            try:
                yield response
            except httpx.TransportError as exc:
                raise self._connection_error(exc, response.request) from exc
            finally:
                await response.aclose()
            return

    async def get_json(self, url: str, **kwargs: Any) -> Any:
        """``GET url`` with retries, parsed as JSON."""
        return self.parse_json(await self.request(RequestOptions("GET", url, **kwargs)))


def is_status_error(exc: BaseException, *statuses: int) -> bool:
    return isinstance(exc, APIStatusError) and exc.status_code in statuses
