"""Unit tests of the SDK alone: retry timing, error mapping, SSE decoding, models.

httpx.MockTransport stands in for the network here only; everything that talks to the service
is tested against the real one in the other test_client_* modules.
"""

from __future__ import annotations

import asyncio
import json
import re
from typing import Any

import fracture_client as fc
import httpx
import pytest
from fracture_client import _constants as C
from fracture_client._exceptions import _BY_CODE, JOB_FAILURE_CODES, error_class_for, error_from_job_problem
from fracture_client._streaming import SSEDecoder

JOB_ID = "a" * 64


def job_json(status: str = "queued", **extra: Any) -> dict[str, Any]:
    return {"id": JOB_ID, "status": status, "progress": 0.0, "stage": None, "links": {}, **extra}


def problem(code: str, status: int, **details: Any) -> httpx.Response:
    body = {"type": f"/problems/{code}", "title": code, "status": status, "detail": f"{code}!", "code": code}
    body.update(details)
    body.setdefault("request_id", "req-1")
    return httpx.Response(status, json=body, headers={"content-type": "application/problem+json"})


def make_client(handler: Any, **kwargs: Any) -> tuple[fc.FractureClient, list[float]]:
    sleeps: list[float] = []
    http = httpx.Client(base_url="http://test", transport=httpx.MockTransport(handler))
    client = fc.FractureClient("http://test", http_client=http, **kwargs)
    client.sleep = sleeps.append  # type: ignore[method-assign, assignment]
    return client, sleeps


def test_retries_429_honouring_retry_after() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) < 3:
            r = problem("queue-full", 429)
            r.headers["Retry-After"] = "2"
            return r
        return httpx.Response(202, json=job_json())

    client, sleeps = make_client(handler, max_retries=3)
    job = client.submit(b"glTF....", pieces=4)
    assert job.id == JOB_ID and len(calls) == 3
    assert all(2.0 <= s <= 2.3 for s in sleeps) and len(sleeps) == 2
    # the upload is sent whole on every attempt
    assert all(b"glTF...." in r.content for r in calls)


def test_backoff_is_exponential_capped_and_jittered() -> None:
    delays = [fc.FractureClient.retry_delay(a) for a in range(10) for _ in range(20)]
    assert max(delays) <= C.MAX_RETRY_DELAY
    first = [fc.FractureClient.retry_delay(0) for _ in range(50)]
    assert all(0.75 * C.INITIAL_RETRY_DELAY <= d <= C.INITIAL_RETRY_DELAY for d in first)
    assert len(set(first)) > 1  # jitter
    assert fc.FractureClient.retry_delay(3) > fc.FractureClient.retry_delay(0)
    # a Retry-After beyond the cap falls back to backoff
    r = httpx.Response(503, headers={"Retry-After": "3600"})
    assert fc.FractureClient.retry_delay(0, r) <= C.INITIAL_RETRY_DELAY


@pytest.mark.parametrize("status", [429, 503])  # 503: services before queue-full became 429
def test_gives_up_after_max_retries_and_raises_typed(status: int) -> None:
    calls = 0

    def handler(request: httpx.Request) -> httpx.Response:
        nonlocal calls
        calls += 1
        r = problem("queue-full", status)
        r.headers["Retry-After"] = "1"
        return r

    client, sleeps = make_client(handler, max_retries=2)
    with pytest.raises(fc.QueueFullError) as info:
        client.retrieve(JOB_ID)
    assert calls == 3 and len(sleeps) == 2 and all(1.0 <= s <= 1.25 for s in sleeps)
    assert info.value.status_code == status and info.value.retry_after == 1.0
    assert info.value.request_id == "req-1" and isinstance(info.value, fc.RateLimitError)


def test_a_bare_429_is_retried_then_raises_rate_limit_error() -> None:
    """A 429 without a problem code (a gateway's): the same retries, then RateLimitError."""

    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(429, headers={"Retry-After": "2"}, text="slow down")

    client, sleeps = make_client(handler, max_retries=1)
    with pytest.raises(fc.RateLimitError) as info:
        client.retrieve(JOB_ID)
    assert type(info.value) is fc.RateLimitError and info.value.retry_after == 2.0
    assert len(sleeps) == 1 and 2.0 <= sleeps[0] <= 2.5


def test_connection_errors_are_retried_then_raised() -> None:
    n = 0

    def handler(request: httpx.Request) -> httpx.Response:
        nonlocal n
        n += 1
        if n == 1:
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(200, json=job_json("succeeded"))

    client, sleeps = make_client(handler)
    assert client.retrieve(JOB_ID).status == "succeeded" and len(sleeps) == 1

    def always(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("slow", request=request)

    client, sleeps = make_client(always, max_retries=1)
    with pytest.raises(fc.APITimeoutError):
        client.retrieve(JOB_ID)
    assert len(sleeps) == 1


def test_client_errors_are_not_retried() -> None:
    n = 0

    def handler(request: httpx.Request) -> httpx.Response:
        nonlocal n
        n += 1
        return problem("invalid-options", 422, errors=[{"field": "pieces", "message": "too small"}])

    client, sleeps = make_client(handler)
    with pytest.raises(fc.InvalidOptionsError) as info:
        client.submit(b"x", pieces=1)
    assert n == 1 and sleeps == []
    assert info.value.fields == ["pieces"] and info.value.status_code == 422


@pytest.mark.parametrize(
    ("code", "status", "cls"),
    [
        ("invalid-options", 422, fc.InvalidOptionsError),
        ("unsupported-format", 415, fc.UnsupportedFormatError),
        ("unreadable-file", 422, fc.UnreadableFileError),
        ("unsupported-feature", 422, fc.UnsupportedFeatureError),
        ("no-mesh", 422, fc.NoMeshError),
        ("too-large", 413, fc.TooLargeError),
        ("payload-too-large", 413, fc.PayloadTooLargeError),
        ("mesh-not-closed", 422, fc.MeshNotClosedError),
        ("mesh-not-manifold", 422, fc.MeshNotManifoldError),
        ("mesh-inside-out", 422, fc.MeshInsideOutError),
        ("zero-volume", 422, fc.ZeroVolumeError),
        ("non-finite-coordinates", 422, fc.NonFiniteCoordinatesError),
        ("queue-full", 429, fc.QueueFullError),
        ("queue-full", 503, fc.QueueFullError),  # services before queue-full became 429
        ("service-unavailable", 503, fc.ServiceUnavailableError),
        ("not-found", 404, fc.NotFoundError),
        ("not-ready", 409, fc.NotReadyError),
        ("unauthorized", 401, fc.AuthenticationError),
        ("something-new", 422, fc.UnprocessableEntityError),
        ("something-new", 500, fc.InternalServerError),
    ],
)
def test_problem_codes_map_to_classes(code: str, status: int, cls: type[fc.APIStatusError]) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return problem(code, status, boundary_edges=12, holes=2)

    client, _ = make_client(handler, max_retries=0)
    with pytest.raises(cls) as info:
        client.retrieve(JOB_ID)
    err = info.value
    assert type(err) is cls
    assert err.status_code == status and err.code == code and err.problem["code"] == code
    assert err.request_id == "req-1" and "req-1" in str(err)
    if cls is fc.MeshNotClosedError:
        assert (err.boundary_edges, err.holes) == (12, 2)  # type: ignore[attr-defined]


def test_job_problems_map_to_input_errors_or_job_failed() -> None:
    job = fc.Job(None, fc.JobState.from_dict(job_json("failed")))  # type: ignore[arg-type]
    err = error_from_job_problem(
        {"type": "/problems/mesh-not-closed", "status": 422, "code": "mesh-not-closed", "holes": 3}, job
    )
    assert isinstance(err, fc.MeshNotClosedError) and err.holes == 3 and err.job is job
    assert err.response is None and err.status_code == 422
    err2 = error_from_job_problem({"code": "job-timeout", "status": 500, "detail": "over 300 s"}, job)
    assert type(err2) is fc.JobFailedError and err2.reason == "over 300 s"
    cancelled = fc.Job(None, fc.JobState.from_dict(job_json("cancelled")))  # type: ignore[arg-type]
    assert isinstance(error_from_job_problem({}, cancelled), fc.JobCancelledError)


@pytest.mark.parametrize(
    "problem_body",
    [
        {"type": "/problems/out-of-memory", "status": 500, "code": "out-of-memory", "memory_limit_mb": 1024},
        # an older or trimmed error object: the code alone (via the type), no status
        {"type": "/problems/out-of-memory", "detail": "the job ran out of memory"},
    ],
    ids=["full", "type-only"],
)
def test_out_of_memory_job_is_a_job_failure_worth_rerunning(problem_body: dict[str, Any]) -> None:
    """A worker over FRACTURE_WORKER_MAX_MEMORY_MB is the service's failure, not the input's."""
    job = fc.Job(None, fc.JobState.from_dict(job_json("failed")))  # type: ignore[arg-type]
    err = error_from_job_problem(problem_body, job)
    assert type(err) is fc.JobFailedError and err.job is job and err.code == "out-of-memory"
    assert "out-of-memory" in JOB_FAILURE_CODES
    assert error_class_for("out-of-memory", 500) is fc.InternalServerError


def test_sse_decoder() -> None:
    d = SSEDecoder()
    lines = [": keepalive", "event: progress", 'data: {"a":', "data: 1}", "id: 7", "", "", "data: x", ""]
    events = [e for e in (d.decode(x) for x in lines) if e is not None]
    assert [e.event for e in events] == ["progress", "message"]
    assert events[0].data == '{"a":\n1}' and events[0].json() == {"a": 1} and d.last_event_id == "7"


def test_options_models_serialise_and_merge() -> None:
    opts = fc.FractureOptions(pieces=8, sites=fc.ImpactSites(point=(0, 1, 0), radius=0.5), simplify=0.5)
    assert opts.to_dict() == {
        "pieces": 8,
        "sites": {"mode": "impact", "point": [0, 1, 0], "radius": 0.5},
        "simplify": {"ratio": 0.5},
    }
    from fracture_client._models import merge_options

    merged = merge_options({"pieces": 4, "seed": 1}, {"pieces": 9, "gap": None, "repair": True})
    assert merged == {"pieces": 9, "seed": 1, "repair": True}
    back = fc.FractureOptions.from_dict({"pieces": 3, "sites": {"mode": "explicit", "points": [[0, 0, 0]] * 2}})
    assert isinstance(back.sites, fc.ExplicitSites) and back.pieces == 3


def test_manifest_parses_engine_shape() -> None:
    raw = {
        "engine": {"name": "fracture", "version": "0.1.0"},
        "input": {"format": "glb", "bounds": [[0, 0, 0], [1, 1, 1]], "volume": 1.0},
        "totals": {"pieces": 2, "volume": 1.0},
        "files": {"scene": "scene.glb", "preview": None},
        "notes": [],
        "future_field": 1,
        "pieces": [
            {
                "id": i,
                "file": f"pieces/piece_{i:04d}.glb",
                "volume": 0.5,
                "mass": 0.5,
                "centroid": [0.5, 0.5, 0.25 + 0.5 * i],
                "bounds": [[0, 0, 0.5 * i], [1, 1, 0.5 + 0.5 * i]],
                "inertia": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                "neighbours": [{"id": 1 - i, "area": 1.0}],
            }
            for i in range(2)
        ],
    }
    m = fc.Manifest.from_dict(raw)
    assert m.engine_version == "0.1.0" and m.total_volume == 1.0 and m.extra == {"future_field": 1}
    assert m.input is not None and m.input.bounds is not None and m.input.bounds.size == (1.0, 1.0, 1.0)
    assert m.piece(1).neighbours[0].id == 0 and m.pieces[0].inertia is not None


def test_manifest_parses_the_round_2_additions_typed() -> None:
    """units, levels (level/parent/children), collision hulls, principal moments and axes, and the
    bonds' normal and centroid are typed fields; a manifest without them (above) still parses."""
    bond = {"id": 1, "area": 0.5, "normal": [1, 0, 0], "centroid": [0.5, 0.0, 0.0]}
    raw = {
        "units": {"length": "m", "mass": "kg"},
        "density": 1000.0,
        "collision": {"tolerance": 0.001},
        "pieces": [
            {"id": 0, "level": 1, "parent": None, "children": [1, 2], "neighbours": []},
            {
                "id": 1,
                "level": 2,
                "parent": 0,
                "children": [],
                "collision": {"hulls": [{"vertices": 12, "volume": 0.26}], "convexity": 0.96},
                "principal_moments": [1, 2, 3],
                "principal_axes": [0, 0, 0, 1],
                "neighbours": [dict(bond, id=2)],
            },
            {"id": 2, "level": 2, "parent": 0, "children": [], "neighbours": [dict(bond, id=1, normal=[-1, 0, 0])]},
        ],
    }
    m = fc.Manifest.from_dict(raw)
    assert m.units == fc.Units(length="m", mass="kg") and m.extra == {} and m.density == 1000.0
    assert m.collision == fc.CollisionInfo(tolerance=0.001)
    assert [p.id for p in m.level(2)] == [1, 2] and [p.id for p in m.children(0)] == [1, 2]
    piece = m.piece(1)
    assert piece.parent == 0 and piece.level == 2 and piece.extra == {}
    assert piece.collision is not None and piece.collision.hulls[0].vertices == 12
    assert piece.collision.convexity == 0.96 and piece.principal_axes == (0.0, 0.0, 0.0, 1.0)
    assert piece.neighbours[0].normal == (1.0, 0.0, 0.0) and piece.neighbours[0].centroid == (0.5, 0.0, 0.0)
    old = fc.Manifest.from_dict({"pieces": [{"id": 0, "neighbours": [{"id": 1, "area": 1.0}]}]})
    assert old.units is None and old.collision is None and old.pieces[0].level is None and old.pieces[0].children == ()
    assert old.pieces[0].neighbours[0].normal is None and [p.id for p in old.level(1)] == [0]


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FRACTURE_URL", "http://example.invalid:9/")
    monkeypatch.setenv("FRACTURE_API_KEY", "k" * 20)
    with fc.FractureClient() as client:
        assert client.base_url == "http://example.invalid:9"
        assert client.default_headers()["Authorization"] == "Bearer " + "k" * 20


def test_async_client_retries_the_same_way() -> None:
    n = 0

    def handler(request: httpx.Request) -> httpx.Response:
        nonlocal n
        n += 1
        if n == 1:
            return httpx.Response(502)
        return httpx.Response(202, json=job_json())

    async def main() -> str:
        http = httpx.AsyncClient(base_url="http://test", transport=httpx.MockTransport(handler))
        async with fc.AsyncFractureClient("http://test", http_client=http) as client:
            slept: list[float] = []

            async def sleep(s: float) -> None:
                slept.append(s)

            client.sleep = sleep  # type: ignore[method-assign, assignment]
            job = await client.submit(json.dumps({"asset": {}}).encode())
            assert len(slept) == 1
            return job.id

    assert asyncio.run(main()) == JOB_ID


def test_docstring_examples() -> None:
    import doctest

    from fracture_client import _models

    assert doctest.testmod(_models).failed == 0


def test_wait_polls_when_the_service_has_no_event_stream() -> None:
    statuses = iter(["running", "running", "succeeded"])
    paths: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        paths.append(request.url.path)
        if request.url.path.endswith("/events"):
            return httpx.Response(404)
        return httpx.Response(200, json=job_json(next(statuses)))

    client, sleeps = make_client(handler)
    job = fc.Job(client, fc.JobState.from_dict(job_json("queued")))
    seen: list[str] = []
    job.wait(timeout=10, on_progress=lambda j: seen.append(j.status))
    assert seen == ["queued", "running", "succeeded"]
    assert sum(p.endswith("/events") for p in paths) == 1  # tried once, then polled


def test_wait_rides_out_connection_errors_until_its_timeout() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    client, sleeps = make_client(handler, max_retries=0)
    job = fc.Job(client, fc.JobState.from_dict(job_json("running")))
    with pytest.raises(fc.WaitTimeoutError):
        job.wait(timeout=0.2)
    assert sleeps  # it backed off instead of raising the first connection error


def test_progress_bar_redraws_on_a_terminal_and_prints_lines_otherwise() -> None:
    import io

    from fracture_client.cli import ProgressBar

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    job = fc.Job(None, fc.JobState.from_dict(job_json("running", stage="cut", progress=0.5)))  # type: ignore[arg-type]
    tty = Tty()
    bar = ProgressBar(tty)
    bar(job)
    bar(job)  # unchanged: not redrawn
    bar.close()
    assert tty.getvalue().count("\r") == 1 and " 50% cut" in tty.getvalue() and tty.getvalue().endswith("\n")
    plain = io.StringIO()
    ProgressBar(plain)(job)
    assert plain.getvalue() == f"{JOB_ID[:12]} cut 50%\n"


def _contract_codes() -> set[str]:
    """The codes of the table in docs/contract.md (the service's documented problem types)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "contract.md").read_text()
    return set(re.findall(r"^\| ([a-z]+(?:-[a-z]+)*) \| ", text, flags=re.MULTILINE)) - {"code"}


def test_every_problem_type_of_the_service_has_its_class() -> None:
    """Each code the service can answer (its STATUS_BY_CODE table, and the contract's) is raised
    as a class of its own, never the bare APIStatusError fallback; job-only codes fail the job."""
    problems = pytest.importorskip("service.problems")
    codes = set(problems.STATUS_BY_CODE)
    documented = _contract_codes()
    assert {"mesh-not-closed", "queue-full", "job-timeout"} <= documented  # the table was read
    assert documented <= codes, f"docs/contract.md lists codes the service lacks: {sorted(documented - codes)}"
    errors = pytest.importorskip("fracture.errors")
    engine_codes, todo = set(), [errors.FractureError]
    while todo:
        cls_ = todo.pop()
        engine_codes.add(cls_.code)
        todo += cls_.__subclasses__()
    unmapped = {c for c in engine_codes if c not in _BY_CODE and c not in JOB_FAILURE_CODES}
    assert not unmapped, f"engine error codes the SDK does not know: {sorted(unmapped)}"
    job = fc.Job(None, fc.JobState.from_dict(job_json("failed")))  # type: ignore[arg-type]
    for code in sorted(codes):
        status = problems.STATUS_BY_CODE[code][0]
        body = problems.problem_dict(code, f"{code}!")
        if code in JOB_FAILURE_CODES:
            err = error_from_job_problem(body, job)
            assert type(err) is (fc.JobCancelledError if code == "cancelled" else fc.JobFailedError), code
            assert err.status_code == status and err.reason == f"{code}!"
        if code != "cancelled":
            cls = error_class_for(code, status)
            assert cls is not fc.APIStatusError and code in _BY_CODE, f"{code}: no class of its own"
            # the retried kinds (5xx, 429 queue-full) and only those
            retried = status >= 500 or status == 429
            assert issubclass(cls, fc.InternalServerError | fc.RateLimitError) == retried, code
            assert (status in C.RETRYABLE_STATUSES) == retried, code
        if status < 500 and code != "cancelled":
            # an input error reported as the job's error raises the same class as the response would
            assert type(error_from_job_problem(body, job)) is error_class_for(code, status), code


def test_public_api_has_docstrings_with_examples() -> None:
    import inspect

    public = [getattr(fc, name) for name in fc.__all__]
    missing = [o.__name__ for o in public if (inspect.isclass(o) or inspect.isfunction(o)) and not inspect.getdoc(o)]
    assert missing == [], f"no docstring: {missing}"
    for cls in (fc.FractureClient, fc.AsyncFractureClient, fc.Job, fc.AsyncJob, fc.FractureResult):
        for name, member in inspect.getmembers(cls):
            if name.startswith("_") or not (inspect.isfunction(member) or isinstance(member, property)):
                continue
            assert inspect.getdoc(member), f"{cls.__name__}.{name} has no docstring"
    with_examples = [
        fc,
        fc.FractureClient,
        fc.AsyncFractureClient,
        fc.FractureClient.submit,
        fc.FractureClient.fracture,
        fc.Job,
        fc.Job.result,
        fc.AsyncJob,
        fc.FractureResult,
        fc.FractureOptions,
        fc.ImpactSites,
        fc.Manifest,
        fc.JobFailedError,
        fc._exceptions,
    ]
    for obj in with_examples:
        doc = inspect.getdoc(obj) or ""
        assert "Example::" in doc or ">>>" in doc, f"{getattr(obj, '__name__', obj)}: no example"
