"""Service benchmark (issue 3): three ratios measured in one run, printed; not a test.

1. overhead   end-to-end HTTP (submit with `Prefer: wait` + download) vs the engine in process,
              fresh jobs on a small real asset (the Duck into 16 pieces, from ../shared when it is
              there), each job run both ways, interleaved: target ≤ 15 ms added at the median;
              also the worker's own run time;
2. cache hits requests/s for a ~200 KB result vs a bare Starlette app serving the same file
              with FileResponse under the same uvicorn settings: target ≥ 0.7;
3. workers    throughput of 1 vs 2 workers on 40 mid-size jobs: target ≥ 1.7×.

    .venv/bin/python bench/bench_service.py [--quick] [--only overhead|cache|workers] [--runs N]

The overhead line is followed by where the added time goes, from the client's clock and the job's
own time stamps (millisecond resolution, medians): submit until the worker starts the job, the
worker's run beyond the engine in process, the job's end until the answer to the submit, and the
download of the zip.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
GLB = "model/gltf-binary"


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sphere(subdivisions: int) -> bytes:
    import trimesh

    return bytes(trimesh.creation.icosphere(subdivisions=subdivisions).export(file_type="glb"))


class Proc:
    def __init__(self, args: list[str], env: dict[str, str], ready: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        args = [a.replace("{port}", str(self.port)) for a in args]
        self.p = subprocess.Popen(
            args, cwd=REPO, env={**os.environ, **env}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + ready, timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise RuntimeError(f"{args} did not start")

    def stop(self) -> None:
        self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(30)
        except subprocess.TimeoutExpired:
            self.p.kill()


def service(data: Path, workers: int) -> Proc:
    env = {
        "FRACTURE_DATA_DIR": str(data),
        "FRACTURE_WORKERS": str(workers),
        "FRACTURE_LOG_LEVEL": "warning",
        "FRACTURE_QUEUE_MAX": "1000",
    }
    return Proc([sys.executable, "-m", "service", "serve", "--port", "{port}"], env, "/readyz")


DUCK = REPO.parent / "shared" / "assets" / "khronos" / "Duck.glb"


def _stamp(value: str) -> float:
    from datetime import datetime, timezone

    return datetime.strptime(value, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc).timestamp()


@dataclass
class Overhead:
    """Medians in ms of interleaved fresh jobs; the phases partition one HTTP job."""

    mesh: str
    direct: float
    http: float
    #: the median of each job's HTTP time less its own time in process (steadier than the
    #: difference of the medians on a busy machine)
    added: float
    #: finished_at - started_at of the job resource
    worker: float
    #: the submit's start (client clock) until the job's started_at
    to_start: float
    #: the job's finished_at until the submit's answer reached the client
    to_answer: float
    #: the GET of the result zip
    download: float


def bench_overhead(tmp: Path, runs: int) -> Overhead:
    """Fresh jobs, interleaved with the same jobs in process: the Duck into 16 pieces (a small real
    asset) where ../shared has it, else a small sphere."""
    import json

    import fracture

    mesh, name = (DUCK.read_bytes(), "Duck × 16") if DUCK.exists() else (sphere(2), "icosphere(2) × 16")
    options = {"pieces": 16}
    fracture.fracture(mesh, {**options, "seed": 1}).zip_bytes()  # warm, like the worker
    srv = service(tmp / "overhead", 1)
    direct: list[float] = []
    http: list[float] = []
    worker: list[float] = []
    to_start: list[float] = []
    to_answer: list[float] = []
    download: list[float] = []
    try:
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            c.post(
                "/v1/fractures",
                content=mesh,
                headers={"Content-Type": GLB, "Prefer": "wait=30"},
                params={"options": json.dumps({**options, "seed": 1})},
            )  # warm the worker
            for seed in range(10_000, 10_000 + runs):
                # the same job both ways (a seed's cells take their own time), fresh to the service
                t = time.perf_counter()
                fracture.fracture(mesh, {**options, "seed": seed}).zip_bytes()
                direct.append(time.perf_counter() - t)
                wall, t = time.time(), time.perf_counter()
                r = c.post(
                    "/v1/fractures",
                    content=mesh,
                    headers={"Content-Type": GLB, "Prefer": "wait=30"},
                    params={"options": json.dumps({**options, "seed": seed})},
                )
                answered = time.perf_counter()
                job = r.json()
                assert job["status"] == "succeeded", r.text
                c.get(job["links"]["result"]).raise_for_status()
                done = time.perf_counter()
                http.append(done - t)
                started, finished = _stamp(job["started_at"]), _stamp(job["finished_at"])
                worker.append(finished - started)
                to_start.append(started - wall)
                to_answer.append(wall + (answered - t) - finished)
                download.append(done - answered)
    finally:
        srv.stop()
    ms = lambda xs: statistics.median(xs) * 1000  # noqa: E731
    added = [h - d for h, d in zip(http, direct, strict=True)]
    return Overhead(name, ms(direct), ms(http), ms(added), ms(worker), ms(to_start), ms(to_answer), ms(download))


async def _hammer(url: str, total: int, concurrency: int) -> float:
    sem = asyncio.Semaphore(concurrency)
    async with httpx.AsyncClient(timeout=30, limits=httpx.Limits(max_connections=concurrency)) as ac:

        async def one() -> None:
            async with sem:
                r = await ac.get(url)
                assert r.status_code == 200 and len(r.content) > 0

        for _ in range(concurrency):
            await one()  # warm the connections
        t = time.perf_counter()
        await asyncio.gather(*(one() for _ in range(total)))
        return total / (time.perf_counter() - t)


def bench_cache_hits(tmp: Path, total: int) -> tuple[float, float, int]:
    mesh = sphere(3)
    srv = service(tmp / "cache", 1)
    try:
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            r = c.post(
                "/v1/fractures",
                content=mesh,
                headers={"Content-Type": GLB, "Prefer": "wait=60"},
                params={"pieces": 24, "output": '{"preview":false}'},
            )
            job = r.json()
            size = job["result"]["bytes"]
            sha = job["result"]["etag"].strip('"')
        blob = tmp / "cache" / "cache" / "blobs" / sha[:2] / sha
        service_rps = asyncio.run(_hammer(srv.url + job["links"]["result"], total, 16))
    finally:
        srv.stop()
    bare_app = tmp / "bare_app.py"
    bare_app.write_text(
        textwrap.dedent(f"""
        from starlette.applications import Starlette
        from starlette.responses import FileResponse
        from starlette.routing import Route

        async def result(request):
            return FileResponse({str(blob)!r}, media_type="application/zip")

        app = Starlette(routes=[Route("/result", result)])
    """)
    )
    bare = Proc(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "bare_app:app",
            "--port",
            "{port}",
            "--no-access-log",
            "--log-level",
            "warning",
        ],
        {"PYTHONPATH": str(tmp)},
        "/result",
    )
    try:
        bare_rps = asyncio.run(_hammer(bare.url + "/result", total, 16))
    finally:
        bare.stop()
    return service_rps, bare_rps, size


def bench_workers(tmp: Path, jobs: int) -> dict[int, float]:
    mesh = sphere(4)
    out = {}
    for workers in (1, 2):
        srv = service(tmp / f"workers{workers}", workers)
        try:
            with httpx.Client(base_url=srv.url, timeout=120) as c:
                c.post(
                    "/v1/fractures",
                    content=mesh,
                    headers={"Content-Type": GLB, "Prefer": "wait=60"},
                    params={"pieces": 24, "seed": 999},
                )  # warm
                t = time.perf_counter()
                ids = [
                    c.post(
                        "/v1/fractures", content=mesh, headers={"Content-Type": GLB}, params={"pieces": 48, "seed": s}
                    ).json()["id"]
                    for s in range(jobs)
                ]
                pending = set(ids)
                while pending:
                    for job_id in list(pending):
                        if c.get(f"/v1/fractures/{job_id}").json()["status"] in ("succeeded", "failed"):
                            pending.discard(job_id)
                    time.sleep(0.05)
                out[workers] = jobs / (time.perf_counter() - t)
        finally:
            srv.stop()
    return out


PARTS = ("overhead", "cache", "workers")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer runs (a smoke test of the benchmark)")
    parser.add_argument("--only", choices=PARTS, action="append", help="run only this part (repeatable)")
    parser.add_argument("--runs", type=int, help="fresh jobs in the overhead part (default 30, --quick 5)")
    args = parser.parse_args()
    runs, hits, jobs = (5, 300, 8) if args.quick else (30, 3000, 40)
    runs = args.runs or runs
    parts = args.only or PARTS
    tmp = Path(tempfile.mkdtemp(prefix="bench-service-"))
    try:
        if "overhead" in parts:
            o = bench_overhead(tmp, runs)
            print(
                f"1. overhead, {o.mesh}: engine in process {o.direct:.1f} ms, over HTTP {o.http:.1f} ms (submit with"
                f" Prefer: wait, then the zip; median of {runs}, interleaved) -> added {o.http - o.direct:.1f} ms"
                f" (target <= 15 ms; per job, same seed both ways: {o.added:.1f} ms); the worker's own run"
                f" {o.worker:.1f} ms, so HTTP, queue and storage {o.http - o.worker:.1f} ms"
            )
            print(
                f"   where (medians, ms stamps): submit -> worker starts {o.to_start:.1f} ms, worker's run"
                f" {o.worker:.1f} ms ({o.worker - o.direct:+.1f} over in process), job ends -> answer"
                f" {o.to_answer:.1f} ms, download {o.download:.1f} ms"
            )
        if "cache" in parts:
            service_rps, bare_rps, size = bench_cache_hits(tmp, hits)
            print(
                f"2. cache hits: {size / 1024:.0f} KB result, service {service_rps:.0f} req/s, bare Starlette "
                f"FileResponse {bare_rps:.0f} req/s -> ratio {service_rps / bare_rps:.2f} (target >= 0.7)"
            )
        if "workers" in parts:
            rates = bench_workers(tmp, jobs)
            print(
                f"3. workers: {jobs} jobs, 1 worker {rates[1]:.2f} jobs/s, 2 workers {rates[2]:.2f} jobs/s "
                f"-> {rates[2] / rates[1]:.2f}x (target >= 1.7x; {os.cpu_count()} cores)"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
