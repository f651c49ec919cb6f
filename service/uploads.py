"""Receiving a submission: the mesh streamed to a temp file, and the options.

Bodies over the limit are refused before they are read (by ``Content-Length``) or as soon as
they pass it (chunked). The format comes from the bytes, not from the header. Client file
names are kept for display only; they never become a path.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import mmap
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fastapi import Request
from python_multipart.multipart import MultipartParser, parse_options_header

from fracture.io import sniff_format
from fracture.options import options_object

from .jobs.cache import BlobStore
from .problems import InvalidRequest, PayloadTooLarge, ServiceError, UnsupportedFormat

#: Content-Type values accepted for a raw body (the bytes decide the format)
RAW_TYPES = frozenset(
    {
        "model/gltf-binary",
        "model/gltf+json",
        "application/octet-stream",
        "application/zip",
        "application/x-zip-compressed",
        "model/obj",
        "text/plain",
        "model/stl",
        "application/sla",
        "application/vnd.ms-pki.stl",
        "model/x-ply",
        "application/ply",
        "application/x-ply",
    }
)
MULTIPART = "multipart/form-data"
MAX_FIELD_BYTES = 1 << 20
#: upload bytes buffered on the event loop before a thread hashes and writes them
FLUSH_BYTES = 1 << 20
#: an upload this small is hashed, written and sniffed on the event loop (~0.3 ms, into the page
#: cache): less than the hop to a worker thread and back costs on a busy machine, where each
#: hop waits for a core
INLINE_BYTES = 256 << 10
_UNSAFE = re.compile(r"[\x00-\x1f\x7f/\\]")


@dataclass
class Received:
    path: Path
    hasher: Any  # hashlib._Hash
    size: int
    format: str
    filename: str | None
    #: option fields from the body (multipart ``options`` JSON and flat fields)
    options_text: str | None = None
    fields: dict[str, str] = field(default_factory=dict)


def clean_filename(name: str | None) -> str | None:
    """A display-only name: last path segment, no control characters, at most 200 characters."""
    if not name:
        return None
    base = name.replace("\\", "/").rsplit("/", 1)[-1]
    base = _UNSAFE.sub("_", base).strip()[:200]
    return base or None


class _Sink:
    """A temp file in the blob store that hashes and counts what is written to it.

    ``write`` (on the event loop, also from the multipart parser's callbacks) only counts and
    buffers; hashing and writing happen in a thread (``drain``, ``finish``), a MiB at a time, so
    a large upload never holds the event loop for its hash or its disk writes.
    """

    def __init__(self, blobs: BlobStore, limit: int) -> None:
        self.file = blobs.new_temp()
        self.path = Path(self.file.name)
        self.hasher = hashlib.sha256()
        self.size = 0
        self.limit = limit
        self._pending: list[bytes] = []
        self._pending_bytes = 0

    def write(self, data: bytes) -> None:
        self.size += len(data)
        if self.size > self.limit:
            raise too_large(self.limit)
        if data:
            self._pending.append(bytes(data))
            self._pending_bytes += len(data)

    async def drain(self) -> None:
        """Hash and write the buffered bytes in a thread once a MiB is buffered."""
        if self._pending_bytes >= FLUSH_BYTES:
            data = b"".join(self._pending)
            self._pending.clear()
            self._pending_bytes = 0
            await asyncio.to_thread(self._store, data)

    def _store(self, data: bytes) -> None:
        self.hasher.update(data)
        self.file.write(data)

    async def finish(self) -> str:
        """The upload's format, once the last bytes are hashed and written and the file closed:
        on the event loop for an upload of at most ``INLINE_BYTES``, else in one thread hop."""
        data = b"".join(self._pending)
        self._pending.clear()
        self._pending_bytes = 0
        if self.size <= INLINE_BYTES:
            return self._finish(data)
        return await asyncio.to_thread(self._finish, data)

    def _finish(self, data: bytes) -> str:
        if data:
            self._store(data)
        # not fsynced here: the blob store makes an input durable while its job runs
        self.file.flush()
        self.file.close()
        # an upload held whole in memory (a small one) is sniffed there, not read back
        return _sniff(self.path, self.size, data if len(data) == self.size else None)

    def discard(self) -> None:
        self._pending.clear()
        self.file.close()
        self.path.unlink(missing_ok=True)


def too_large(limit: int) -> PayloadTooLarge:
    return PayloadTooLarge(f"the upload is larger than this server's limit of {limit} bytes", limit=limit)


def _sniff(path: Path, size: int, whole: bytes | None = None) -> str:
    fmt = None
    if size and whole is not None:
        fmt = sniff_format(whole)
    elif size:
        with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            fmt = sniff_format(data)  # type: ignore[arg-type]  # mmap slices like bytes
    if fmt is None:
        raise UnsupportedFormat(
            "unrecognised file: expected glTF (.glb/.gltf), a .zip holding a .gltf, OBJ, STL or PLY"
        )
    return fmt


async def receive(request: Request, blobs: BlobStore, limit: int) -> Received:
    """Stream the submission's mesh to disk; raise a ``ServiceError`` for a bad request."""
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > limit + MAX_FIELD_BYTES:
        raise too_large(limit)
    content_type = request.headers.get("content-type", "")
    media, params = parse_options_header(content_type)
    media_type = media.decode("latin-1").lower()
    if media_type == MULTIPART:
        boundary = params.get(b"boundary")
        if not boundary:
            raise InvalidRequest("multipart body without a boundary")
        return await _receive_multipart(request, blobs, limit, boundary)
    if media_type in RAW_TYPES or not media_type:
        if length is not None and length.isdigit() and int(length) > limit:
            raise too_large(limit)
        sink = _Sink(blobs, limit)
        try:
            async for chunk in request.stream():
                sink.write(chunk)
                await sink.drain()
            mesh_format = await sink.finish()
        except BaseException:
            sink.discard()
            raise
        return Received(sink.path, sink.hasher, sink.size, mesh_format, None)
    raise UnsupportedFormat(
        f"Content-Type {media_type!r} is not accepted: send multipart/form-data with a `mesh` file, "
        "or the file itself as model/gltf-binary, model/gltf+json, application/zip, model/obj, "
        "model/stl, model/x-ply or application/octet-stream",
        content_type=media_type,
    )


async def _receive_multipart(request: Request, blobs: BlobStore, limit: int, boundary: bytes) -> Received:
    state: dict[str, Any] = {"headers": {}, "field": None, "name": None, "filename": None, "buf": None}
    sink: _Sink | None = None
    filename: str | None = None
    fields: dict[str, str] = {}
    header_field = bytearray()
    header_value = bytearray()

    def on_part_begin() -> None:
        state.update(headers={}, name=None, filename=None, buf=None)

    def on_header_field(data: bytes, start: int, end: int) -> None:
        header_field.extend(data[start:end])

    def on_header_value(data: bytes, start: int, end: int) -> None:
        header_value.extend(data[start:end])

    def on_header_end() -> None:
        state["headers"][bytes(header_field).lower()] = bytes(header_value)
        header_field.clear()
        header_value.clear()

    def on_headers_finished() -> None:
        nonlocal sink, filename
        _, disp = parse_options_header(state["headers"].get(b"content-disposition", b""))
        name = disp.get(b"name", b"").decode("utf-8", "replace")
        state["name"] = name
        if name == "mesh":
            if sink is not None:
                raise InvalidRequest("more than one `mesh` part")
            sink = _Sink(blobs, limit)
            raw = disp.get(b"filename")
            filename = clean_filename(raw.decode("utf-8", "replace")) if raw else None
        else:
            state["buf"] = bytearray()

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if state["name"] == "mesh":
            assert sink is not None
            sink.write(data[start:end])
        else:
            buf = state["buf"]
            buf.extend(data[start:end])
            if len(buf) > MAX_FIELD_BYTES:
                raise InvalidRequest(f"form field {state['name']!r} is over {MAX_FIELD_BYTES} bytes")

    def on_part_end() -> None:
        if state["name"] != "mesh" and state["buf"] is not None:
            if len(fields) >= 64:
                raise InvalidRequest("too many form fields")
            fields[state["name"]] = state["buf"].decode("utf-8", "replace")

    callbacks: Mapping[str, Callable[..., None]] = {
        "on_part_begin": on_part_begin,
        "on_header_field": on_header_field,
        "on_header_value": on_header_value,
        "on_header_end": on_header_end,
        "on_headers_finished": on_headers_finished,
        "on_part_data": on_part_data,
        "on_part_end": on_part_end,
    }
    parser = MultipartParser(boundary, callbacks)  # type: ignore[arg-type]
    total = 0
    mesh_format = ""
    try:
        async for chunk in request.stream():
            total += len(chunk)
            if total > limit + MAX_FIELD_BYTES:
                raise too_large(limit)
            parser.write(chunk)
            if sink is not None:
                await sink.drain()
        parser.finalize()
        if sink is not None:
            mesh_format = await sink.finish()
    except BaseException as exc:
        if sink is not None:
            sink.discard()
        if isinstance(exc, Exception) and not isinstance(exc, ServiceError):
            raise InvalidRequest(f"malformed multipart body: {exc}") from None
        raise
    if sink is None:
        raise InvalidRequest("the multipart body has no `mesh` file part", field="mesh")
    options_text = fields.pop("options", None)
    return Received(sink.path, sink.hasher, sink.size, mesh_format, filename, options_text, fields)


def options_from(query: Mapping[str, str], received: Received) -> dict[str, Any]:
    """Options from ``options`` JSON (form field or query), then flat fields, then query params.

    A flat value is read as JSON when it parses (``pieces=24`` → 24, ``repair=true`` → True,
    ``sites={"mode":"impact",…}``), else as a string; dotted names set nested fields
    (``sites.mode=impact``). The engine validates the result and names any bad field.
    """
    merged: dict[str, Any] = {}
    for text in (received.options_text, query.get("options")):
        if text and text.strip():
            merged.update(options_object(text))
    flat = {**received.fields, **{k: v for k, v in query.items() if k != "options"}}
    for name, raw in flat.items():
        try:
            value: Any = json.loads(raw)
        except (ValueError, RecursionError):  # not JSON (a bare word), or beyond what json reads
            value = raw
        target = merged
        *parents, leaf = name.split(".")
        for part in parents:
            nxt = target.get(part)
            if not isinstance(nxt, dict):
                nxt = target[part] = {}
            target = nxt
        target[leaf] = value
    return merged
