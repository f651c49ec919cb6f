"""The worker process: runs the engine on one job at a time, talking to the pool over a pipe.

The messages are ``protocol``'s, encoded: the pool sends a ``FractureTask`` (or None to stop);
the worker answers ``WorkerReady`` once the engine is imported, then ``ProgressReport``s and
one ``TaskSucceeded`` or ``TaskFailed`` per task. ``run_task`` is the part the Celery worker
runs too. This module imports no web code; the engine is imported with it, so a worker is
"ready" only once the first job would not pay for that.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import fracture
from fracture import STAGES
from fracture.errors import FractureError
from fracture.options import SavedPattern

from .model import JobError
from .protocol import (
    Artifact,
    FractureTask,
    ProgressReport,
    ResultSummary,
    TaskFailed,
    TaskOutcome,
    TaskSucceeded,
    WorkerReady,
    decode,
    encode,
)

PROGRESS_INTERVAL_S = 0.1
#: this worker's address-space limit in MiB (0: none), set by ``worker_main``
_memory_limit_mb = 0


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to kill us when the service dies, so no orphan keeps computing."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:
        os._exit(0)


def limit_memory(mb: int) -> None:
    """Cap this process's address space (RLIMIT_AS) at ``mb`` MiB; 0 leaves it unlimited.

    Set after the engine is imported, so the limit is what jobs may grow to. An allocation
    over it fails: Python and numpy raise ``MemoryError`` (the job fails ``out-of-memory``);
    native code may crash the worker instead (the job fails ``worker-crashed``).
    """
    global _memory_limit_mb
    if mb <= 0:
        return
    import resource

    _soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = mb << 20
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    _memory_limit_mb = mb


def worker_main(conn: Connection, parent_pid: int, memory_limit_mb: int = 0) -> None:
    """Entry point of a spawned worker process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the service, which stops us
    _die_with_parent(parent_pid)
    limit_memory(memory_limit_mb)
    conn.send(encode(WorkerReady(os.getpid())))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        task = decode(message)
        assert isinstance(task, FractureTask), task
        try:
            outcome = run_task(task, lambda report: conn.send(encode(report)))
            conn.send(encode(outcome))
        except (BrokenPipeError, OSError):
            return
        if isinstance(outcome, TaskFailed) and outcome.restart:
            return  # after running out of memory a fresh process is safer; the pool replaces us


#: where a running task's progress goes (a pipe to the pool, Redis)
ProgressSink = Callable[[ProgressReport], None]


class _Progress:
    """The engine's progress callback: overall fraction, stage timings, throttled reports."""

    def __init__(self, job_id: str, sink: ProgressSink | None) -> None:
        self.job_id = job_id
        self.sink = sink
        self.stage: str | None = None
        self.stage_started = time.monotonic()
        self.durations: dict[str, float] = {}
        self.overall = 0.0
        self.last_sent = 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        changed = stage != self.stage
        if changed:
            self._close_stage(now)
            self.stage, self.stage_started = stage, now
        # overall progress: the stages share 0..1 evenly
        index = STAGES.index(stage) if stage in STAGES else len(STAGES) - 1
        fraction = min(max(float(fraction), 0.0), 1.0)
        self.overall = max(self.overall, min((index + fraction) / len(STAGES), 1.0))
        if self.sink is not None and (changed or now - self.last_sent >= PROGRESS_INTERVAL_S):
            self.last_sent = now
            self.sink(ProgressReport(self.job_id, stage, round(self.overall, 4)))

    def _close_stage(self, now: float) -> None:
        if self.stage is not None:
            self.durations[self.stage] = self.durations.get(self.stage, 0.0) + now - self.stage_started

    def finish(self) -> dict[str, float]:
        self._close_stage(time.monotonic())
        self.stage = None
        return self.durations


def _write(out_dir: Path, name: str, data: bytes) -> Artifact:
    # not fsynced: a result is made again from its input if a crash loses it (the cache verifies
    # every blob it serves), and four fsyncs were most of what HTTP added to a small job
    path = out_dir / name
    path.write_bytes(data)
    return Artifact(str(path), hashlib.sha256(data).hexdigest(), len(data))


def summarize(manifest: dict[str, Any], zip_size: int) -> ResultSummary:
    """The job resource's ``result`` summary, read from the engine's manifest."""
    totals = manifest.get("totals") or {}
    source = manifest.get("input") or {}
    volume = source.get("volume", totals.get("volume"))
    return ResultSummary(
        pieces=int(totals.get("pieces", len(manifest.get("pieces") or ()))),
        bytes=zip_size,
        triangles=int(totals.get("triangles", 0)),
        volume=float(volume) if volume is not None else None,
    )


def out_of_memory() -> JobError:
    """The job error for a ``MemoryError`` (the worker then asks for a fresh process)."""
    if _memory_limit_mb:
        message = (
            f"the job needed more memory than a worker may use ({_memory_limit_mb} MiB, "
            "FRACTURE_WORKER_MAX_MEMORY_MB): try fewer pieces or a smaller mesh"
        )
        return JobError("out-of-memory", message, {"memory_limit_mb": _memory_limit_mb})
    return JobError("out-of-memory", "the job ran out of memory: try fewer pieces or a smaller mesh")


def run_task(
    task: FractureTask,
    report: ProgressSink | None = None,
    passthrough: tuple[type[BaseException], ...] = (),
) -> TaskOutcome:
    """Run one job: the engine on the input blob, artifacts written into ``out_dir``.

    ``passthrough``: exceptions that are the caller's to handle, not the job's failure (Celery's
    soft time limit, raised inside the engine).
    """
    progress = _Progress(task.job_id, report)
    restart = False
    try:
        # bytes, not the path: a .gltf must not resolve URIs against our disk
        data = Path(task.input_path).read_bytes()
        options = fracture.parse_options(task.options)
        patterns = {pid: SavedPattern.model_validate(body) for pid, body in task.patterns.items()}
        result = fracture.fracture(
            data,
            options,
            progress=progress,
            limits=fracture.Limits(**task.limits),
            patterns=patterns,
        )
        zip_bytes = result.zip_bytes()
        out_dir = Path(task.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        artifacts = {"zip": _write(out_dir, "result.zip", zip_bytes)}
        # the zip's own manifest.json bytes (``zip_bytes`` zips ``files``), not read back from the zip
        manifest_bytes = result.files["manifest.json"]
        artifacts["manifest"] = _write(out_dir, "manifest.json", manifest_bytes)
        if result.preview_png:
            artifacts["preview"] = _write(out_dir, "preview.png", result.preview_png)
        if result.scene_glb:
            artifacts["scene"] = _write(out_dir, "scene.glb", result.scene_glb)
        summary = summarize(result.manifest, len(zip_bytes))
        return TaskSucceeded(task.job_id, artifacts, summary, progress.finish())
    except passthrough:
        raise
    except FractureError as exc:
        # an input error raised while handling a MemoryError or a time limit (a loader that wraps
        # every parser exception; the OBJ/STL/PLY one did before it let MemoryError through) is
        # not a property of the input, and must not be cached as one
        if passthrough and isinstance(exc.__context__, passthrough):
            raise exc.__context__ from None
        restart = isinstance(exc.__context__, MemoryError)
        error = out_of_memory() if restart else JobError(exc.code, exc.message, dict(exc.details))
    except MemoryError:
        restart = True
        error = out_of_memory()
    except Exception as exc:  # the engine's bug is one job's failure, not the worker's
        traceback.print_exc(file=sys.stderr)
        error = JobError("engine-error", f"{type(exc).__name__}: {exc}")
    return TaskFailed(task.job_id, error, progress.finish(), restart=restart)
