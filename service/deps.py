"""Shared route dependencies as ``Annotated`` aliases.

They are ``async def`` although none awaits: FastAPI runs a plain ``def`` dependency in a worker
thread, and a thread hop per dependency per request (four on a submit or a download) was a
millisecond or more of what HTTP added to a small job, for what are attribute reads.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from .config import Settings
from .jobs.backend import JobBackend
from .metrics import Metrics
from .problems import Unauthorized


async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_backend(request: Request) -> JobBackend:
    backend: JobBackend = request.app.state.backend
    return backend


async def get_metrics(request: Request) -> Metrics:
    metrics: Metrics = request.app.state.metrics
    return metrics


T = TypeVar("T")


async def call(backend: object, fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` for a route: in a worker thread when the backend's calls block on I/O
    (``blocking_io = True``, as both backends' do: SQLite and files, Redis and S3), else here."""
    if getattr(backend, "blocking_io", False):
        return await run_in_threadpool(fn, *args)
    return fn(*args)


SettingsDep = Annotated[Settings, Depends(get_settings)]
BackendDep = Annotated[JobBackend, Depends(get_backend)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]

_bearer = HTTPBearer(auto_error=False, description="an API key, when the server has FRACTURE_API_KEYS")


def key_matches(given: str, keys: list[str]) -> bool:
    """Constant-time: every key is compared, whatever matched before."""
    ok = False
    for key in keys:
        ok |= hmac.compare_digest(given.encode(), key.encode())
    return ok


async def require_api_key(
    settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    if not settings.api_keys:
        return
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise Unauthorized(
            "this server needs an API key: send `Authorization: Bearer <key>`",
            headers={"WWW-Authenticate": 'Bearer realm="fracture"'},
        )
    if not key_matches(credentials.credentials, settings.api_keys):
        raise Unauthorized("the API key is not valid", headers={"WWW-Authenticate": 'Bearer error="invalid_token"'})
