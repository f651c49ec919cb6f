"""Bad requests get their documented status and problem type, and the server stays healthy."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable

import httpx
import pytest
from service_util import GLB, Server, assert_problem, bad_inputs, box_glb, submit, unique_seed, wait_job

BAD = bad_inputs()


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_mesh_gives_its_problem(name: str, client: httpx.Client, server: Server) -> None:
    data, status, code = BAD[name]
    r = submit(client, data, {"pieces": 3}, wait=30)
    body = assert_problem(r, status, code)
    if code == "mesh-not-closed":
        assert body["boundary_edges"] == 4 and body["holes"] == 1
    if status == 415:
        return  # refused at upload: no job
    # the job exists, failed with the same problem; a resubmission is not recomputed
    job_id = client.post("/v1/fractures", content=data, headers={"Content-Type": GLB}, params={"pieces": 3}).json()[
        "id"
    ]
    job = client.get(f"/v1/fractures/{job_id}").json()
    assert job["status"] == "failed" and job["error"]["type"] == f"/problems/{code}"
    assert_problem(client.get(f"/v1/fractures/{job_id}/result"), 409, "not-ready")
    assert server.healthy()


def test_repair_that_would_make_a_self_intersecting_solid_is_a_422(client: httpx.Client) -> None:
    from engine_util import cup_with_post, make_glb

    data = make_glb(*cup_with_post())
    body = assert_problem(
        submit(client, data, {"pieces": 3, "repair": True, "seed": unique_seed()}, wait=30),
        422,
        "mesh-self-intersecting",
    )
    assert body["crossing_holes"] == 1 and body["filled_holes"] == 1 and body["intersecting_pairs"] > 0
    assert "cross the mesh's own surface" in body["detail"] or "crosses the mesh's own surface" in body["detail"]


def test_without_wait_a_bad_mesh_is_a_failed_job(client: httpx.Client) -> None:
    data, _, code = BAD["open"]
    r = client.post("/v1/fractures", content=data, headers={"Content-Type": GLB}, params={"seed": unique_seed()})
    assert r.status_code == 202
    job = wait_job(client, r.json()["id"])
    assert job["status"] == "failed" and job["error"]["code"] == code and job["error"]["status"] == 422


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"pieces": 1}, "pieces"),
        ({"pieces": 201}, "pieces"),  # over this server's FRACTURE_MAX_PIECES
        ({"piecez": 4}, "piecez"),
        ({"sites": {"mode": "impact", "point": [0, 0]}}, "sites.impact.point"),
        ({"gap": -1}, "gap"),
    ],
)
def test_bad_options_name_the_field(options: dict[str, object], field: str, client: httpx.Client) -> None:
    body = assert_problem(submit(client, box_glb(), options), 422, "invalid-options")
    assert any(e["field"] == field for e in body["errors"]), body["errors"]


def test_options_that_are_not_json(client: httpx.Client) -> None:
    r = client.post("/v1/fractures", files={"mesh": ("a.glb", box_glb())}, data={"options": "{pieces: 3"})
    assert_problem(r, 422, "invalid-options")
    r = client.post("/v1/fractures", content=box_glb(), headers={"Content-Type": GLB}, params={"options": "[1]"})
    assert_problem(r, 422, "invalid-options")


def test_json_that_json_cannot_read_is_a_422_not_a_500(client: httpx.Client, server: Server) -> None:
    """An integer over 4300 digits raises ValueError and deep nesting RecursionError, neither a
    JSONDecodeError: both went through as 500s, in the options field, a flat query parameter
    and the glTF document."""
    huge = "9" * 5000
    deep = "[" * 100_000 + "]" * 100_000
    for options in ('{"pieces": ' + huge + "}", deep):
        r = client.post("/v1/fractures", files={"mesh": ("a.glb", box_glb())}, data={"options": options})
        assert_problem(r, 422, "invalid-options")
    r = client.post("/v1/fractures", content=box_glb(), headers={"Content-Type": GLB}, params={"pieces": huge})
    body = assert_problem(r, 422, "invalid-options")
    assert any(e["field"] == "pieces" for e in body["errors"]), body
    gltf = ('{"asset": {"version": "2.0"}, "scene": ' + huge + "}").encode()
    assert_problem(submit(client, gltf, {"pieces": 3}, wait=30), 422, "unreadable-file")
    assert server.healthy()


def test_oversized_bodies_get_413(client: httpx.Client, server: Server) -> None:
    big = b"glTF" + b"\0" * (5 * 1024 * 1024)
    assert_problem(client.post("/v1/fractures", content=big, headers={"Content-Type": GLB}), 413, "payload-too-large")
    assert_problem(client.post("/v1/fractures", files={"mesh": ("big.glb", big)}), 413, "payload-too-large")

    def chunks() -> object:  # no Content-Length: refused once the limit is passed
        for _ in range(6):
            yield b"\0" * (1024 * 1024)

    r = client.post("/v1/fractures", content=chunks(), headers={"Content-Type": GLB})  # type: ignore[arg-type]
    assert_problem(r, 413, "payload-too-large")
    assert server.healthy()


def test_413_comes_before_the_body_is_read(server: Server) -> None:
    # announce 1 GiB, send 1 KiB and wait: the answer must come without the rest of the body
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        sock.sendall(
            b"POST /v1/fractures HTTP/1.1\r\nHost: x\r\nContent-Type: model/gltf-binary\r\n"
            b"Content-Length: 1073741824\r\n\r\nglTF" + bytes(1020)
        )
        reply = b""
        # headers and body may come in separate packets: read until the announced body is here
        while b"\r\n\r\n" not in reply or len(reply.split(b"\r\n\r\n", 1)[1]) < _content_length(reply):
            chunk = sock.recv(65536)
            if not chunk:
                break
            reply += chunk
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]
    assert b"/problems/payload-too-large" in reply
    assert server.healthy()


def _content_length(reply: bytes) -> int:
    head = reply.split(b"\r\n\r\n", 1)[0].lower()
    for line in head.split(b"\r\n"):
        if line.startswith(b"content-length:"):
            return int(line.split(b":", 1)[1])
    return 0


def test_wrong_content_type_is_415(client: httpx.Client) -> None:
    r = client.post("/v1/fractures", content=box_glb(), headers={"Content-Type": "application/json"})
    body = assert_problem(r, 415, "unsupported-format")
    assert body["content_type"] == "application/json"


def test_header_says_glb_but_bytes_are_not(client: httpx.Client) -> None:
    r = client.post("/v1/fractures", content=b"<html>not a mesh</html>", headers={"Content-Type": GLB})
    assert_problem(r, 415, "unsupported-format")


def test_the_bytes_decide_the_format(client: httpx.Client) -> None:
    import trimesh

    stl = trimesh.creation.box().export(file_type="stl")
    r = client.post(
        "/v1/fractures",
        content=stl,
        headers={"Content-Type": GLB, "Prefer": "wait=30"},
        params={"pieces": 3, "seed": unique_seed()},
    )
    assert r.status_code == 200 and r.json()["input"]["format"] == "stl" and r.json()["status"] == "succeeded"


def test_multipart_without_a_mesh_part(client: httpx.Client) -> None:
    r = client.post("/v1/fractures", files={"other": ("a.glb", box_glb())}, data={"options": "{}"})
    assert_problem(r, 422, "invalid-request")
    r = client.post("/v1/fractures", content=b"--x\r\n", headers={"Content-Type": "multipart/form-data"})
    assert_problem(r, 422, "invalid-request")


@pytest.mark.parametrize("suffix", ["", "/result", "/manifest", "/preview.png", "/scene.glb", "/events"])
def test_unknown_job_is_404(suffix: str, client: httpx.Client) -> None:
    for job_id in ("0" * 64, "not-a-job", "..%2f..%2fetc"):
        assert_problem(client.get(f"/v1/fractures/{job_id}{suffix}"), 404, "not-found")


def test_cancel_unknown_job_is_404(client: httpx.Client) -> None:
    assert_problem(client.delete(f"/v1/fractures/{'f' * 64}"), 404, "not-found")


def test_unknown_route_and_method_are_problems(client: httpx.Client) -> None:
    assert_problem(client.get("/v1/nothing"), 404, "not-found")
    assert_problem(client.put("/v1/fractures"), 405, "method-not-allowed")


def test_problem_carries_the_request_id(client: httpx.Client) -> None:
    r = client.get(f"/v1/fractures/{'0' * 64}", headers={"X-Request-ID": "trace-42"})
    assert r.headers["x-request-id"] == "trace-42" and r.json()["request_id"] == "trace-42"
    r = client.get(f"/v1/fractures/{'0' * 64}", headers={"X-Request-ID": "bad id\twith junk"})
    assert r.headers["x-request-id"] != "bad id\twith junk" and len(r.json()["request_id"]) == 32


def test_job_errors_are_json_ready(client: httpx.Client) -> None:
    data, _, _ = BAD["nan"]
    r = submit(client, data, {"seed": unique_seed()}, wait=30)
    json.dumps(r.json())
    assert r.json()["count"] == 1


def test_a_full_queue_answers_429_with_retry_after(make_server: Callable[..., Server]) -> None:
    """429 ("slow down"), not 503 ("this instance is down", kept for service-unavailable)."""
    from service_util import sphere_glb

    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_QUEUE_MAX="1")
    c = srv.client()
    running = submit(c, sphere_glb(5), {"pieces": 150, "seed": 1}).json()["id"]
    wait_job(c, running, until=("running",))
    queued = submit(c, box_glb(), {"pieces": 2, "seed": 2})
    assert queued.status_code == 202
    full = submit(c, box_glb(), {"pieces": 2, "seed": 3})
    body = assert_problem(full, 429, "queue-full")
    assert body["title"] == "Queue full"
    assert int(full.headers["retry-after"]) > 0 and "queue" in body["detail"]
    # the same job again is not a new one: it joins the queued job instead of being refused
    assert submit(c, box_glb(), {"pieces": 2, "seed": 2}).status_code == 202
    c.delete(f"/v1/fractures/{running}")
    done = wait_job(c, queued.json()["id"])
    assert done["status"] == "succeeded", done["error"]


def many_nodes_gltf(nodes: int = 700_000, size: int = 14_600_000) -> bytes:
    """A .gltf of one one-triangle mesh placed by ``nodes`` nodes, buffer embedded, padded to
    ``size`` bytes (the file of issue 11 was 14.6 MB)."""
    import base64

    import numpy as np

    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32).tobytes()
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [
            {
                "byteLength": len(positions),
                "uri": "data:application/octet-stream;base64," + base64.b64encode(positions).decode(),
            }
        ],
        "bufferViews": [{"buffer": 0, "byteLength": len(positions)}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}] * nodes,
        "scenes": [{"nodes": list(range(nodes))}],
        "scene": 0,
        "extras": {"padding": ""},
    }
    text = json.dumps(doc, separators=(",", ":"))
    return text.replace('"padding":""', '"padding":"' + "x" * max(0, size - len(text)) + '"').encode()


def test_a_gltf_of_700000_nodes_is_refused_in_under_a_second(make_server: Callable[..., Server]) -> None:
    import time

    data = many_nodes_gltf()
    assert len(data) == 14_600_000
    # the default triangle limit (2M) does not catch it: 700,000 triangles in all
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_MAX_UPLOAD_BYTES=str(32 << 20), FRACTURE_MAX_TRIANGLES="2000000")
    c = srv.client()
    assert submit(c, box_glb(), {"pieces": 2, "seed": 1}, wait=60).json()["status"] == "succeeded"  # worker ready
    started = time.monotonic()
    r = c.post("/v1/fractures", content=data, headers={"Content-Type": "model/gltf+json", "Prefer": "wait=5"})
    elapsed = time.monotonic() - started
    try:
        assert r.status_code in (413, 422), r.text[:300]
        body = assert_problem(r, r.status_code, r.json()["code"])
        assert "node" in body["detail"], body
        assert elapsed < 1.0, f"refused after {elapsed:.2f} s"
    finally:
        if r.status_code == 202 or r.headers.get("content-type", "").startswith("application/json"):
            c.delete(f"/v1/fractures/{r.json()['id']}")  # a worker stuck in load: free it for the next test
    # the service keeps answering, and its worker is free
    assert srv.healthy()
    assert submit(c, box_glb(), {"pieces": 2}, wait=60).json()["status"] == "succeeded"


def test_levels_over_the_total_piece_limit_are_refused_at_submit(make_server: Callable[..., Server]) -> None:
    # 10 × 10 × 10 pieces over three levels: 1110 in all, over this server's 500; refused before
    # any job is queued, naming the field
    srv = make_server(FRACTURE_MAX_PIECES_TOTAL="500")
    c = srv.client()
    options = {"pieces": 10, "levels": [{"pieces": 10}, {"pieces": 10}]}
    r = c.post("/v1/fractures", files={"mesh": ("box.glb", box_glb())}, data={"options": json.dumps(options)})
    body = assert_problem(r, 422, "invalid-options")
    assert "levels" in body["detail"] and "1110" in body["detail"], body
    assert submit(c, box_glb(), {"pieces": 10, "levels": [{"pieces": 4}]}, wait=60).json()["status"] == "succeeded"
