"""The committed OpenAPI file is current, declares problems, and the running server matches it."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import httpx
import pytest
from service_util import REPO, Server

OPENAPI = REPO / "openapi" / "openapi.json"


def test_committed_openapi_is_current() -> None:
    from service.openapi import render

    assert OPENAPI.is_file(), "run `python -m service.openapi`"
    assert OPENAPI.read_text() == render(), "openapi/openapi.json is stale: run `python -m service.openapi`"


def test_every_error_response_is_a_problem() -> None:
    spec = json.loads(OPENAPI.read_text())
    assert "Problem" in spec["components"]["schemas"]
    seen = 0
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            for status, response in op["responses"].items():
                if status.startswith(("4", "5")):
                    seen += 1
                    schema = response["content"]["application/problem+json"]["schema"]
                    assert schema == {"$ref": "#/components/schemas/Problem"}, (method, path, status)
    assert seen > 20


def test_submit_declares_429_for_a_full_queue_and_503_for_unavailable() -> None:
    from service.problems import STATUS_BY_CODE

    assert STATUS_BY_CODE["queue-full"][0] == 429 and STATUS_BY_CODE["service-unavailable"][0] == 503
    responses = json.loads(OPENAPI.read_text())["paths"]["/v1/fractures"]["post"]["responses"]
    assert responses["429"]["description"] == "Queue full"
    assert responses["503"]["description"] == "Service unavailable"


def test_server_serves_the_same_document(client: httpx.Client) -> None:
    assert client.get("/openapi.json").json() == json.loads(OPENAPI.read_text())


def test_docs_work_offline(client: httpx.Client) -> None:
    page = client.get("/docs")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    external = re.findall(r"""(?:src|href)=["'](https?:)?//""", page.text)
    assert not external, "the docs page must not load anything from the internet"
    for asset in re.findall(r"""(?:src|href)=["'](/docs-assets/[^"']+)""", page.text):
        assert client.get(asset).status_code == 200, asset


def test_schemathesis_finds_no_server_error_and_no_schema_mismatch(server: Server) -> None:
    cmd = [
        sys.executable,
        "-m",
        "schemathesis.cli",
        "run",
        str(OPENAPI),
        "--url",
        server.url,
        "--max-examples",
        "10",
        "--seed",
        "1",
        # one thread: with two, hypothesis parses lambdas' sources (ast.parse) in both at once, and
        # CPython 3.11 then fails now and then with "SystemError: AST constructor recursion depth
        # mismatch" in the tool itself, every check passed (the faster the service, the oftener)
        "--workers",
        "1",
        "--no-color",
        "--request-timeout",
        "30",
        "--phases",
        "examples,coverage,fuzzing,stateful",
        "--checks",
        "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance",
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    (REPO / ".pytest_cache").mkdir(exist_ok=True)
    (REPO / ".pytest_cache" / "schemathesis.log").write_text(proc.stdout + proc.stderr)
    if "No module named schemathesis.cli" in proc.stderr:
        pytest.skip("schemathesis CLI not importable as a module")
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-2000:]
    assert server.healthy()
