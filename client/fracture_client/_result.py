"""``FractureResult``: the downloaded zip of a finished job, read lazily.

The zip is kept where the download put it (a file on disk, or a spooled temporary file that
moves to disk past ``SPOOL_MAX_MEMORY``); nothing is extracted until asked for.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

from ._exceptions import APIResponseValidationError, MissingDependencyError
from ._glb import embed_resources
from ._models import JobState, Manifest, Piece

if TYPE_CHECKING:
    import trimesh

__all__ = ["FractureResult"]

MANIFEST_NAME = "manifest.json"
SCENE_NAME = "scene.glb"
PREVIEW_NAME = "preview.png"


class FractureResult:
    """The pieces of one fracture.

    Example::

        result = job.result()
        print(len(result.manifest.pieces), "pieces, total mass", result.manifest.total_mass)
        glb = result.piece_glb(0)              # bytes of pieces/piece_0000.glb
        alone = result.piece_glb(0, self_contained=True)   # its textures embedded
        result.save("build/rock")              # manifest.json, scene.glb, pieces/…
        meshes = result.pieces_as_trimesh()    # needs fracture-client[trimesh]

    Use it as a context manager (or call :meth:`close`) to release a temporary download.
    """

    def __init__(
        self,
        source: str | os.PathLike[str] | IO[bytes],
        *,
        job: JobState | None = None,
        etag: str | None = None,
        cleanup: bool = False,
    ) -> None:
        self._path: Path | None = None
        self._fileobj: IO[bytes] | None = None
        if isinstance(source, str | os.PathLike):
            self._path = Path(source)
            self._zip = zipfile.ZipFile(self._path)
        else:
            self._fileobj = source
            source.seek(0)
            self._zip = zipfile.ZipFile(source)
        self.job = job
        self.etag = etag
        self._cleanup = cleanup
        self._manifest: Manifest | None = None

    # ---- lifecycle

    def close(self) -> None:
        """Close the zip; a temporary download is deleted."""
        self._zip.close()
        if self._fileobj is not None and self._cleanup:
            self._fileobj.close()
        if self._path is not None and self._cleanup:
            self._path.unlink(missing_ok=True)

    def __enter__(self) -> FractureResult:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        where = str(self._path) if self._path is not None else "memory"
        return f"<FractureResult {self.job_id or ''} pieces={len(self.manifest.pieces)} at {where}>"

    # ---- contents

    @property
    def job_id(self) -> str | None:
        """The id of the job this result belongs to (when known)."""
        return self.job.id if self.job is not None else None

    @property
    def path(self) -> Path | None:
        """Where the zip lies on disk, when it was downloaded to a file."""
        return self._path

    def names(self) -> list[str]:
        """Entry names in the zip, sorted."""
        return sorted(self._zip.namelist())

    def read(self, name: str) -> bytes:
        """The bytes of one entry, e.g. ``"pieces/piece_0003.glb"``."""
        return self._zip.read(name)

    @property
    def manifest(self) -> Manifest:
        """The typed ``manifest.json``."""
        if self._manifest is None:
            try:
                raw = json.loads(self._zip.read(MANIFEST_NAME))
            except KeyError as exc:
                raise APIResponseValidationError("the result zip has no manifest.json") from exc
            self._manifest = Manifest.from_dict(raw)
        return self._manifest

    @property
    def manifest_json(self) -> dict[str, Any]:
        """``manifest.json`` as plain JSON."""
        return dict(self.manifest.raw)

    @property
    def pieces(self) -> tuple[Piece, ...]:
        """``manifest.pieces``."""
        return self.manifest.pieces

    def __len__(self) -> int:
        return len(self.manifest.pieces)

    def piece_name(self, index: int) -> str:
        """Zip entry of piece number ``index`` (position in ``manifest.pieces``)."""
        piece = self.manifest.pieces[index]
        if piece.file:
            return piece.file
        return f"pieces/piece_{piece.id:04d}.glb"

    def piece_glb(self, index: int, *, self_contained: bool = False) -> bytes:
        """GLB bytes of piece number ``index`` (origin at its centroid; place it at ``offset``).

        Which is which:

        - a result made with ``output.textures="shared"`` (the default): the piece GLBs reference
          their textures as files beside them (``pieces/texture_0000.png``, stored once for all
          pieces). ``piece_glb(i)`` gives those bytes as they are, useful next to the texture
          files :meth:`save` writes; ``piece_glb(i, self_contained=True)`` embeds the textures
          (a GLB that loads on its own, e.g. to upload or to hand to an engine alone);
        - a result made with ``output.textures="embedded"``: every piece GLB carries its
          textures already; ``self_contained`` changes nothing.

        ``scene.glb`` always embeds its textures.

        >>> glb = result.piece_glb(0, self_contained=True)          # doctest: +SKIP
        """
        name = self.piece_name(index)
        data = self._zip.read(name)
        if not self_contained:
            return data
        folder = PurePosixPath(name).parent
        return embed_resources(data, lambda uri: self._read_beside(folder, uri))

    def _read_beside(self, folder: PurePosixPath, uri: str) -> bytes:
        rel = PurePosixPath(uri)
        if rel.is_absolute() or ".." in rel.parts:
            raise APIResponseValidationError(f"a piece references a file outside the result: {uri!r}")
        try:
            return self._zip.read(str(folder / rel))
        except KeyError as exc:
            raise APIResponseValidationError(f"a piece references {uri!r}, which the result zip lacks") from exc

    def scene_glb(self) -> bytes | None:
        """All pieces in place in one GLB, or None when the job was run without it."""
        return self._read_optional(SCENE_NAME)

    def preview_png(self) -> bytes | None:
        """The exploded-view preview, or None when the job was run without it."""
        return self._read_optional(PREVIEW_NAME)

    def _read_optional(self, name: str) -> bytes | None:
        try:
            return self._zip.read(name)
        except KeyError:
            return None

    # ---- output

    def save(self, directory: str | os.PathLike[str]) -> Path:
        """Extract everything into ``directory`` (created); returns it.

        Entry names are checked so that a malformed zip cannot write outside ``directory``.
        """
        root = Path(directory)
        root.mkdir(parents=True, exist_ok=True)
        resolved = root.resolve()
        for info in self._zip.infolist():
            rel = PurePosixPath(info.filename)
            if rel.is_absolute() or ".." in rel.parts:
                raise APIResponseValidationError(f"unsafe entry name in result zip: {info.filename!r}")
            target = root.joinpath(*rel.parts)
            if not target.resolve().is_relative_to(resolved):
                raise APIResponseValidationError(f"unsafe entry name in result zip: {info.filename!r}")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            with self._zip.open(info) as src, open(target, "wb") as dst:
                shutil.copyfileobj(src, dst, 1 << 20)
        return root

    def save_zip(self, path: str | os.PathLike[str]) -> Path:
        """Write the zip itself to ``path`` (the exact bytes the service sent)."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        if self._path is not None:
            if self._path.resolve() != out.resolve():
                shutil.copyfile(self._path, out)
            return out
        assert self._fileobj is not None
        self._fileobj.seek(0)
        with open(out, "wb") as dst:
            shutil.copyfileobj(self._fileobj, dst, 1 << 20)
        return out

    def zip_bytes(self) -> bytes:
        """The zip's bytes (reads it all into memory)."""
        if self._path is not None:
            return self._path.read_bytes()
        assert self._fileobj is not None
        self._fileobj.seek(0)
        return self._fileobj.read()

    def pieces_as_trimesh(self, *, in_place: bool = True) -> list[trimesh.Trimesh]:
        """Each piece as a ``trimesh.Trimesh`` (needs ``pip install "fracture-client[trimesh]"``).

        With ``in_place`` (default) each piece is moved by its manifest ``offset`` so the pieces
        sit where they were in the input; otherwise they stay centred on their centroid.
        """
        try:
            import trimesh
            import trimesh.resolvers
        except ImportError as exc:
            raise MissingDependencyError(
                'pieces_as_trimesh() needs trimesh: pip install "fracture-client[trimesh]"'
            ) from exc

        zf = self._zip

        class _ZipResolver(trimesh.resolvers.Resolver):  # type: ignore[misc]
            def __init__(self, folder: str) -> None:
                self.folder = folder

            def get(self, name: str) -> bytes:
                return zf.read(str(PurePosixPath(self.folder) / name))

            def keys(self) -> list[str]:  # pragma: no cover
                return [n for n in zf.namelist() if n.startswith(self.folder + "/")]

            def write(self, name: str, data: Any) -> None:  # pragma: no cover - read-only
                raise NotImplementedError

            def namespaced(self, namespace: str) -> _ZipResolver:  # pragma: no cover
                return _ZipResolver(str(PurePosixPath(self.folder) / namespace))

        import io

        meshes: list[trimesh.Trimesh] = []
        for i, piece in enumerate(self.manifest.pieces):
            name = self.piece_name(i)
            loaded = trimesh.load(
                io.BytesIO(zf.read(name)),
                file_type="glb",
                resolver=_ZipResolver(str(PurePosixPath(name).parent)),
                force="mesh",
                process=False,
            )
            if in_place:
                offset = piece.offset if piece.offset else piece.centroid
                if offset:
                    loaded.apply_translation(list(offset))
            loaded.metadata["piece_id"] = piece.id
            meshes.append(loaded)  # type: ignore[arg-type]  # force="mesh" gives a Trimesh
        return meshes
