"""Making a GLB self-contained: the images and buffers it references by URI moved into its BIN chunk.

A piece GLB of a result made with ``output.textures = "shared"`` (the default) references its
textures as files beside it in the zip (``pieces/texture_0000.png``), so that a texture shared
by many pieces is stored once. :func:`embed_resources` rewrites such a GLB: each external image
becomes a bufferView of the BIN chunk (with its ``mimeType``), each external buffer is appended to
the BIN chunk and its bufferViews moved onto it. Pure Python (``struct`` and ``json``), no
geometry package.

GLB layout (glTF 2.0, section 4.4): a 12-byte header (magic ``glTF``, version 2, total length),
then chunks of (length, type, data): one JSON chunk (padded with spaces to 4 bytes) and at most one
BIN chunk (padded with zeros), which is buffer 0 (a buffer without ``uri``).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from typing import Any
from urllib.parse import unquote

__all__ = ["GLBError", "embed_resources", "external_uris", "read_glb", "write_glb"]

_MAGIC = b"glTF"
_JSON = 0x4E4F534A
_BIN = 0x004E4942

_MIME_BY_EXTENSION = {
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".webp": "image/webp",
    ".ktx2": "image/ktx2",
}


class GLBError(ValueError):
    """The bytes are not a GLB this module can rewrite."""


def read_glb(data: bytes) -> tuple[dict[str, Any], bytes]:
    """(the JSON document, the BIN chunk's bytes or b"") of a GLB."""
    if len(data) < 20 or data[:4] != _MAGIC:
        raise GLBError("not a GLB (no glTF magic)")
    version, total = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise GLBError(f"GLB version {version}, expected 2")
    if total > len(data):
        raise GLBError(f"GLB truncated: header says {total} bytes, have {len(data)}")
    doc: dict[str, Any] | None = None
    binary = b""
    offset = 12
    while offset + 8 <= total:
        length, kind = struct.unpack_from("<II", data, offset)
        start, offset = offset + 8, offset + 8 + length
        if offset > total:
            raise GLBError("GLB chunk runs past the end of the file")
        if kind == _JSON and doc is None:
            try:
                doc = json.loads(data[start:offset].decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise GLBError(f"GLB JSON chunk is not JSON: {exc}") from None
        elif kind == _BIN and not binary:
            binary = data[start:offset]
    if not isinstance(doc, dict):
        raise GLBError("GLB has no JSON chunk")
    return doc, binary


def write_glb(doc: dict[str, Any], binary: bytes) -> bytes:
    """A GLB of ``doc`` and ``binary`` (no BIN chunk when it is empty)."""
    text = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), _JSON) + text
    if binary:
        padded = binary + b"\0" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(padded), _BIN) + padded
    return _MAGIC + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _external(uri: Any) -> bool:
    return isinstance(uri, str) and not uri.startswith("data:")


def external_uris(glb: bytes) -> list[str]:
    """The URIs of the files a GLB needs beside it (images and buffers, ``data:`` URIs aside)."""
    doc, _ = read_glb(glb)
    items = [*doc.get("images", []), *doc.get("buffers", [])]
    return [unquote(item["uri"]) for item in items if isinstance(item, dict) and _external(item.get("uri"))]


def _mime_type(uri: str, data: bytes) -> str:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    if data[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp"
    if data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n":
        return "image/ktx2"
    dot = uri.rfind(".")
    mime = _MIME_BY_EXTENSION.get(uri[dot:].lower()) if dot >= 0 else None
    if mime is None:
        raise GLBError(f"cannot tell the image type of {uri!r}")
    return mime


def embed_resources(glb: bytes, read: Callable[[str], bytes]) -> bytes:
    """``glb`` with every externally referenced image and buffer moved into its BIN chunk.

    ``read(uri)`` returns the bytes a (percent-decoded) relative URI names. A GLB with nothing
    external comes back unchanged.
    """
    doc, binary = read_glb(glb)
    images = [img for img in doc.get("images", []) if isinstance(img, dict) and _external(img.get("uri"))]
    buffers = doc.get("buffers", [])
    external_buffers = {i for i, b in enumerate(buffers) if isinstance(b, dict) and _external(b.get("uri"))}
    if not images and not external_buffers:
        return glb
    if buffers and 0 not in external_buffers and "uri" in buffers[0]:
        raise GLBError("buffer 0 of a GLB must be its BIN chunk")
    blob = bytearray(binary)
    views: list[dict[str, Any]] = doc.setdefault("bufferViews", [])

    def append(data: bytes) -> int:
        blob.extend(b"\0" * (-len(blob) % 8))  # 8: aligned for any accessor component type
        start = len(blob)
        blob.extend(data)
        return start

    # buffer 0 is the BIN chunk; a GLB without one gets it, in front of the external buffers
    if not buffers or 0 in external_buffers:
        buffers.insert(0, {"byteLength": 0})
        doc["buffers"] = buffers
        for view in views:
            view["buffer"] = int(view.get("buffer", 0)) + 1
        external_buffers = {i + 1 for i in external_buffers}
    starts = {i: append(read(unquote(buffers[i]["uri"]))) for i in sorted(external_buffers)}
    for view in views:
        index = int(view.get("buffer", 0))
        if index in starts:
            view["buffer"] = 0
            view["byteOffset"] = int(view.get("byteOffset", 0)) + starts[index]
    kept = [i for i in range(len(buffers)) if i not in external_buffers]
    renumber = {old: new for new, old in enumerate(kept)}
    for view in views:
        view["buffer"] = renumber[int(view["buffer"])]
    doc["buffers"] = [buffers[i] for i in kept]
    for image in images:
        uri = unquote(image.pop("uri"))
        data = read(uri)
        image["mimeType"] = image.get("mimeType") or _mime_type(uri, data)
        views.append({"buffer": 0, "byteOffset": append(data), "byteLength": len(data)})
        image["bufferView"] = len(views) - 1
    doc["buffers"][0]["byteLength"] = len(blob)
    return write_glb(doc, bytes(blob))
