"""Requests the HTTP parser refuses before the app sees them are problems too, on a real socket.

uvicorn used to answer them itself with ``400 text/plain`` (a 10 MB options query string, for
one). ``service.http_server.ProblemH11Protocol`` answers problem+json instead. The server here
is the service's app under uvicorn with ``server_options``, as ``fracture serve`` is to run it.
"""

from __future__ import annotations

import contextlib
import json
import socket
import sys
import threading
from collections.abc import Callable, Iterator

import pytest
from service_util import GLB, SHARED_ENV, Server, box_glb, unique_seed

from service.http_server import MAX_REQUEST_HEAD_BYTES

SERVE_WITH_SERVER_OPTIONS = [
    sys.executable,
    "-c",
    "import sys, uvicorn\n"
    "from service.config import load_settings\n"
    "from service.http_server import server_options\n"
    "from service.main import create_app\n"
    "settings = load_settings()\n"
    "uvicorn.run(create_app(settings), host='127.0.0.1', port=int(sys.argv[1]), log_config=None,\n"
    "            access_log=False, **server_options(settings))\n",
    "{port}",
]
TEN_MB = 10 * 1024 * 1024


@pytest.fixture(scope="module")
def limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("http-limits")
    env = {**SHARED_ENV, "FRACTURE_WORKERS": "1"}
    srv = Server(root / "data", env, root / "server.log", command=SERVE_WITH_SERVER_OPTIONS).start()
    yield srv
    srv.stop()


def exchange(port: int, request: bytes, timeout: float = 60) -> tuple[int, dict[str, str], bytes]:
    """Send ``request`` (in a thread: the server may answer before it has read it all) and read
    the whole answer; (status, headers, body)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as sock:

        def send() -> None:
            with contextlib.suppress(OSError):  # the server may close once it has answered
                sock.sendall(request)

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        reply = b""
        while b"\r\n\r\n" not in reply or len(reply.split(b"\r\n\r\n", 1)[1]) < _length(reply):
            chunk = sock.recv(65536)
            if not chunk:
                break
            reply += chunk
        sender.join(timeout)
    head, _, body = reply.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:] if ":" in line)}
    return int(lines[0].split()[1]), headers, body


def _length(reply: bytes) -> int:
    for line in reply.split(b"\r\n\r\n", 1)[0].lower().split(b"\r\n"):
        if line.startswith(b"content-length:"):
            return int(line.split(b":", 1)[1])
    return 1 << 62


def assert_refused(status: int, headers: dict[str, str], body: bytes, expected: int) -> dict[str, object]:
    assert status == expected, (status, body[:300])
    assert headers["content-type"] == "application/problem+json", headers
    problem: dict[str, object] = json.loads(body)
    assert problem["type"] == "/problems/invalid-request" and problem["code"] == "invalid-request"
    assert problem["status"] == expected and problem["title"] and problem["detail"]
    assert problem["request_id"] == headers["x-request-id"]
    return problem


def ten_mb_options_request() -> bytes:
    options = '{"pieces":3,"interior":{"material":"' + "m" * TEN_MB + '"}}'
    return (
        f"POST /v1/fractures?options={options} HTTP/1.1\r\nHost: x\r\nContent-Type: {GLB}\r\nContent-Length: 0\r\n\r\n"
    ).encode()


def test_a_10_mb_options_query_string_is_a_414_problem(limited: Server) -> None:
    problem = assert_refused(*exchange(limited.port, ten_mb_options_request()), expected=414)
    assert problem["limit_bytes"] == MAX_REQUEST_HEAD_BYTES and "options" in str(problem["detail"])
    assert limited.healthy()


def test_headers_over_the_limit_are_a_431_problem(limited: Server) -> None:
    request = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: " + b"b" * (2 * MAX_REQUEST_HEAD_BYTES) + b"\r\n\r\n"
    assert_refused(*exchange(limited.port, request), expected=431)
    assert limited.healthy()


def test_bytes_that_are_not_http_are_a_400_problem(limited: Server) -> None:
    assert_refused(*exchange(limited.port, b"\x16\x03\x01 not http at all\r\n\r\n"), expected=400)
    assert limited.healthy()


def test_options_over_uvicorns_default_limit_now_reach_the_service(limited: Server) -> None:
    """h11 refused request heads over 16 KiB; options as long as a form field may be now work."""
    options = "%7B%22pieces%22%3A3%2C%22seed%22%3A" + str(unique_seed()) + "%7D" + "%20" * 60_000  # 180 KB
    mesh = box_glb()
    request = (
        f"POST /v1/fractures?options={options} HTTP/1.1\r\nHost: x\r\nContent-Type: {GLB}\r\n"
        f"Content-Length: {len(mesh)}\r\n\r\n"
    ).encode() + mesh
    status, _, body = exchange(limited.port, request)
    assert status in (200, 202), body[:300]
    assert json.loads(body)["options"]["pieces"] == 3


def test_fracture_serve_answers_a_10_mb_query_string_with_a_problem(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    assert_refused(*exchange(srv.port, ten_mb_options_request()), expected=414)
