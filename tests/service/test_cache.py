"""The content-hash cache: computed once, deduplicated in flight, verified on read, LRU-bounded."""

from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
from service_util import Server, box_glb, metric, sphere_glb, submit, unique_seed, wait_job


def blob_path(server: Server, sha256: str) -> Path:
    return server.data_dir / "cache" / "blobs" / sha256[:2] / sha256


def test_second_submission_is_a_cache_hit(client: httpx.Client) -> None:
    mesh, options = box_glb(), {"pieces": 4, "seed": unique_seed()}
    started, hits = metric(client, "fracture_jobs_started_total"), metric(client, "fracture_cache_hits_total")
    first = submit(client, mesh, options, wait=30)
    assert first.status_code == 200 and first.json()["status"] == "succeeded"
    second = submit(client, mesh, options)
    assert second.status_code == 200 and second.json()["id"] == first.json()["id"]
    assert second.json()["result"] == first.json()["result"]
    assert metric(client, "fracture_jobs_started_total") == started + 1
    assert metric(client, "fracture_cache_hits_total") == hits + 1
    assert metric(client, "fracture_submissions_total", outcome="cached") >= 1


def test_twenty_concurrent_identical_submissions_compute_once(server: Server, client: httpx.Client) -> None:
    mesh, options = sphere_glb(4), {"pieces": 40, "seed": unique_seed()}
    started = metric(client, "fracture_jobs_started_total")
    misses = metric(client, "fracture_cache_misses_total")

    def one(_: int) -> httpx.Response:
        with httpx.Client(base_url=server.url, timeout=60) as c:
            return submit(c, mesh, options)

    with ThreadPoolExecutor(20) as pool:
        responses = list(pool.map(one, range(20)))
    assert all(r.status_code in (200, 202) for r in responses), [r.status_code for r in responses]
    ids = {r.json()["id"] for r in responses}
    assert len(ids) == 1
    done = wait_job(client, ids.pop())
    assert done["status"] == "succeeded"
    assert metric(client, "fracture_jobs_started_total") == started + 1
    assert metric(client, "fracture_cache_misses_total") == misses + 1


def test_a_flipped_byte_is_detected_and_recomputed(server: Server, client: httpx.Client) -> None:
    mesh, options = box_glb(), {"pieces": 5, "seed": unique_seed()}
    job = submit(client, mesh, options, wait=30).json()
    good = client.get(job["links"]["result"]).content
    sha = job["result"]["etag"].strip('"')
    path = blob_path(server, sha)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    corruptions = metric(client, "fracture_cache_corruptions")
    r = client.get(job["links"]["result"])
    assert r.status_code == 409 and r.json()["type"] == "/problems/not-ready"  # never the bad bytes
    assert metric(client, "fracture_cache_corruptions") == corruptions + 1
    wait_job(client, job["id"])
    again = client.get(job["links"]["result"])
    assert again.status_code == 200 and again.content == good
    assert hashlib.sha256(again.content).hexdigest() == sha
    # a resubmission after corruption recomputes too instead of answering from the bad blob
    data = bytearray(path.read_bytes())
    data[10] ^= 0xFF
    path.write_bytes(bytes(data))
    resubmitted = submit(client, mesh, options, wait=30)
    assert resubmitted.json()["status"] == "succeeded"
    assert client.get(job["links"]["result"]).content == good


def test_cache_is_bounded_with_lru_eviction(make_server: object) -> None:
    srv = make_server(FRACTURE_CACHE_MAX_BYTES=str(1024 * 1024), FRACTURE_WORKERS="1")  # type: ignore[operator]
    c = srv.client()
    jobs = [submit(c, sphere_glb(3), {"pieces": 24, "seed": s}, wait=60).json() for s in range(4)]
    assert all(j["status"] == "succeeded" for j in jobs)
    blobs = [p for p in (srv.data_dir / "cache" / "blobs").rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in blobs) <= 1024 * 1024 + max(p.stat().st_size for p in blobs)
    assert metric(c, "fracture_cache_evictions") > 0
    first = jobs[0]
    r = c.get(first["links"]["result"])
    if r.status_code == 409:  # evicted: recomputed from the input (or the input is gone too: 404)
        wait_job(c, first["id"])
        r = c.get(first["links"]["result"])
    if r.status_code == 404:
        r2 = submit(c, sphere_glb(3), {"pieces": 24, "seed": 0}, wait=60)
        assert r2.json()["status"] == "succeeded"
        r = c.get(first["links"]["result"])
    assert r.status_code == 200 and r.headers["etag"] == first["result"]["etag"]


def test_the_same_mesh_again_keeps_its_stored_input_unless_it_was_damaged(server: Server, client: httpx.Client) -> None:
    """An input blob verified moments ago is kept (no rename over it, no second fsync); one whose
    file changed since is replaced by the upload's bytes."""
    mesh = box_glb(1.0 + unique_seed() / 1000)
    path = blob_path(server, hashlib.sha256(mesh).hexdigest())

    def fracture_with_a_new_seed() -> None:
        r = submit(client, mesh, {"pieces": 3, "seed": unique_seed()}, wait=30)
        assert r.json()["status"] == "succeeded", r.text

    fracture_with_a_new_seed()
    kept = path.stat().st_ino
    fracture_with_a_new_seed()
    assert path.stat().st_ino == kept and path.read_bytes() == mesh
    damaged = bytearray(mesh)
    damaged[-1] ^= 0xFF
    path.write_bytes(bytes(damaged))
    fracture_with_a_new_seed()
    assert path.read_bytes() == mesh and path.stat().st_ino != kept
