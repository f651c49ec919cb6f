"""What the service asks of uvicorn: a bounded request head, and problem+json for what it refuses.

uvicorn answers a request it cannot parse itself, before the app sees it, with a ``400
text/plain``: a request line or headers over h11's buffer limit (a 10 MB options query
string), or bytes that are not HTTP/1.1. ``ProblemH11Protocol`` is uvicorn's HTTP/1.1 protocol
answering those with a problem like every other error of the service: ``414`` for a request
line over ``MAX_REQUEST_HEAD_BYTES``, ``431`` for headers over it, ``400`` for the rest, all
``/problems/invalid-request``. It then reads and drops what the client is still sending before
closing (a lingering close), so the client reads the answer instead of a connection reset.

The limit matches the multipart ``options`` field's (``uploads.MAX_FIELD_BYTES``): options
that fit in a form field fit in the query string too.
"""

from __future__ import annotations

import json
import uuid
from typing import TYPE_CHECKING, Any

from uvicorn.protocols.http.h11_impl import H11Protocol

from .problems import PROBLEM_MEDIA_TYPE, problem_dict
from .uploads import MAX_FIELD_BYTES

if TYPE_CHECKING:
    from .config import Settings

#: request line plus headers; h11 refuses a longer head before the app sees it
MAX_REQUEST_HEAD_BYTES = MAX_FIELD_BYTES + 64 * 1024
#: how long a refused request's remaining bytes are read (and dropped) before the connection closes
LINGER_S = 5.0
_REASONS = {400: b"Bad Request", 414: b"URI Too Long", 431: b"Request Header Fields Too Large"}


def server_options(settings: Settings) -> dict[str, Any]:
    """Keyword arguments for ``uvicorn.run`` / ``uvicorn.Config`` (besides host, port and logs)."""
    return {"http": ProblemH11Protocol, "h11_max_incomplete_event_size": MAX_REQUEST_HEAD_BYTES}


def refusal(pending: bytes, limit: int) -> tuple[int, str]:
    """The status and detail for a request h11 could not parse, from the bytes it holds."""
    if len(pending) <= limit:
        return 400, "the request is not valid HTTP/1.1"
    line_end = pending.find(b"\r\n")
    if line_end < 0 or line_end > limit:
        return 414, (
            f"the request line is longer than this server's limit of {limit} bytes: send long options "
            "in the multipart `options` field"
        )
    return 431, f"the request's headers are longer than this server's limit of {limit} bytes"


class ProblemH11Protocol(H11Protocol):
    _refused = False

    def data_received(self, data: bytes) -> None:
        if self._refused:
            return  # the rest of a refused request: read and dropped until the linger ends
        super().data_received(data)

    def send_400_response(self, msg: str) -> None:
        limit = self.config.h11_max_incomplete_event_size or MAX_REQUEST_HEAD_BYTES
        status, detail = refusal(self.conn.trailing_data[0], limit)
        request_id = uuid.uuid4().hex
        body = problem_dict("invalid-request", detail, {"limit_bytes": limit} if status != 400 else None)
        body.update(status=status, request_id=request_id)
        data = json.dumps(body).encode()
        head = (
            b"HTTP/1.1 %d %s\r\ncontent-type: %s\r\ncontent-length: %d\r\nx-request-id: %s\r\nconnection: close\r\n\r\n"
            % (status, _REASONS[status], PROBLEM_MEDIA_TYPE.encode(), len(data), request_id.encode())
        )
        self.logger.warning("request refused before the app: %s", detail)
        self._refused = True
        self.transport.write(head + data)
        if self.transport.can_write_eof():
            self.transport.write_eof()  # the answer is complete; the client's bytes are still read
            self.loop.call_later(LINGER_S, self.transport.close)
        else:
            self.transport.close()
