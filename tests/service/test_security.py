"""API keys (Bearer, constant-time), the CORS allow-list, and no request data on disk paths."""

from __future__ import annotations

from collections.abc import Callable

import httpx
from service_util import Server, assert_problem, box_glb, submit

KEY = "k" * 24
OTHER = "o" * 24


def test_api_keys_are_required_when_configured(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_API_KEYS=f"{KEY},{OTHER}", FRACTURE_CORS_ORIGINS="https://app.example")
    anon = srv.client()
    for method, path in (("GET", "/v1/patterns"), ("POST", "/v1/fractures"), ("GET", f"/v1/fractures/{'0' * 64}")):
        r = anon.request(method, path)
        assert_problem(r, 401, "unauthorized")
        assert r.headers["www-authenticate"].startswith("Bearer")
    wrong = srv.client(headers={"Authorization": "Bearer " + "x" * 24})
    assert_problem(wrong.get("/v1/patterns"), 401, "unauthorized")
    assert_problem(srv.client(headers={"Authorization": f"Basic {KEY}"}).get("/v1/patterns"), 401, "unauthorized")
    for key in (KEY, OTHER):
        authed = srv.client(headers={"Authorization": f"Bearer {key}"})
        assert authed.get("/v1/patterns").status_code == 200
    authed = srv.client(headers={"Authorization": f"Bearer {KEY}"})
    assert submit(authed, box_glb(), {"pieces": 2}, wait=30).json()["status"] == "succeeded"
    # operations endpoints and the page stay open (probes, scrapers, browsers)
    for path in ("/healthz", "/readyz", "/metrics", "/", "/docs", "/openapi.json"):
        assert anon.get(path).status_code == 200, path

    # CORS: the allowed origin gets the headers (also on a preflight), another does not
    pre = anon.options(
        "/v1/fractures",
        headers={
            "Origin": "https://app.example",
            "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "authorization,content-type",
        },
    )
    assert pre.status_code == 200 and pre.headers["access-control-allow-origin"] == "https://app.example"
    r = authed.get("/v1/patterns", headers={"Origin": "https://app.example"})
    assert r.headers["access-control-allow-origin"] == "https://app.example"
    assert "etag" in r.headers.get("access-control-expose-headers", "").lower()
    r = authed.get("/v1/patterns", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in r.headers


def test_no_cors_headers_without_an_allow_list(client: httpx.Client) -> None:
    r = client.get("/v1/patterns", headers={"Origin": "https://app.example"})
    assert "access-control-allow-origin" not in r.headers


def test_client_file_names_never_reach_the_disk(client: httpx.Client, server: Server) -> None:
    name = "../../../../tmp/evil\x00name\n.glb"
    r = submit(client, box_glb(), {"pieces": 2, "seed": 424242}, multipart=True, filename=name, wait=30)
    assert r.status_code == 200
    shown = r.json()["input"]["filename"]
    assert "/" not in shown and "\x00" not in shown and "\n" not in shown
    on_disk = {p.name for p in server.data_dir.rglob("*")}
    assert not any("evil" in n for n in on_disk)
