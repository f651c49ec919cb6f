"""``/v1/fractures``: submit (raw and multipart) → poll → download, with the zip's invariants."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable

import httpx
import numpy as np
from engine_checks import check_closed_pieces, check_no_overlap, check_volume_sum
from engine_util import generated_reference, unzip_result
from service_util import GLB, Server, box_glb, sphere_glb, submit, unique_seed, wait_job


def test_raw_body_submit_poll_download_holds_the_invariants(client: httpx.Client) -> None:
    ref = generated_reference("sphere")
    seed = unique_seed()
    r = client.post(f"/v1/fractures?pieces=6&seed={seed}", content=ref.source, headers={"Content-Type": GLB})
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/fractures/{job['id']}" == job["links"]["self"]
    assert job["status"] in ("queued", "running") and job["options"]["pieces"] == 6
    assert job["input"] == {"filename": None, "bytes": len(ref.source), "format": "glb"}
    done = wait_job(client, job["id"])
    assert done["status"] == "succeeded", done
    assert done["progress"] == 1.0 and done["started_at"] and done["finished_at"]
    result = client.get(done["links"]["result"])
    assert result.status_code == 200
    assert result.headers["content-type"] == "application/zip"
    assert result.headers["etag"] == done["result"]["etag"]
    assert "immutable" in result.headers["cache-control"]
    assert done["result"]["bytes"] == len(result.content)
    unz = unzip_result(result.content)
    assert done["result"]["pieces"] == unz.manifest["totals"]["pieces"] == 6
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    check_no_overlap(unz, ref, np.random.default_rng(0), count=100)
    # the single-file routes serve exactly the zip's members
    assert client.get(done["links"]["manifest"]).content == unz.files["manifest.json"]
    assert client.get(done["links"]["scene"]).content == unz.files["scene.glb"]
    preview = client.get(done["links"]["preview"])
    assert preview.headers["content-type"] == "image/png" and preview.content == unz.files["preview.png"]


def test_multipart_gives_the_same_job_as_the_raw_body(client: httpx.Client) -> None:
    mesh, options = box_glb(), {"pieces": 4, "seed": unique_seed()}
    first = submit(client, mesh, options, multipart=True, filename="../../etc/crate.glb", wait=30)
    assert first.status_code == 200, first.text
    job = first.json()
    assert job["status"] == "succeeded"
    assert job["input"]["filename"] == "crate.glb"  # display only, never a path
    again = submit(client, mesh, options, wait=30)
    assert again.status_code == 200 and again.json()["id"] == job["id"]


def test_options_as_flat_query_parameters_and_dotted_names(client: httpx.Client) -> None:
    seed = unique_seed()
    r = client.post(
        "/v1/fractures",
        content=sphere_glb(),
        headers={"Content-Type": "application/octet-stream"},
        params={
            "pieces": "5",
            "seed": str(seed),
            "sites.mode": "impact",
            "sites.point": "[0,0,1]",
            "sites.radius": "0.5",
            "output": json.dumps({"preview": False}),
        },
    )
    assert r.status_code == 202, r.text
    options = r.json()["options"]
    assert options["sites"]["mode"] == "impact" and options["sites"]["point"] == [0, 0, 1]
    assert options["output"]["scene"] is True and options["output"]["preview"] is False  # the rest: defaults
    done = wait_job(client, r.json()["id"])
    assert done["status"] == "succeeded"
    missing = client.get(done["links"]["preview"])
    assert missing.status_code == 404 and missing.json()["type"] == "/problems/not-found"


def test_prefer_wait_returns_the_finished_job(client: httpx.Client) -> None:
    r = submit(client, box_glb(), {"pieces": 3, "seed": unique_seed()}, wait=30)
    assert r.status_code == 200
    assert r.headers["preference-applied"] == "wait=30"
    assert r.json()["status"] == "succeeded" and r.json()["result"]["pieces"] == 3


def test_etag_if_none_match_gives_304(client: httpx.Client) -> None:
    job = submit(client, box_glb(), {"pieces": 3, "seed": unique_seed()}, wait=30).json()
    first = client.get(job["links"]["result"])
    etag = first.headers["etag"]
    assert etag == f'"{__import__("hashlib").sha256(first.content).hexdigest()}"'
    again = client.get(job["links"]["result"], headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == etag
    other = client.get(job["links"]["result"], headers={"If-None-Match": '"nope"'})
    assert other.status_code == 200
    ranged = client.get(job["links"]["result"], headers={"Range": "bytes=0-9"})
    assert ranged.status_code == 206 and ranged.content == first.content[:10]


def test_result_download_is_an_immutable_attachment_named_by_the_job_id(client: httpx.Client) -> None:
    job = submit(client, box_glb(), {"pieces": 3, "seed": unique_seed()}, wait=30).json()
    r = client.get(job["links"]["result"])
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    job_id = job["id"]
    assert r.headers["content-disposition"] == f'attachment; filename="{job_id}.zip"'
    assert r.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert int(r.headers["content-length"]) == len(r.content) == job["result"]["bytes"]
    manifest = client.get(job["links"]["manifest"])
    assert manifest.status_code == 200 and "content-disposition" not in manifest.headers


def test_a_download_is_the_same_bytes_and_headers_whichever_way_it_is_sent(client: httpx.Client) -> None:
    """A plain GET is read whole and sent as one body; a revalidation that does not match, a range
    and a HEAD go through FileResponse: the same file, the same headers."""
    job = submit(client, box_glb(), {"pieces": 3, "seed": unique_seed()}, wait=30).json()
    for link in ("result", "manifest", "preview", "scene"):
        url = job["links"][link]
        plain = client.get(url)
        revalidated = client.get(url, headers={"If-None-Match": '"other"'})
        head = client.head(url)
        whole_range = client.get(url, headers={"Range": "bytes=0-"})
        assert plain.status_code == revalidated.status_code == head.status_code == 200, link
        assert plain.content == revalidated.content == whole_range.content and head.content == b"", link
        assert whole_range.status_code == 206, link
        names = ("content-type", "content-length", "etag", "cache-control", "accept-ranges", "last-modified")
        names += ("content-disposition",) if link == "result" else ()
        expected = {name: revalidated.headers.get(name) for name in names}
        assert None not in expected.values(), (link, expected)
        assert {name: plain.headers.get(name) for name in names} == expected, link
        assert {name: head.headers.get(name) for name in names} == expected, link
        assert int(expected["content-length"]) == len(plain.content), link


def test_events_stream_progress_then_done(make_server: Callable[..., Server]) -> None:
    """Subscribed before the job starts, the stream reports every engine stage, in order.

    The one worker is stopped (SIGSTOP) until the stream's first event has arrived, so the
    early stages cannot pass before the subscription however slow the machine is.
    """
    server = make_server(FRACTURE_WORKERS="1")
    client = server.client()
    (worker,) = server.worker_pids()
    os.kill(worker, signal.SIGSTOP)
    try:
        r = submit(client, sphere_glb(3), {"pieces": 24, "seed": unique_seed()})
        job_id = r.json()["id"]
        events: list[tuple[str, dict[str, object]]] = []
        with client.stream("GET", f"/v1/fractures/{job_id}/events") as stream:
            assert stream.headers["content-type"].startswith("text/event-stream")
            kind = None
            for line in stream.iter_lines():
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: "):
                    assert kind is not None
                    events.append((kind, json.loads(line[6:])))
                    os.kill(worker, signal.SIGCONT)  # subscribed: let the job run
                    if kind == "done":
                        break
    finally:
        os.kill(worker, signal.SIGCONT)
    kinds = [k for k, _ in events]
    assert kinds[-1] == "done" and kinds.count("done") == 1 and "progress" in kinds
    assert events[0][1]["status"] in ("queued", "running") and events[0][1]["stage"] is None, events[0]
    progress = [float(e["progress"]) for k, e in events if k == "progress"]  # type: ignore[arg-type]
    assert progress == sorted(progress) and events[-1][1]["status"] == "succeeded"
    # each engine stage is reported, once, in the engine's order
    from fracture import STAGES

    stages = [e["stage"] for k, e in events if k == "progress" and e["status"] == "running" and e["stage"]]
    seen = [st for i, st in enumerate(stages) if i == 0 or st != stages[i - 1]]
    assert seen == list(STAGES), seen


def test_cancel_a_running_job_and_the_pool_recovers(client: httpx.Client, server: Server) -> None:
    r = submit(client, sphere_glb(5), {"pieces": 150, "seed": unique_seed()})
    job_id = r.json()["id"]
    wait_job(client, job_id, until=("running", "succeeded", "failed"))
    cancelled = client.delete(f"/v1/fractures/{job_id}")
    assert cancelled.status_code == 200
    body = cancelled.json()
    if body["status"] != "succeeded":  # it may win the race on a fast machine
        assert body["status"] == "cancelled" and body["error"]["code"] == "cancelled"
        assert wait_job(client, job_id)["status"] == "cancelled"
        assert client.get(f"/v1/fractures/{job_id}/result").status_code == 409
    ok = submit(client, box_glb(), {"pieces": 3, "seed": unique_seed()}, wait=60)
    assert ok.json()["status"] == "succeeded"
    assert server.healthy()


def test_unfinished_result_is_409_with_retry_after(client: httpx.Client) -> None:
    r = submit(client, sphere_glb(5), {"pieces": 120, "seed": unique_seed()})
    job = r.json()
    result = client.get(job["links"]["result"])
    if result.status_code == 409:
        assert result.json()["type"] == "/problems/not-ready" and result.headers["retry-after"]
    client.delete(job["links"]["self"])


def test_patterns_lists_the_engine_patterns(client: httpx.Client) -> None:
    import fracture

    body = client.get("/v1/patterns").json()
    assert {p["name"] for p in body["patterns"]} == set(fracture.PATTERNS)
    assert all(p["sites"] > 1 for p in body["patterns"])
