"""Content-addressed blob cache: inputs and results stored by their sha256.

Writes are atomic (temp file in the same directory tree, rename). Inputs are also made durable
(fsync of the file and of the directory), they are the one copy, but in a background thread
while their job already runs: the worker reads them from memory, and the two fsyncs (4-8 ms
each on this machine's disk) no longer add to a small job's answer. A machine crash in those
milliseconds can lose a just-accepted input, and its job then fails as "input lost" at the next
start, never runs on torn bytes. Results are not fsynced: they are made again from their input,
and reads are verified, so a result a crash tore or lost is recomputed, never served.
A blob whose bytes no longer hash to its name is discarded, never served. The total size is
bounded with least-recently-used eviction; blobs that queued or running jobs still need are
pinned.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Protocol, cast

from ..logs import event

log = logging.getLogger("fracture.cache")

_SHA = re.compile(r"^[0-9a-f]{64}$")
CHUNK = 1 << 20
#: a blob verified this recently, unchanged since (same inode, size, mtime, ctime), is not re-hashed
VERIFY_TTL_S = 30.0


@dataclass(frozen=True)
class Blob:
    """A verified blob. ``path`` is set for local files; ``iter_bytes`` works for any store."""

    sha256: str
    size: int
    path: Path | None

    def iter_bytes(self) -> Iterator[bytes]:
        assert self.path is not None
        with open(self.path, "rb") as f:
            while chunk := f.read(CHUNK):
                yield chunk


class BlobStore(Protocol):
    """Where inputs and results live; the scale-out backend puts an S3 store behind this."""

    def put_file(self, path: Path, sha256: str) -> Blob: ...
    def put_bytes(self, data: bytes) -> Blob: ...
    def get(self, sha256: str) -> Blob | None: ...
    def has(self, sha256: str) -> bool:
        """Whether the blob is there to serve (as cheaply as the store can tell)."""
        ...

    def discard(self, sha256: str) -> None: ...
    def new_temp(self) -> IO[bytes]: ...
    def reachable(self) -> bool: ...


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _make_durable(path: Path) -> None:
    try:
        with open(path, "rb") as f:
            os.fsync(f.fileno())
        fsync_dir(path.parent)
    except FileNotFoundError:  # evicted meanwhile: nothing to keep
        pass


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class LocalBlobStore:
    """Blobs under ``root/blobs/ab/<sha256>``; temp files under ``root/tmp``."""

    def __init__(self, root: Path, max_bytes: int, pinned: Callable[[], set[str]] = set) -> None:
        self.root = root
        self.blob_dir = root / "blobs"
        self.tmp_dir = root / "tmp"
        self.max_bytes = max_bytes
        self._pinned = pinned
        self._lock = threading.Lock()
        self._lru: OrderedDict[str, int] = OrderedDict()
        self._verified: dict[str, tuple[tuple[int, int, int, int], float]] = {}
        #: blobs this process put as durable (their fsync done or queued)
        self._durable: set[str] = set()
        self.total_bytes = 0
        self.evictions = 0
        self.corruptions = 0
        self.blob_dir.mkdir(parents=True, exist_ok=True)
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        # one thread makes inputs durable, in the order they came
        self._syncer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="blob-fsync")
        self._scan()

    def _scan(self) -> None:
        """Index existing blobs, oldest first; leftovers of interrupted writes are removed."""
        for leftover in self.tmp_dir.iterdir():
            leftover.unlink(missing_ok=True)
        found: list[tuple[float, str, int]] = []
        for sub in self.blob_dir.iterdir():
            if not sub.is_dir():
                continue
            for entry in os.scandir(sub):
                if _SHA.match(entry.name):
                    st = entry.stat()
                    found.append((st.st_mtime, entry.name, st.st_size))
                else:
                    os.unlink(entry.path)
        for _, sha, size in sorted(found):
            self._lru[sha] = size
            self.total_bytes += size

    def path_of(self, sha256: str) -> Path:
        """Where the blob ``sha256`` lives (whether or not it is there)."""
        if not _SHA.match(sha256):
            raise ValueError("not a sha256 hex digest")
        return self.blob_dir / sha256[:2] / sha256

    def new_temp(self) -> IO[bytes]:
        """A named temp file on the cache's filesystem (so that ``put_file`` is a rename)."""
        return cast(IO[bytes], tempfile.NamedTemporaryFile(dir=self.tmp_dir, prefix="up-", delete=False))

    def put_file(self, path: Path, sha256: str, durable: bool = True) -> Blob:
        """Move ``path`` (hashing to ``sha256``) into the cache; ``durable``: it and its name are
        fsynced soon, in the background (an input; a result can be made again).

        A blob already there, verified intact moments ago and (if asked) made durable, is kept
        and ``path`` dropped: the same mesh submitted again with other options is the common
        case, and a rename over an existing file is ~0.5 ms here (ext4 writes the new file's
        data out before such a rename), plus a second fsync of the same bytes.
        """
        target = self.path_of(sha256)
        size = path.stat().st_size
        if self._holds_intact(sha256, target, durable):
            path.unlink()
            with self._lock:
                if sha256 in self._lru:
                    self._lru.move_to_end(sha256)
            return Blob(sha256, size, target)
        target.parent.mkdir(exist_ok=True)
        os.replace(path, target)
        if durable:
            self._syncer.submit(_make_durable, target)
        with self._lock:
            if durable:
                self._durable.add(sha256)
            if sha256 in self._lru:
                self.total_bytes -= self._lru[sha256]
            self._lru[sha256] = size
            self._lru.move_to_end(sha256)
            self.total_bytes += size
            self._verified[sha256] = (self._stat_key(target), time.monotonic())
        self._evict()
        return Blob(sha256, size, target)

    def _holds_intact(self, sha256: str, target: Path, durable: bool) -> bool:
        """Whether ``target`` is the blob as verified within ``VERIFY_TTL_S`` (unchanged since),
        and, for ``durable``, put by this process with its fsync requested."""
        try:
            key = self._stat_key(target)
        except FileNotFoundError:
            return False
        with self._lock:
            if durable and sha256 not in self._durable:
                return False
            return sha256 in self._lru and self._fresh(sha256, key)

    def put_bytes(self, data: bytes) -> Blob:
        sha = hashlib.sha256(data).hexdigest()
        with self.new_temp() as f:
            f.write(data)
        return self.put_file(Path(f.name), sha)

    def flush(self) -> None:
        """Wait until every input put so far is durable (at shutdown)."""
        self._syncer.submit(lambda: None).result()

    def _fresh(self, sha256: str, key: tuple[int, int, int, int]) -> bool:
        """Whether the blob was verified within ``VERIFY_TTL_S`` and its file is unchanged since
        (``key``: its stat now); ``_lock`` held."""
        memo = self._verified.get(sha256)
        return memo is not None and memo[0] == key and time.monotonic() - memo[1] < VERIFY_TTL_S

    @staticmethod
    def _stat_key(path: Path) -> tuple[int, int, int, int]:
        st = path.stat()
        return (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)

    def get(self, sha256: str) -> Blob | None:
        """The blob if present and intact; a corrupted one is deleted and None returned."""
        try:
            path = self.path_of(sha256)
            key = self._stat_key(path)
        except (ValueError, FileNotFoundError):
            with self._lock:
                self._forget(sha256)
            return None
        with self._lock:
            fresh = self._fresh(sha256, key)
        if not fresh:
            if sha256_file(path) != sha256:
                self.corruptions += 1
                event(log, "cache blob corrupted, discarded", logging.WARNING, blob=sha256)
                self.discard(sha256)
                return None
            with self._lock:
                self._verified[sha256] = (key, time.monotonic())
        with self._lock:
            if sha256 in self._lru:
                self._lru.move_to_end(sha256)
            else:
                self._lru[sha256] = key[1]
                self.total_bytes += key[1]
        return Blob(sha256, key[1], path)

    def has(self, sha256: str) -> bool:
        # verified: a local read is cheap next to serving a damaged result as cached
        return self.get(sha256) is not None

    def discard(self, sha256: str) -> None:
        try:
            self.path_of(sha256).unlink(missing_ok=True)
        except ValueError:
            return
        with self._lock:
            self._forget(sha256)

    def _forget(self, sha256: str) -> None:
        size = self._lru.pop(sha256, None)
        if size is not None:
            self.total_bytes -= size
        self._verified.pop(sha256, None)
        self._durable.discard(sha256)

    def _evict(self) -> None:
        if self.total_bytes <= self.max_bytes:
            return
        pinned = self._pinned()
        with self._lock:
            # the newest blob is never evicted: it is the one just written or read
            victims = [sha for sha in list(self._lru)[:-1] if sha not in pinned]
        for sha in victims:
            if self.total_bytes <= self.max_bytes:
                break
            self.discard(sha)
            self.evictions += 1
            event(log, "cache blob evicted", blob=sha)

    def reachable(self) -> bool:
        return os.access(self.blob_dir, os.W_OK)
