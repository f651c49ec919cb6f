"""``Job`` and ``AsyncJob``: a handle on one fracture job of the service.

A job is identified by its content hash, so a handle can be rebuilt from the id alone
(``client.retrieve(job_id)``) in another process. ``wait()`` follows the server-sent events
stream and falls back to polling when the stream is not available or breaks; a service that
restarts while a job is waited on is ridden out (connection errors and 5xx are retried with
backoff until the wait's ``timeout``).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, Union

from . import _constants as C
from ._exceptions import (
    APIConnectionError,
    APIStatusError,
    InternalServerError,
    NotReadyError,
    RateLimitError,
    WaitTimeoutError,
    error_from_job_problem,
)
from ._models import FractureOptions, InputInfo, JobState, ResultSummary
from ._result import FractureResult

if TYPE_CHECKING:
    from ._client import AsyncFractureClient, FractureClient

__all__ = ["AsyncJob", "Job", "ProgressCallback"]

#: ``on_progress`` receives the job after each change of status, stage or progress
ProgressCallback = Callable[["Job"], Any]
AsyncProgressCallback = Callable[["AsyncJob"], Union[Any, Awaitable[Any]]]  # noqa: UP007

#: errors of the /events endpoint itself that mean "no SSE here": poll instead
_NO_SSE_STATUSES = (404, 405, 406, 501)


class _JobBase:
    state: JobState
    cached: bool

    def __init__(self, state: JobState, *, cached: bool = False) -> None:
        self.state = state
        self.cached = cached

    # ---- attributes of the job resource

    @property
    def id(self) -> str:
        """The job id: sha256 of the upload, the canonical options and the engine version."""
        return self.state.id

    @property
    def status(self) -> str:
        """``queued``, ``running``, ``succeeded``, ``failed`` or ``cancelled``."""
        return self.state.status

    @property
    def progress(self) -> float:
        """0–1 over the whole pipeline."""
        return float(self.state.progress or 0.0)

    @property
    def stage(self) -> str | None:
        """The engine stage running now (load, validate, sites, cells, cut, …)."""
        return self.state.stage

    @property
    def done(self) -> bool:
        """True once the job succeeded, failed or was cancelled."""
        return self.state.done

    @property
    def succeeded(self) -> bool:
        """True when the job finished with a result."""
        return self.state.status == "succeeded"

    @property
    def error(self) -> dict[str, Any] | None:
        """The problem object of a failed job."""
        return dict(self.state.error) if self.state.error else None

    @property
    def options(self) -> FractureOptions | None:
        """The canonical options the service used (defaults filled in)."""
        return self.state.options

    @property
    def input(self) -> InputInfo | None:
        """What was uploaded: file name, size, format."""
        return self.state.input

    @property
    def result_summary(self) -> ResultSummary | None:
        """Pieces, zip size and ETag of a finished job (None before)."""
        return self.state.result

    def to_dict(self) -> dict[str, Any]:
        """The job resource as the service sent it."""
        return dict(self.state.raw)

    def __repr__(self) -> str:
        extra = f" stage={self.stage}" if self.stage and not self.done else ""
        return f"<{type(self).__name__} {self.id[:12]} {self.status} {self.progress:.0%}{extra}>"

    def _update(self, state: JobState) -> bool:
        """Take a newer snapshot; True when something a progress callback shows changed."""
        old = self.state
        self.state = state
        return (old.status, old.stage, old.progress) != (state.status, state.stage, state.progress)

    def _raise_for_failure(self) -> None:
        if self.state.status in ("failed", "cancelled"):
            raise error_from_job_problem(dict(self.state.error or {}), self)  # type: ignore[arg-type]


#: a finished job whose stored result went missing is run again; result() waits that many times
_RESULT_ATTEMPTS = 3


def _being_recomputed(exc: NotReadyError) -> bool:
    return exc.problem.get("job_status") in ("queued", "running")


def _events_unavailable(exc: APIStatusError) -> bool:
    return exc.status_code in _NO_SSE_STATUSES


def _transient(exc: Exception) -> bool:
    return isinstance(exc, APIConnectionError | InternalServerError | RateLimitError)


class _Deadline:
    def __init__(self, timeout: float | None) -> None:
        self.start = time.monotonic()
        self.end = None if timeout is None else self.start + timeout
        self.outage_since: float | None = None

    def remaining(self) -> float | None:
        return None if self.end is None else self.end - time.monotonic()

    def expired(self) -> bool:
        r = self.remaining()
        return r is not None and r <= 0

    def outage(self, exc: Exception) -> None:
        """Note a failed call; re-raise it when the outage lasted too long."""
        now = time.monotonic()
        if self.outage_since is None:
            self.outage_since = now
        if self.end is None and now - self.outage_since > C.MAX_OUTAGE:
            raise exc

    def ok(self) -> None:
        self.outage_since = None

    def clamp(self, seconds: float) -> float:
        r = self.remaining()
        return seconds if r is None else max(0.0, min(seconds, r))


class Job(_JobBase):
    """A fracture job (sync). Get one from ``client.submit(...)`` or ``client.retrieve(id)``.

    Example::

        job = client.submit("vase.glb", pieces=12)
        job.wait(timeout=300, on_progress=lambda j: print(f"{j.stage} {j.progress:.0%}"))
        with job.result() as result:
            result.save("out/vase")
    """

    def __init__(self, client: FractureClient, state: JobState, *, cached: bool = False) -> None:
        super().__init__(state, cached=cached)
        self._client = client

    def refresh(self) -> Job:
        """Fetch the job resource again."""
        self._update(self._client._get_state(self.id))
        return self

    def cancel(self) -> Job:
        """Cancel the job if it is queued or running (no-op when it already finished)."""
        self._update(self._client._cancel_state(self.id))
        return self

    def wait(
        self,
        timeout: float | None = None,
        *,
        on_progress: ProgressCallback | None = None,
        poll_interval: float = C.DEFAULT_POLL_INTERVAL,
        use_events: bool = True,
        raise_on_failure: bool = True,
    ) -> Job:
        """Block until the job finishes; returns the job.

        ``timeout`` (seconds, None = no limit) raises :class:`WaitTimeoutError` when it runs
        out; the job itself keeps running. ``on_progress(job)`` is called on every change.
        A failed or cancelled job raises its typed error (e.g. :class:`MeshNotClosedError`,
        :class:`JobFailedError`) unless ``raise_on_failure=False``.
        """
        deadline = _Deadline(timeout)
        if on_progress is not None:
            on_progress(self)
        interval = poll_interval
        while not self.done:
            if deadline.expired():
                raise WaitTimeoutError(f"job {self.id} still {self.status} after {timeout} s", job=self)
            try:
                if use_events:
                    got_any = self._follow_events(deadline, on_progress)
                    if not self.done:
                        self._notify(self._client._get_state(self.id), on_progress)
                        if not got_any:
                            self._client.sleep(deadline.clamp(interval))
                else:
                    self._notify(self._client._get_state(self.id), on_progress)
                    if not self.done:
                        self._client.sleep(deadline.clamp(interval))
                        interval = min(interval * 1.5, C.MAX_POLL_INTERVAL)
                deadline.ok()
            except APIStatusError as exc:
                if use_events and _events_unavailable(exc):
                    use_events = False  # 404 may be a missing route; the next poll tells a gone job apart
                elif _transient(exc):
                    deadline.outage(exc)
                    self._client.sleep(deadline.clamp(self._client.retry_delay(2, exc.response)))
                else:
                    raise
            except APIConnectionError as exc:
                deadline.outage(exc)
                self._client.sleep(deadline.clamp(self._client.retry_delay(1)))
        if raise_on_failure:
            self._raise_for_failure()
        return self

    def _notify(self, state: JobState, on_progress: ProgressCallback | None) -> None:
        if self._update(state) and on_progress is not None:
            on_progress(self)

    def _follow_events(self, deadline: _Deadline, on_progress: ProgressCallback | None) -> bool:
        got_any = False
        events = self._client._iter_event_states(self.id, read_timeout=deadline.clamp(C.SSE_READ_TIMEOUT) or 0.1)
        with contextlib.closing(events):
            for state in events:
                got_any = True
                deadline.ok()
                if state.id == self.id:
                    self._notify(state, on_progress)
                if self.done or deadline.expired():
                    break
        return got_any

    def result(self, path: str | os.PathLike[str] | None = None, *, timeout: float | None = None) -> FractureResult:
        """Wait if needed, download the zip and open it.

        With ``path`` the zip is streamed to that file (kept); otherwise to a temporary file
        that stays in memory while small and is removed on ``result.close()``. When the service
        finds its stored result gone or damaged it runs the job again (409 ``not-ready``); this
        waits for that run too, within ``timeout``.

        >>> with job.result("build/rock.zip") as result:          # doctest: +SKIP
        ...     print(len(result.pieces), result.path)
        12 build/rock.zip
        """
        deadline = _Deadline(timeout)
        for attempt in range(_RESULT_ATTEMPTS):
            if not self.done:
                self.wait(deadline.remaining())
            self._raise_for_failure()
            try:
                return self._client._open_result(self.id, self.state, path)
            except NotReadyError as exc:
                if not _being_recomputed(exc) or attempt == _RESULT_ATTEMPTS - 1:
                    raise
                self.refresh()
        raise AssertionError("unreachable")  # pragma: no cover

    def download(self, path: str | os.PathLike[str]) -> os.PathLike[str]:
        """Stream the result zip to ``path``; returns the path."""
        self._raise_for_failure()
        return self._client.download(self.id, path)


class AsyncJob(_JobBase):
    """A fracture job (async). Same methods as :class:`Job`, awaitable.

    Example::

        job = await client.submit("vase.glb", pieces=12)
        await job.wait(timeout=300)
        result = await job.result()
    """

    def __init__(self, client: AsyncFractureClient, state: JobState, *, cached: bool = False) -> None:
        super().__init__(state, cached=cached)
        self._client = client

    async def refresh(self) -> AsyncJob:
        """Fetch the job resource again."""
        self._update(await self._client._get_state(self.id))
        return self

    async def cancel(self) -> AsyncJob:
        """Cancel the job if it is queued or running (no-op when it already finished)."""
        self._update(await self._client._cancel_state(self.id))
        return self

    async def wait(
        self,
        timeout: float | None = None,
        *,
        on_progress: AsyncProgressCallback | None = None,
        poll_interval: float = C.DEFAULT_POLL_INTERVAL,
        use_events: bool = True,
        raise_on_failure: bool = True,
    ) -> AsyncJob:
        """Await the end of the job; see :meth:`Job.wait`. ``on_progress`` may be async."""
        deadline = _Deadline(timeout)
        await self._call(on_progress)
        interval = poll_interval
        while not self.done:
            if deadline.expired():
                raise WaitTimeoutError(f"job {self.id} still {self.status} after {timeout} s", job=self)
            try:
                if use_events:
                    got_any = await self._follow_events(deadline, on_progress)
                    if not self.done:
                        await self._notify(await self._client._get_state(self.id), on_progress)
                        if not got_any:
                            await self._client.sleep(deadline.clamp(interval))
                else:
                    await self._notify(await self._client._get_state(self.id), on_progress)
                    if not self.done:
                        await self._client.sleep(deadline.clamp(interval))
                        interval = min(interval * 1.5, C.MAX_POLL_INTERVAL)
                deadline.ok()
            except APIStatusError as exc:
                if use_events and _events_unavailable(exc):
                    use_events = False
                elif _transient(exc):
                    deadline.outage(exc)
                    await self._client.sleep(deadline.clamp(self._client.retry_delay(2, exc.response)))
                else:
                    raise
            except APIConnectionError as exc:
                deadline.outage(exc)
                await self._client.sleep(deadline.clamp(self._client.retry_delay(1)))
        if raise_on_failure:
            self._raise_for_failure()
        return self

    async def _call(self, cb: AsyncProgressCallback | None) -> None:
        if cb is not None:
            out = cb(self)
            if isinstance(out, Awaitable):
                await out

    async def _notify(self, state: JobState, on_progress: AsyncProgressCallback | None) -> None:
        if self._update(state):
            await self._call(on_progress)

    async def _follow_events(self, deadline: _Deadline, on_progress: AsyncProgressCallback | None) -> bool:
        got_any = False
        events = self._client._iter_event_states(self.id, read_timeout=deadline.clamp(C.SSE_READ_TIMEOUT) or 0.1)
        async with contextlib.aclosing(events):
            async for state in events:
                got_any = True
                deadline.ok()
                if state.id == self.id:
                    await self._notify(state, on_progress)
                if self.done or deadline.expired():
                    break
        return got_any

    async def result(
        self, path: str | os.PathLike[str] | None = None, *, timeout: float | None = None
    ) -> FractureResult:
        """Wait if needed, download the zip and open it; see :meth:`Job.result`."""
        deadline = _Deadline(timeout)
        for attempt in range(_RESULT_ATTEMPTS):
            if not self.done:
                await self.wait(deadline.remaining())
            self._raise_for_failure()
            try:
                return await self._client._open_result(self.id, self.state, path)
            except NotReadyError as exc:
                if not _being_recomputed(exc) or attempt == _RESULT_ATTEMPTS - 1:
                    raise
                await self.refresh()
        raise AssertionError("unreachable")  # pragma: no cover

    async def download(self, path: str | os.PathLike[str]) -> os.PathLike[str]:
        """Stream the result zip to ``path``; returns the path."""
        self._raise_for_failure()
        return await self._client.download(self.id, path)
