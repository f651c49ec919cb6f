"""Server-sent events (``text/event-stream``) decoding for the job ``/events`` stream.

The decoder is pure (lines in, events out) so the sync and async clients share it; the service
sends ``event: progress`` with the job resource as ``data`` and ends with ``event: done``.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from typing import Any

import httpx

__all__ = ["ServerSentEvent", "SSEDecoder", "iter_sse", "aiter_sse"]


@dataclass(frozen=True)
class ServerSentEvent:
    """One event: ``event`` name (default ``message``), ``data`` text, ``id``, ``retry`` ms."""

    event: str = "message"
    data: str = ""
    id: str | None = None
    retry: int | None = None

    def json(self) -> Any:
        return json.loads(self.data)


class SSEDecoder:
    """Incremental decoder following the WHATWG rules (comments, multi-line data, BOM)."""

    def __init__(self) -> None:
        self._event = ""
        self._data: list[str] = []
        self._id: str | None = None
        self._retry: int | None = None
        self.last_event_id: str | None = None

    def decode(self, line: str) -> ServerSentEvent | None:
        """Feed one line (without its newline); returns an event at each blank line."""
        if line.startswith("\ufeff"):
            line = line[1:]
        if not line:
            if not self._event and not self._data and self._id is None and self._retry is None:
                return None
            sse = ServerSentEvent(
                event=self._event or "message", data="\n".join(self._data), id=self._id, retry=self._retry
            )
            if self._id is not None:
                self.last_event_id = self._id
            self._event, self._data, self._id, self._retry = "", [], None, None
            return sse
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        if value.startswith(" "):
            value = value[1:]
        if name == "event":
            self._event = value
        elif name == "data":
            self._data.append(value)
        elif name == "id":
            if "\0" not in value:
                self._id = value
        elif name == "retry":
            with contextlib.suppress(ValueError):
                self._retry = int(value)
        return None


def iter_sse(response: httpx.Response) -> Iterator[ServerSentEvent]:
    """Events of a streamed response, as they arrive."""
    decoder = SSEDecoder()
    for line in response.iter_lines():
        sse = decoder.decode(line.rstrip("\r"))
        if sse is not None:
            yield sse
    last = decoder.decode("")
    if last is not None:
        yield last


async def aiter_sse(response: httpx.Response) -> AsyncIterator[ServerSentEvent]:
    """Async twin of :func:`iter_sse`."""
    decoder = SSEDecoder()
    async for line in response.aiter_lines():
        sse = decoder.decode(line.rstrip("\r"))
        if sse is not None:
            yield sse
    last = decoder.decode("")
    if last is not None:
        yield last
