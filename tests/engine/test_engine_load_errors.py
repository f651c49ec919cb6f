"""Loading through trimesh: a bad file is ``unreadable-file``, running out of memory is not."""

from __future__ import annotations

import pytest

from fracture.errors import UnreadableFileError
from fracture.io import trimesh_formats


def _raise(exc: BaseException) -> object:
    def load(*_: object, **__: object) -> object:
        raise exc

    return load


def test_memory_error_while_loading_propagates(monkeypatch: pytest.MonkeyPatch) -> None:
    # the service turns a MemoryError into the job error out-of-memory, not a complaint about the file
    monkeypatch.setattr(trimesh_formats.trimesh, "load", _raise(MemoryError()))
    with pytest.raises(MemoryError):
        trimesh_formats.load_with_trimesh(b"solid x\nendsolid x\n", "stl")


def test_a_parser_error_is_still_an_unreadable_file(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(trimesh_formats.trimesh, "load", _raise(IndexError("index 7 is out of bounds")))
    with pytest.raises(UnreadableFileError, match="STL file could not be parsed: IndexError"):
        trimesh_formats.load_with_trimesh(b"solid x\nendsolid x\n", "stl")
