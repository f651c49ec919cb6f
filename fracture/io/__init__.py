"""The engine's I/O edge: bytes in (``load``), bytes out (``fracture.export``).

Formats are recognised from the bytes, not from a file name, so a mislabelled
upload is read correctly or refused with a reason.
"""

from __future__ import annotations

import io
import posixpath
import urllib.parse
import zipfile
import zlib
from pathlib import Path

from ..errors import UnreadableFileError, UnsupportedFormatError
from ..model import Asset
from .gltf import GLB_MAGIC, load_gltf

#: zip uploads may not expand past this (a zip bomb guard)
MAX_ZIP_EXPANDED_BYTES = 1 << 30

FORMATS = ("glb", "gltf", "zip", "obj", "stl", "ply")


def sniff_format(data: bytes) -> str | None:
    """The format of ``data`` from its first bytes: one of ``FORMATS`` or None."""
    head = data[:512]
    if head[:4] == GLB_MAGIC:
        return "glb"
    if head[:4] == b"PK\x03\x04":
        return "zip"
    if head[:3] == b"ply":
        return "ply"
    stripped = head.lstrip()
    if stripped[:1] == b"{":
        return "gltf"
    if stripped[:5].lower() == b"solid" and b"facet" in data[:4096]:
        return "stl"
    if len(data) >= 84:
        count = int.from_bytes(data[80:84], "little")
        if 84 + 50 * count == len(data):
            return "stl"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if lines and all(ln.split()[0] in _OBJ_KEYWORDS for ln in lines[:-1] or lines):
        return "obj"
    return None


_OBJ_KEYWORDS = {"#", "v", "vt", "vn", "vp", "f", "o", "g", "s", "l", "p", "mtllib", "usemtl", "usemap"}


def load(
    source: str | Path | bytes,
    *,
    name: str | None = None,
    max_triangles: int | None = None,
    max_nodes: int | None = None,
) -> Asset:
    """Load an asset from a path or from bytes; ``name`` is only used in messages.

    ``max_triangles``: a glTF whose node instances hold more triangles raises
    ``TooLargeError`` while it is read, before they are all in memory; ``max_nodes``: so does
    one with more nodes, or more placements of meshes, counted from its JSON."""
    resolve = None
    if isinstance(source, str | Path):
        path = Path(source)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise UnreadableFileError(f"cannot read {path}: {exc.strerror}") from None
        base = path.parent

        def resolve(uri: str) -> bytes:
            target = base / urllib.parse.unquote(uri)
            try:
                return target.read_bytes()
            except OSError:
                raise UnreadableFileError(f"file referenced by the glTF is missing: {uri}") from None

        name = name or path.name
    else:
        data = bytes(source)
    fmt = sniff_format(data)
    if fmt is None:
        raise UnsupportedFormatError(
            "unrecognised file: expected glTF (.glb/.gltf), a .zip holding a .gltf, OBJ, STL or PLY",
            name=name,
        )
    if fmt in ("glb", "gltf"):
        asset = load_gltf(data, resolve, is_glb=fmt == "glb", max_triangles=max_triangles, max_nodes=max_nodes)
    elif fmt == "zip":
        asset = _load_zip(data, max_triangles, max_nodes)
    else:
        from .trimesh_formats import load_with_trimesh  # trimesh only for these formats

        asset = load_with_trimesh(data, fmt)
    asset.source_format = fmt
    return asset


def _load_zip(data: bytes, max_triangles: int | None = None, max_nodes: int | None = None) -> Asset:
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = [i for i in archive.infolist() if not i.is_dir()]
    except (zipfile.BadZipFile, OSError) as exc:
        raise UnreadableFileError(f"zip archive is damaged: {exc}") from None
    if sum(i.file_size for i in infos) > MAX_ZIP_EXPANDED_BYTES:
        raise UnreadableFileError("zip archive expands past 1 GiB")
    names = {posixpath.normpath(i.filename): i for i in infos}
    scenes = sorted(n for n in names if n.lower().endswith((".gltf", ".glb")) and "__MACOSX" not in n)
    if not scenes:
        others = sorted(n for n in names if n.lower().endswith((".obj", ".stl", ".ply")))
        if others:
            from .trimesh_formats import load_with_trimesh

            return load_with_trimesh(_member(archive, names[others[0]]), others[0].rsplit(".", 1)[1].lower())
        raise UnsupportedFormatError("zip archive holds no .gltf or .glb file")
    main = scenes[0]
    folder = posixpath.dirname(main)

    def resolve(uri: str) -> bytes:
        key = posixpath.normpath(posixpath.join(folder, urllib.parse.unquote(uri)))
        info = names.get(key)
        if info is None:
            raise UnreadableFileError(f"file referenced by the glTF is not in the zip: {uri}")
        return _member(archive, info)

    return load_gltf(_member(archive, names[main]), resolve, max_triangles=max_triangles, max_nodes=max_nodes)


def _member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> bytes:
    """A member's bytes; a damaged one (bad CRC, a broken deflate stream) is the file's fault, and
    so is one we cannot open (encrypted: zipfile raises RuntimeError; an unknown compression)."""
    try:
        return archive.read(info)
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError) as exc:
        raise UnreadableFileError(f"zip archive is damaged: {info.filename}: {exc}") from None
    except (RuntimeError, NotImplementedError) as exc:
        raise UnreadableFileError(f"zip member {info.filename} cannot be read: {exc}") from None


__all__ = ["FORMATS", "load", "sniff_format"]
