"""Saved patterns and typed pattern listings in the SDK (issue 14, issue 11).

Against the real service: the built-in patterns come back typed, and a saved pattern round-trips
(save, list, get, a job using it by name) once the service has ``POST /v1/patterns`` (skipped
before). With httpx.MockTransport: the requests the SDK sends and how it reads the answers,
sync and async, in the response shapes the plan gives (``kind``, ``id``, ``saved_at``…).
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import fracture_client as fc
import httpx
import pytest
from fracture_client import FractureClient

PATTERN_ID = "c" * 64
SITES = [[0.5, 0.5, 0.5], [-0.5, -0.5, -0.5], [0.5, -0.5, 0.5], [-0.5, 0.5, -0.5]]


def stored(**extra: Any) -> dict[str, Any]:
    body = {"kind": "saved", "id": PATTERN_ID, "sites": SITES, "name": "four", "description": "", "noise": None}
    return {**body, "saved_at": "2025-01-01T00:00:00Z", **extra}


def listing() -> dict[str, Any]:
    return {
        "patterns": [
            {"kind": "builtin", "name": "shatter", "description": "glass", "sites": 59, "extent": [1, 1, 1]},
            {
                "kind": "saved",
                "id": PATTERN_ID,
                "name": "four",
                "description": "",
                "sites": 4,
                "extent": [0.5, 0.5, 0.5],
                "saved_at": "2025-01-01T00:00:00Z",
            },  # fmt: skip
        ]
    }


class Service:
    """A stand-in for the pattern routes, recording the requests."""

    def __init__(self) -> None:
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        path = request.url.path
        if request.method == "POST" and path == "/v1/patterns":
            body = json.loads(request.content)
            return httpx.Response(201, json=stored(**{k: v for k, v in body.items() if k != "sites"}))
        if path == "/v1/patterns":
            return httpx.Response(200, json=listing())
        if path == f"/v1/patterns/{PATTERN_ID}":
            return httpx.Response(200, json=stored(noise={"amplitude": 0.1, "frequency": 1, "octaves": 3,
                                                          "detail": 16}))  # fmt: skip
        if path == "/v1/options":
            return httpx.Response(200, json={"schema": {"type": "object"}, "defaults": {"pieces": 16, "density": 1000},
                                             "limits": {"max_pieces": 500, "max_levels": 3}})  # fmt: skip
        body = {"type": "/problems/not-found", "title": "nope", "status": 404, "code": "not-found"}
        return httpx.Response(404, json=body, headers={"content-type": "application/problem+json"})


def test_save_get_list_and_place_a_pattern() -> None:
    service = Service()
    with FractureClient("http://test", http_client=httpx.Client(transport=httpx.MockTransport(service))) as client:
        saved = client.save_pattern(SITES, name="four", noise=fc.NoiseOptions(amplitude=0.1))
        assert json.loads(service.requests[-1].content) == {"sites": SITES, "name": "four", "noise": {"amplitude": 0.1}}
        assert isinstance(saved, fc.StoredPattern) and saved.id == PATTERN_ID and saved.sites[0] == (0.5, 0.5, 0.5)
        # a whole SavedPattern works too, and an edited copy of a stored one
        client.save_pattern(saved.pattern)
        assert json.loads(service.requests[-1].content)["sites"] == SITES
        got = client.pattern(PATTERN_ID)
        assert isinstance(got.noise, fc.NoiseOptions) and got.noise.amplitude == 0.1 and got.extra == {}
        patterns = client.patterns()
        assert all(isinstance(p, fc.PatternInfo) and p.extra == {} for p in patterns)
        builtin, mine = patterns
        assert (builtin.kind, builtin.ref, builtin.extent) == ("builtin", "shatter", (1.0, 1.0, 1.0))
        assert mine.ref == PATTERN_ID and mine.place(scale=2.0).to_dict() == {"name": PATTERN_ID, "scale": 2.0,
                                                                             "mode": "pattern"}  # fmt: skip
        assert saved.place(point=(0, 1, 0)).to_dict() == {"name": PATTERN_ID, "point": [0, 1, 0], "mode": "pattern"}
        info = client.options_info()
        assert info.defaults is not None and info.defaults.density == 1000 and info.limits is not None
        assert info.limits.max_pieces == 500 and info.schema == {"type": "object"}
        with pytest.raises(fc.NotFoundError):
            client.pattern("d" * 64)
        with pytest.raises(ValueError):
            client.pattern("../fractures")


def test_the_async_client_does_the_same() -> None:
    service = Service()

    async def run() -> tuple[fc.StoredPattern, list[fc.PatternInfo], fc.StoredPattern, fc.ServiceOptions]:
        http = httpx.AsyncClient(transport=httpx.MockTransport(service))
        async with fc.AsyncFractureClient("http://test", http_client=http) as client:
            return (await client.save_pattern(SITES, name="four", description="four octants"),
                    await client.patterns(), await client.pattern(PATTERN_ID), await client.options_info())  # fmt: skip

    saved, patterns, got, info = asyncio.run(run())
    assert saved.id == got.id == patterns[1].id == PATTERN_ID and info.limits is not None
    assert json.loads(service.requests[0].content)["description"] == "four octants"


def test_a_malformed_answer_is_a_response_validation_error() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, json={"patterns": "nope"} if request.url.path == "/v1/patterns" else [1])

    client = FractureClient("http://test", http_client=httpx.Client(transport=httpx.MockTransport(handler)))
    with pytest.raises(fc.APIResponseValidationError):
        client.patterns()
    with pytest.raises(fc.APIResponseValidationError):
        client.pattern(PATTERN_ID)


# ---------------------------------------------------------------- the real service


@pytest.fixture(scope="module")
def client(service: Any) -> Any:
    with FractureClient(service.url) as c:
        yield c


def test_the_services_built_in_patterns_are_typed(client: FractureClient) -> None:
    patterns = client.patterns()
    assert patterns and all(isinstance(p, fc.PatternInfo) for p in patterns)
    engine = pytest.importorskip("fracture.patterns")
    by_name = {p.name: p for p in patterns}
    for name, pattern in engine.PATTERNS.items():
        assert by_name[name].sites == len(pattern.points)
        assert by_name[name].extent is not None and len(by_name[name].extent) == 3


def test_a_saved_pattern_round_trips_through_the_service(client: FractureClient, box_glb: bytes) -> None:
    try:
        saved = client.save_pattern(SITES, name="sdk-four", description="four sites")
    except fc.APIStatusError as exc:
        if exc.status_code in (404, 405):
            pytest.skip("the service has no POST /v1/patterns yet")
        raise
    engine_options = pytest.importorskip("fracture.options")
    assert saved.id == engine_options.SavedPattern(sites=SITES).id  # the content hash, as the engine has it
    assert saved.name == "sdk-four" and [list(p) for p in saved.sites] == SITES
    assert client.save_pattern(SITES, name="sdk-four").id == saved.id
    assert client.pattern(saved.id).sites == saved.sites
    assert any(p.id == saved.id and p.kind == "saved" for p in client.patterns())
    with client.fracture(box_glb, pieces=4, seed=1, sites=fc.PatternSites(name="sdk-four", scale=0.8)) as result:
        assert len(result.pieces) == 4
        assert result.job is not None and result.job.options is not None
        sites = result.job.options.sites
        assert isinstance(sites, fc.PatternSites) and sites.name == saved.id  # resolved to the id at submit
    with pytest.raises(fc.InvalidOptionsError):
        client.save_pattern([[0, 0, 0]])  # one site is no pattern


def test_the_services_options_info(client: FractureClient) -> None:
    info = client.options_info()
    engine_options = pytest.importorskip("fracture.options")
    defaults = engine_options.FractureOptions()
    assert info.defaults is not None and info.defaults.density == defaults.density
    assert isinstance(info.defaults.collision, fc.CollisionOptions) and info.defaults.collision.mode == "hull"
    assert info.limits is not None and info.limits.extra == {}
    assert info.limits.max_levels == engine_options.MAX_LEVELS and (info.limits.max_pieces or 0) >= 2
    assert "properties" in info.schema and "collision" in info.schema["properties"]
