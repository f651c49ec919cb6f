"""Turning what a caller passes to ``submit`` (a path, bytes or a file object) into an upload."""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Union

__all__ = ["FileInput", "Upload", "to_upload"]

FileInput = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview, IO[bytes]]  # noqa: UP007

_CONTENT_TYPES = {
    ".glb": "model/gltf-binary",
    ".gltf": "model/gltf+json",
    ".zip": "application/zip",
    ".obj": "model/obj",
    ".stl": "model/stl",
    ".ply": "application/octet-stream",
}


def content_type_for(filename: str) -> str:
    return _CONTENT_TYPES.get(Path(filename).suffix.lower(), "application/octet-stream")


def _sniff_extension(head: bytes) -> str:
    if head[:4] == b"glTF":
        return ".glb"
    if head[:4] == b"PK\x03\x04":
        return ".zip"
    if head[:3] == b"ply":
        return ".ply"
    if head.lstrip()[:1] == b"{":
        return ".gltf"
    return ""


@dataclass(frozen=True)
class Upload:
    """An upload that can be opened again for each retry of the request."""

    filename: str
    content_type: str
    path: Path | None = None
    data: bytes | None = None
    fileobj: IO[bytes] | None = None
    start: int = 0

    def open(self, stack: contextlib.ExitStack) -> bytes | IO[bytes]:
        if self.path is not None:
            return stack.enter_context(open(self.path, "rb"))
        if self.data is not None:
            return self.data
        assert self.fileobj is not None
        self.fileobj.seek(self.start)
        return self.fileobj

    @property
    def size(self) -> int | None:
        if self.path is not None:
            return self.path.stat().st_size
        if self.data is not None:
            return len(self.data)
        return None


def to_upload(file: FileInput, filename: str | None = None) -> Upload:
    """Normalise ``file``; a non-seekable stream is read into memory so that it can be retried."""
    if isinstance(file, str | os.PathLike):
        path = Path(os.fspath(file))
        if not path.is_file():
            raise FileNotFoundError(f"no such file: {path}")
        name = filename or path.name
        return Upload(name, content_type_for(name), path=path)
    if isinstance(file, bytes | bytearray | memoryview):
        data = bytes(file)
        name = filename or ("mesh" + _sniff_extension(data[:64]))
        return Upload(name, content_type_for(name), data=data)
    if hasattr(file, "read"):
        raw_name = getattr(file, "name", None)
        name = filename or (os.path.basename(raw_name) if isinstance(raw_name, str) else "mesh")
        seekable = False
        try:
            seekable = bool(file.seekable())
        except (AttributeError, OSError, ValueError):
            seekable = False
        if seekable and not isinstance(file, io.TextIOBase):
            return Upload(name, content_type_for(name), fileobj=file, start=file.tell())
        data = file.read()
        if isinstance(data, str):
            raise TypeError("open the file in binary mode ('rb')")
        if "." not in name:
            name += _sniff_extension(data[:64])
        return Upload(name, content_type_for(name), data=data)
    raise TypeError(f"expected a path, bytes or a binary file object, not {type(file).__name__}")
