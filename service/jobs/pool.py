"""A pool of spawned worker processes, driven by one dispatcher thread.

Each worker has its own pipe, so the dispatcher always knows which job a worker runs: a
worker that dies (segfault, ``os._exit``, OOM kill) fails only that job, a job past its
deadline is killed with its worker, and a cancelled running job is killed the same way. A
killed worker is replaced at once. Events go to a ``PoolHandler`` on the dispatcher thread;
the messages on the pipes are ``protocol``'s.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any, Protocol

from ..logs import event
from .model import JobError, timeout_error
from .protocol import (
    FractureTask,
    ProgressReport,
    ProtocolError,
    TaskFailed,
    TaskOutcome,
    WorkerReady,
    decode,
    encode,
)
from .worker import worker_main

log = logging.getLogger("fracture.pool")

RESPAWN_BACKOFF_S = 1.0


class PoolHandler(Protocol):
    def on_started(self, job_id: str) -> None: ...
    def on_progress(self, report: ProgressReport) -> None: ...
    def on_outcome(self, outcome: TaskOutcome) -> None: ...


@dataclass
class _Slot:
    process: BaseProcess
    conn: Connection
    ready: bool = False
    job_id: str | None = None
    deadline: float = 0.0
    pid: int | None = None
    #: set when the worker reported its job and exits on its own (after running out of memory)
    retire: str | None = None


class WorkerPool:
    def __init__(self, size: int, timeout_s: float, handler: PoolHandler, memory_limit_mb: int = 0) -> None:
        self.size = size
        self.timeout_s = timeout_s
        self.memory_limit_mb = memory_limit_mb
        self.handler = handler
        self.restarts: Callable[[str], None] = lambda reason: None
        self._ctx = mp.get_context("spawn")
        self._lock = threading.Lock()
        self._queue: deque[FractureTask] = deque()
        self._slots: list[_Slot] = []
        self._kill: set[str] = set()
        self._wake_r, self._wake_w = self._ctx.Pipe(duplex=False)
        self._stopping = False
        self._grace_deadline = 0.0
        self._thread = threading.Thread(target=self._run, name="fracture-pool", daemon=True)

    # -- API (any thread) ---------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def submit(self, task: FractureTask) -> None:
        with self._lock:
            self._queue.append(task)
        self._wake()

    def cancel(self, job_id: str) -> None:
        """Drop ``job_id`` from the queue, or kill the worker running it. Reports nothing."""
        with self._lock:
            for task in list(self._queue):
                if task.job_id == job_id:
                    self._queue.remove(task)
                    return
            self._kill.add(job_id)
        self._wake()

    def queued(self) -> int:
        with self._lock:
            return len(self._queue)

    def busy(self) -> int:
        with self._lock:
            return sum(1 for s in self._slots if s.job_id is not None)

    def alive(self) -> int:
        with self._lock:
            return sum(1 for s in self._slots if s.process.is_alive())

    def healthy(self) -> bool:
        return self._thread.is_alive() and not self._stopping and self.alive() > 0

    def worker_pids(self) -> list[int]:
        with self._lock:
            return [s.pid for s in self._slots if s.pid is not None]

    def stop(self, grace_s: float) -> None:
        """Stop dispatching; running jobs get ``grace_s`` to finish, then their workers die.

        Jobs left queued or killed here are *not* reported: they stay queued/running in the
        store and run again at the next start.
        """
        self._grace_deadline = time.monotonic() + grace_s
        self._stopping = True
        self._wake()
        self._thread.join(grace_s + 10)

    # -- dispatcher thread --------------------------------------------------------------

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send_bytes(b"x")

    def _spawn(self) -> _Slot:
        parent, child = self._ctx.Pipe(duplex=True)
        process = self._ctx.Process(
            target=worker_main,
            args=(child, os.getpid(), self.memory_limit_mb),
            name="fracture-worker",
            daemon=True,
        )
        process.start()
        child.close()
        return _Slot(process=process, conn=parent)

    def _run(self) -> None:
        with self._lock:
            self._slots = [self._spawn() for _ in range(self.size)]
        try:
            while True:
                if self._stopping:
                    with self._lock:
                        busy = any(s.job_id for s in self._slots)
                    if not busy or time.monotonic() >= self._grace_deadline:
                        break
                self._handle_kills()
                self._dispatch()
                self._wait_and_handle()
                self._check_deadlines()
        finally:
            self._shutdown_workers()

    def _emit(self, method: Callable[..., None], *args: Any) -> None:
        """Call a handler method; its failure is logged, never allowed to stop the dispatcher."""
        try:
            method(*args)
        except Exception:
            log.exception("pool handler failed")

    def _dispatch(self) -> None:
        if self._stopping:
            return
        started: list[str] = []
        with self._lock:
            for slot in self._slots:
                if not self._queue:
                    break
                if slot.ready and slot.job_id is None and slot.process.is_alive():
                    task = self._queue.popleft()
                    slot.job_id = task.job_id
                    slot.deadline = time.monotonic() + self.timeout_s
                    with contextlib.suppress(OSError):  # a dead worker: its sentinel reports it
                        slot.conn.send(encode(task))
                    started.append(task.job_id)
        for job_id in started:
            self._emit(self.handler.on_started, job_id)

    def _wait_and_handle(self) -> None:
        with self._lock:
            slots = list(self._slots)
        now = time.monotonic()
        deadlines = [s.deadline - now for s in slots if s.job_id is not None]
        timeout = max(0.0, min([0.5, *deadlines]))
        objects: list[Any] = [self._wake_r]
        for slot in slots:
            objects += [slot.conn, slot.process.sentinel]
        for ready in wait(objects, timeout):
            if ready is self._wake_r:
                while self._wake_r.poll():
                    self._wake_r.recv_bytes()
                continue
            for slot in slots:
                if ready is slot.conn:
                    if not self._drain(slot):
                        self._replace(slot, slot.retire or "worker-crashed")
                elif ready == slot.process.sentinel:
                    self._replace(slot, slot.retire or "worker-crashed")

    def _drain(self, slot: _Slot) -> bool:
        """Handle every message waiting on ``slot``'s pipe; False when the pipe is closed."""
        try:
            while not slot.conn.closed and slot.conn.poll():
                message = decode(slot.conn.recv())
                if isinstance(message, WorkerReady):
                    slot.ready, slot.pid = True, message.pid
                elif isinstance(message, FractureTask) or message.job_id != slot.job_id:
                    continue  # a late message of a job this slot no longer runs
                elif isinstance(message, ProgressReport):
                    self._emit(self.handler.on_progress, message)
                else:
                    with self._lock:
                        slot.job_id = None
                        if isinstance(message, TaskFailed) and message.restart:
                            # the worker exits after this message: give it no new job
                            slot.ready, slot.retire = False, message.error.code
                    self._emit(self.handler.on_outcome, message)
        except (EOFError, OSError, ProtocolError):  # a worker that talks nonsense is replaced
            return False
        return True

    def _replace(self, slot: _Slot, reason: str) -> None:
        """Kill ``slot``'s worker if still alive, report its job (unless cancelled), respawn."""
        if reason in ("worker-crashed", slot.retire):
            self._drain(slot)  # a result sent just before the exit still counts
        with self._lock:
            if slot not in self._slots:
                return
            job_id, slot.job_id = slot.job_id, None
            cancelled = job_id is not None and job_id in self._kill
            self._kill.discard(job_id or "")
        if slot.process.is_alive():
            slot.process.kill()
        slot.process.join(5)
        exitcode = slot.process.exitcode
        slot.conn.close()
        event(
            log,
            "worker replaced",
            logging.WARNING,
            reason=reason,
            pid=slot.pid,
            exitcode=exitcode,
            job_id=job_id,
        )
        self._emit(self.restarts, reason)
        if not slot.ready and not slot.retire and not self._stopping:
            time.sleep(RESPAWN_BACKOFF_S)  # it died while starting: do not spin
        with self._lock:
            index = self._slots.index(slot)
            if self._stopping:
                self._slots.pop(index)
            else:
                self._slots[index] = self._spawn()
        if job_id is not None and not cancelled and not self._stopping:
            if reason == "job-timeout":
                error = timeout_error(self.timeout_s)
            else:
                message = "the worker running this job died"
                details = {"exitcode": exitcode}
                if exitcode is not None and exitcode < 0:
                    details["signal"] = -exitcode
                    message += f" (signal {-exitcode})"
                if self.memory_limit_mb:
                    # native code that cannot allocate under RLIMIT_AS often crashes instead of raising
                    message += (
                        f"; it may have run out of memory: each worker may use {self.memory_limit_mb} MiB "
                        "(FRACTURE_WORKER_MAX_MEMORY_MB)"
                    )
                    details["memory_limit_mb"] = self.memory_limit_mb
                error = JobError(reason, message, details)
            self._emit(self.handler.on_outcome, TaskFailed(job_id, error))

    def _handle_kills(self) -> None:
        with self._lock:
            victims = [s for s in self._slots if s.job_id is not None and s.job_id in self._kill]
            self._kill &= {s.job_id for s in self._slots if s.job_id is not None}
        for slot in victims:
            self._replace(slot, "cancelled")

    def _check_deadlines(self) -> None:
        now = time.monotonic()
        with self._lock:
            late = [s for s in self._slots if s.job_id is not None and now >= s.deadline]
        for slot in late:
            self._replace(slot, "job-timeout")

    def _shutdown_workers(self) -> None:
        with self._lock:
            slots = list(self._slots)
        for slot in slots:
            with contextlib.suppress(OSError):
                slot.conn.send(None)
        for slot in slots:
            slot.process.join(2 if slot.job_id is None else 0.1)
            if slot.process.is_alive():
                slot.process.kill()
                slot.process.join(2)
            slot.conn.close()
