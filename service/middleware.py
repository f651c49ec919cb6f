"""Pure-ASGI middleware: a request id for every request, one log line and metrics per request."""

from __future__ import annotations

import logging
import re
import time
import uuid
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .logs import event, request_id_var
from .metrics import Metrics
from .problems import problem_response

log = logging.getLogger("fracture.http")
_VALID_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


class RequestContext:
    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        incoming = dict(scope["headers"]).get(b"x-request-id", b"").decode("latin-1")
        request_id = incoming if _VALID_ID.match(incoming) else uuid.uuid4().hex
        token = request_id_var.set(request_id)
        started = time.perf_counter()
        status = 500
        started_response = False

        async def send_with_id(message: Message) -> None:
            nonlocal status, started_response
            if message["type"] == "http.response.start":
                status, started_response = message["status"], True
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], (b"x-request-id", request_id.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception:
            # a bug, not a bad request: log it, answer a problem if nothing was sent yet
            log.exception("unhandled error", extra={"fields": {"path": scope["path"]}})
            if not started_response:
                status = 500
                await problem_response("internal-error", "the server hit an unexpected error; it has been logged")(
                    scope, receive, send_with_id
                )
        finally:
            elapsed = time.perf_counter() - started
            route: Any = scope.get("route")
            template = getattr(route, "path", None) or ("/static" if scope["path"].startswith("/static") else "other")
            method = scope["method"]
            self.metrics.http_requests.labels(method, template, str(status)).inc()
            self.metrics.http_seconds.labels(method, template).observe(elapsed)
            fields: dict[str, Any] = {
                "method": method,
                "path": scope["path"],
                "status": status,
                "ms": round(elapsed * 1000, 2),
            }
            job_id = (scope.get("path_params") or {}).get("job_id")
            if job_id:
                fields["job_id"] = job_id
            event(log, "request", logging.INFO if status < 500 else logging.ERROR, **fields)
            request_id_var.reset(token)
