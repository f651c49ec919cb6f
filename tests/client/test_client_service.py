"""The SDK against the real service (subprocess on 127.0.0.1): happy paths, cache, cancel, errors."""

from __future__ import annotations

import asyncio
import hashlib
import io
import os
import time
import zipfile
from pathlib import Path
from typing import Any

import fracture_client as fc
import httpx
import pytest
from fracture_client import AsyncFractureClient, FractureClient

pytestmark = pytest.mark.timeout(300)

PIECES = 4


@pytest.fixture
def client(service: Any) -> Any:
    with FractureClient(service.url, timeout=60) as c:
        yield c


def test_one_shot_fracture_of_a_khronos_asset(client: FractureClient, khronos_box: Path, tmp_path: Path) -> None:
    seen: list[tuple[str, float]] = []
    with client.fracture(
        khronos_box, pieces=PIECES, seed=1, timeout=240, on_progress=lambda j: seen.append((j.status, j.progress))
    ) as result:
        manifest = result.manifest
        assert len(manifest.pieces) >= PIECES
        assert manifest.input is not None and manifest.input.volume
        assert manifest.total_volume == pytest.approx(manifest.input.volume, rel=1e-5)
        for piece in manifest.pieces:
            assert piece.volume and piece.volume > 0 and piece.mass and len(piece.centroid) == 3
            assert piece.bounds is not None and piece.inertia is not None and len(piece.inertia) == 3
            assert all(0 <= n.id < len(manifest.pieces) and n.id != piece.id for n in piece.neighbours)
        assert any(p.neighbours for p in manifest.pieces)
        assert result.piece_glb(0)[:4] == b"glTF"
        assert (result.scene_glb() or b"")[:4] == b"glTF"
        assert (result.preview_png() or b"")[:8] == b"\x89PNG\r\n\x1a\n"
        out = result.save(tmp_path / "box")
        assert (out / "manifest.json").is_file() and (out / result.piece_name(0)).is_file()
    assert seen and seen[-1][0] == "succeeded"


def test_generated_box_submit_wait_result(client: FractureClient, box_glb: bytes, tmp_path: Path) -> None:
    job = client.submit(io.BytesIO(box_glb), filename="box.glb", pieces=PIECES, seed=2, density=2.0)
    assert len(job.id) == 64 and job.status in ("queued", "running", "succeeded")
    stages: list[str | None] = []
    job.wait(timeout=240, on_progress=lambda j: stages.append(j.stage))
    assert job.succeeded and job.progress == pytest.approx(1.0)
    assert job.result_summary is not None and job.result_summary.pieces and job.result_summary.pieces >= PIECES
    assert job.options is not None and job.options.pieces == PIECES and job.options.density == 2.0
    zpath = tmp_path / "box.zip"
    with job.result(zpath) as result:
        assert result.path == zpath and zpath.is_file()
        assert f'"{hashlib.sha256(zpath.read_bytes()).hexdigest()}"' == job.result_summary.etag
        m = result.manifest
        assert m.total_volume == pytest.approx(1.0, rel=1e-6)
        assert m.total_mass == pytest.approx(2.0, rel=1e-6)
        assert {n for n in zipfile.ZipFile(zpath).namelist()} >= {"manifest.json", "scene.glb", "preview.png"}
    # the manifest endpoint gives the same manifest without the zip
    assert client.manifest(job.id).raw == m.raw
    # a second download of the same bytes is a 304: the file is left as it was
    before = zpath.stat().st_mtime_ns
    client.download(job.id, zpath)
    assert zpath.stat().st_mtime_ns == before


def test_second_submit_is_a_cache_hit(client: FractureClient, box_glb: bytes) -> None:
    first = client.submit(box_glb, pieces=PIECES, seed=3)
    first.wait(timeout=240)
    second = client.submit(box_glb, pieces=PIECES, seed=3)
    assert second.id == first.id and second.cached and second.status == "succeeded"
    # options given as a model or as a dict, defaults spelled out or not: the same job
    same = client.submit(box_glb, options=fc.FractureOptions(pieces=PIECES, seed=3, gap=0.0, repair=False))
    assert same.id == first.id and same.cached
    with first.result() as a, second.result() as b:
        assert a.zip_bytes() == b.zip_bytes()


class Recorder(httpx.HTTPTransport):
    """The real connection to the service, noting each request's path; with ``no_events`` it
    stands for a proxy in front of the service that does not pass server-sent events (404)."""

    def __init__(self, *, no_events: bool = False) -> None:
        super().__init__()
        self.no_events = no_events
        self.paths: list[str] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        self.paths.append(request.url.path)
        if self.no_events and request.url.path.endswith("/events"):
            return httpx.Response(404, json={"title": "no such route"}, request=request)
        return super().handle_request(request)


class AsyncRecorder(httpx.AsyncHTTPTransport):
    def __init__(self, *, no_events: bool = False) -> None:
        super().__init__()
        self.no_events = no_events
        self.paths: list[str] = []

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        self.paths.append(request.url.path)
        if self.no_events and request.url.path.endswith("/events"):
            return httpx.Response(404, json={"title": "no such route"}, request=request)
        return await super().handle_async_request(request)


def _polls(paths: list[str], job_id: str) -> int:
    return paths.count(f"/v1/fractures/{job_id}")


def test_wait_follows_server_sent_events(service: Any, sphere_glb: Any) -> None:
    transport = Recorder()
    with FractureClient(service.url, http_client=httpx.Client(base_url=service.url, transport=transport)) as client:
        job = client.submit(sphere_glb(4), pieces=12, seed=40)
        seen: list[tuple[str, str | None]] = []
        job.wait(timeout=240, on_progress=lambda j: seen.append((j.status, j.stage)))
    assert job.succeeded and seen[-1][0] == "succeeded"
    assert transport.paths.count(f"/v1/fractures/{job.id}/events") >= 1
    assert _polls(transport.paths, job.id) <= 2, transport.paths  # the stream, not polling, told it


def test_wait_polls_when_events_are_not_available(service: Any, sphere_glb: Any) -> None:
    transport = Recorder(no_events=True)
    with FractureClient(service.url, http_client=httpx.Client(base_url=service.url, transport=transport)) as client:
        job = client.submit(sphere_glb(4), pieces=12, seed=41)
        seen: list[str] = []
        job.wait(timeout=240, poll_interval=0.05, on_progress=lambda j: seen.append(j.status))
    assert job.succeeded and seen[-1] == "succeeded"
    assert transport.paths.count(f"/v1/fractures/{job.id}/events") == 1  # tried once, then polled
    assert _polls(transport.paths, job.id) >= 1


def test_async_wait_polls_when_events_are_not_available(service: Any, sphere_glb: Any) -> None:
    transport = AsyncRecorder(no_events=True)

    async def run() -> fc.AsyncJob:
        http = httpx.AsyncClient(base_url=service.url, transport=transport)
        async with AsyncFractureClient(service.url, http_client=http) as client:
            job = await client.submit(sphere_glb(4), pieces=12, seed=42)
            await job.wait(timeout=240, poll_interval=0.05)
        await http.aclose()
        return job

    job = asyncio.run(run())
    assert job.succeeded and transport.paths.count(f"/v1/fractures/{job.id}/events") == 1
    assert _polls(transport.paths, job.id) >= 1


def test_polling_on_request(service: Any, box_glb: bytes) -> None:
    transport = Recorder()
    with FractureClient(service.url, http_client=httpx.Client(base_url=service.url, transport=transport)) as client:
        job = client.submit(box_glb, pieces=PIECES, seed=4)
        job.wait(timeout=240, use_events=False, poll_interval=0.05)
    assert job.succeeded and not any(p.endswith("/events") for p in transport.paths)
    assert _polls(transport.paths, job.id) >= 1 or job.cached


def _wait_until_running(job: fc.Job, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while job.refresh().status == "queued" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert job.status == "running", job


def test_cancel_a_queued_and_a_running_job(
    client: FractureClient, box_glb: bytes, sphere_glb: Any, tmp_path: Path
) -> None:
    # one worker: the slow job runs, the next one waits in the queue
    slow = client.submit(sphere_glb(6), pieces=100, seed=5)
    _wait_until_running(slow)
    queued = client.submit(box_glb, pieces=PIECES, seed=5)
    assert queued.status == "queued"
    with pytest.raises(fc.NotReadyError) as not_ready:
        client.download(queued.id, tmp_path / "q.zip")
    assert not_ready.value.status_code == 409 and not list(tmp_path.iterdir())
    assert queued.cancel().status == "cancelled"
    with pytest.raises(fc.JobCancelledError) as info:
        queued.wait(timeout=30)
    assert info.value.job is queued and info.value.code == "cancelled" and info.value.status_code == 409
    with pytest.raises(fc.JobCancelledError):
        queued.result()
    # a running job: the worker is stopped, the job ends cancelled
    assert slow.cancel().status == "cancelled"
    with pytest.raises(fc.JobCancelledError):
        slow.wait(timeout=60)
    assert client.retrieve(slow.id).status == "cancelled"


def test_a_lost_result_is_recomputed_and_result_waits_for_it(
    service: Any, client: FractureClient, box_glb: bytes
) -> None:
    job = client.submit(box_glb, pieces=PIECES, seed=12, wait=60)
    assert job.succeeded and job.result_summary is not None and job.result_summary.etag
    sha = job.result_summary.etag.strip('"')
    blob = service.data_dir / "cache" / "blobs" / sha[:2] / sha
    assert blob.is_file(), "the service's cache layout changed"
    blob.unlink()
    with job.result(timeout=120) as result:  # 409 not-ready: the service runs the job again
        assert f'"{hashlib.sha256(result.zip_bytes()).hexdigest()}"' == job.result_summary.etag
    assert job.succeeded


def test_download_streams_to_disk(
    client: FractureClient, box_glb: bytes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    job = client.submit(box_glb, pieces=PIECES, seed=13, wait=60)
    summary = job.result_summary
    assert summary is not None and summary.bytes and summary.bytes > 4096
    chunks: list[int] = []
    iter_bytes, aiter_bytes = httpx.Response.iter_bytes, httpx.Response.aiter_bytes

    def spy(self: httpx.Response, chunk_size: int | None = None) -> Any:
        for chunk in iter_bytes(self, chunk_size):
            chunks.append(len(chunk))
            yield chunk

    async def aspy(self: httpx.Response, chunk_size: int | None = None) -> Any:
        async for chunk in aiter_bytes(self, chunk_size):
            chunks.append(len(chunk))
            yield chunk

    def whole(self: httpx.Response) -> bytes:
        raise AssertionError("the download read the whole body into memory")

    async def awhole(self: httpx.Response) -> bytes:
        raise AssertionError("the download read the whole body into memory")

    monkeypatch.setattr(fc._constants, "CHUNK_SIZE", 1024)
    monkeypatch.setattr(httpx.Response, "iter_bytes", spy)
    monkeypatch.setattr(httpx.Response, "aiter_bytes", aspy)
    monkeypatch.setattr(httpx.Response, "read", whole)
    monkeypatch.setattr(httpx.Response, "aread", awhole)
    out = client.download(job.id, tmp_path / "r.zip")
    assert len(chunks) >= summary.bytes // 1024 and max(chunks) <= 1024
    assert f'"{hashlib.sha256(out.read_bytes()).hexdigest()}"' == summary.etag
    assert [p.name for p in tmp_path.iterdir()] == ["r.zip"]  # no .part left behind
    chunks.clear()

    async def run() -> Path:
        async with AsyncFractureClient(client.base_url) as aclient:
            return await aclient.download(job.id, tmp_path / "a.zip")

    assert asyncio.run(run()).read_bytes() == out.read_bytes() and len(chunks) > 1


def test_random_bytes_raise_unsupported_file(client: FractureClient) -> None:
    junk = os.urandom(4096)
    with pytest.raises(fc.UnsupportedFileError) as info:
        client.fracture(junk, pieces=PIECES, timeout=60)
    err = info.value
    assert err.status_code in (415, 422) and err.code in ("unsupported-format", "unreadable-file")
    assert err.problem["type"] == f"/problems/{err.code}"


def test_open_mesh_raises_mesh_not_closed_with_counts(client: FractureClient, open_box_glb: bytes) -> None:
    with pytest.raises(fc.MeshNotClosedError) as info:
        client.fracture(open_box_glb, pieces=PIECES, timeout=60)
    assert info.value.boundary_edges == 4 and info.value.holes == 1 and info.value.status_code == 422
    assert info.value.job is not None and info.value.job.status == "failed"
    assert info.value.request_id and info.value.problem["code"] == "mesh-not-closed"
    # and repair=True fixes it
    with client.fracture(open_box_glb, pieces=PIECES, repair=True, timeout=240) as result:
        assert result.manifest.total_volume == pytest.approx(1.0, rel=1e-3)


@pytest.mark.parametrize(
    ("name", "cls", "code", "counts"),
    [
        ("inside_out.glb", fc.MeshInsideOutError, "mesh-inside-out", {}),
        ("nan.stl", fc.NonFiniteCoordinatesError, "non-finite-coordinates", {"count": 4}),
        ("shared_edge.stl", fc.MeshNotManifoldError, "mesh-not-manifold", {"nonmanifold_edges": 1}),
        ("points.ply", fc.NoMeshError, "no-mesh", {}),
    ],
)
def test_each_bad_mesh_raises_its_class(
    client: FractureClient,
    bad_meshes: dict[str, bytes],
    name: str,
    cls: type[fc.APIStatusError],
    code: str,
    counts: dict[str, int],
) -> None:
    with pytest.raises(fc.APIStatusError) as info:
        client.fracture(bad_meshes[name], filename=name, pieces=PIECES, timeout=60)
    err = info.value
    assert type(err) is cls, err
    assert err.code == code and err.status_code == 422 and err.problem["type"] == f"/problems/{code}"
    assert err.request_id and err.request_id in str(err)
    assert {k: getattr(err, k) for k in counts} == counts


def test_prefer_wait_raises_the_input_error_at_submit(client: FractureClient, open_box_glb: bytes) -> None:
    # with Prefer: wait the submit itself answers the problem (docs/contract.md)
    with pytest.raises(fc.MeshNotClosedError) as info:
        client.submit(open_box_glb, pieces=PIECES + 1, wait=30)
    assert info.value.holes == 1 and info.value.response is not None


def test_prefer_wait_returns_a_finished_job(client: FractureClient, box_glb: bytes) -> None:
    job = client.submit(box_glb, pieces=PIECES, seed=8, wait=60)
    assert job.succeeded and job.result_summary is not None


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"pieces": 1}, "pieces"),
        ({"sites": {"mode": "impact", "point": [0, 0, 0], "radius": -1}}, "sites"),
        ({"no_such_option": True}, "no_such_option"),
    ],
)
def test_bad_options_raise_invalid_options(
    client: FractureClient, box_glb: bytes, options: dict[str, Any], field: str
) -> None:
    with pytest.raises(fc.InvalidOptionsError) as info:
        client.submit(box_glb, options=options)
    assert info.value.status_code == 422 and any(f.startswith(field) for f in info.value.fields)
    assert info.value.request_id


def test_unknown_job_raises_not_found(client: FractureClient) -> None:
    with pytest.raises(fc.NotFoundError) as info:
        client.retrieve("0" * 64)
    assert info.value.status_code == 404 and info.value.code == "not-found"


def test_sync_and_async_give_identical_results(service: Any, box_glb: bytes) -> None:
    with FractureClient(service.url) as client, client.fracture(box_glb, pieces=PIECES, seed=6, timeout=240) as r:
        sync_zip, sync_manifest = r.zip_bytes(), r.manifest

    async def run() -> tuple[bytes, fc.Manifest, list[float]]:
        progress: list[float] = []

        async def on_progress(job: fc.AsyncJob) -> None:
            progress.append(job.progress)

        async with AsyncFractureClient(service.url) as client:
            job = await client.submit(box_glb, pieces=PIECES, seed=6)
            await job.wait(timeout=240, on_progress=on_progress)
            with await job.result() as result:
                return result.zip_bytes(), result.manifest, progress

    async_zip, async_manifest, progress = asyncio.run(run())
    assert async_zip == sync_zip and async_manifest == sync_manifest and progress


def test_async_runs_jobs_concurrently(service: Any, box_glb: bytes, tmp_path: Path) -> None:
    async def run() -> list[int]:
        async with AsyncFractureClient(service.url) as client:
            jobs = [await client.submit(box_glb, pieces=PIECES, seed=s) for s in (10, 11)]
            await asyncio.gather(*(j.wait(timeout=240) for j in jobs))
            counts = []
            for j in jobs:
                with await j.result(tmp_path / f"{j.id[:8]}.zip") as r:
                    counts.append(len(r.manifest.pieces))
            return counts

    assert all(n >= PIECES for n in asyncio.run(run()))


def test_pieces_as_trimesh(client: FractureClient, box_glb: bytes) -> None:
    trimesh = pytest.importorskip("trimesh")
    with client.fracture(box_glb, pieces=PIECES, seed=7, timeout=240) as result:
        meshes = result.pieces_as_trimesh()
        assert len(meshes) == len(result.manifest.pieces)
        assert all(isinstance(m, trimesh.Trimesh) for m in meshes)
        total = sum(abs(m.volume) for m in meshes)
        assert total == pytest.approx(1.0, rel=1e-4)
        # in place: the union of the pieces' bounds is the box's
        lo = [min(m.bounds[0][k] for m in meshes) for k in range(3)]
        assert lo == pytest.approx([-0.5, -0.5, -0.5], abs=1e-5)
