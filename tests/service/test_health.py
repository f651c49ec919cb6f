"""Liveness, readiness, metrics, the browser page and structured logs."""

from __future__ import annotations

import json
import time

import httpx
from service_util import Server, box_glb, submit, unique_seed


def test_healthz_and_readyz(client: httpx.Client) -> None:
    import fracture

    health = client.get("/healthz").json()
    assert health["status"] == "ok" and health["engine_version"] == fracture.ENGINE_VERSION
    ready = client.get("/readyz").json()
    assert ready["status"] == "ready" and all(ready["checks"].values())


def test_metrics_expose_jobs_queue_stages_cache_and_bytes(client: httpx.Client) -> None:
    job = submit(client, box_glb(), {"pieces": 3, "seed": unique_seed()}, wait=30).json()
    client.get(job["links"]["result"])
    text = client.get("/metrics").text
    for name in (
        'fracture_jobs{status="succeeded"}',
        "fracture_queue_depth",
        "fracture_workers_alive 2.0",
        'fracture_stage_duration_seconds_count{stage="cut"}',
        "fracture_cache_hits_total",
        "fracture_cache_misses_total",
        'fracture_bytes_served_total{artifact="zip"}',
        'fracture_http_requests_total{method="GET",route="/v1/fractures/{job_id}/result",status="200"}',
    ):
        assert name in text, name


def test_browser_page_and_static_files(client: httpx.Client) -> None:
    from service.routes.web import WEB_DIR

    page = client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    if (WEB_DIR / "index.html").is_file():
        assert page.content == (WEB_DIR / "index.html").read_bytes()
    for asset in sorted(p for p in WEB_DIR.iterdir() if p.is_file() and p.suffix in (".js", ".css"))[:3]:
        assert client.get(f"/static/{asset.name}").content == asset.read_bytes()
    assert client.get("/static/../config.py").status_code == 404


def test_static_files_revalidate_and_hide_the_tooling(client: httpx.Client) -> None:
    from service.routes.web import WEB_DIR

    asset = sorted(p.name for p in WEB_DIR.glob("*.js"))[0]
    r = client.get(f"/static/{asset}")
    assert r.status_code == 200 and r.headers["cache-control"] == "no-cache"
    etag = r.headers["etag"]
    again = client.get(f"/static/{asset}", headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.content == b""
    # not part of the page: npm's files, the install script, node_modules, dotfiles
    for path in ("package.json", "package-lock.json", "install.sh", ".gitignore", "node_modules/three/package.json"):
        assert client.get(f"/static/{path}").status_code == 404, path


def test_one_json_log_line_per_request_with_its_ids(client: httpx.Client, server: Server) -> None:
    job = submit(client, box_glb(), {"pieces": 2, "seed": unique_seed()}, wait=30).json()
    client.get(f"/v1/fractures/{job['id']}", headers={"X-Request-ID": "log-check-1"})
    # the access line is written once the response has gone out, and the log reaches the file a
    # moment later: wait for it (a loaded machine took longer than the GET's return)
    deadline = time.monotonic() + 10
    while True:
        lines = [json.loads(line) for line in server.log().splitlines() if line.startswith("{")]
        request = [e for e in lines if e.get("request_id") == "log-check-1" and e["msg"] == "request"]
        if request or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert len(request) == 1
    assert request[0]["job_id"] == job["id"] and request[0]["status"] == 200 and request[0]["ms"] >= 0
    states = [e["msg"] for e in lines if e.get("job_id") == job["id"] and e["msg"].startswith("job ")]
    assert states[:3] == ["job queued", "job running", "job succeeded"]
