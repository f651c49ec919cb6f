"""Service benchmark (issue 3): three ratios measured in one run, printed; not a test.

1. overhead   end-to-end HTTP (submit with `Prefer: wait` + download) vs the engine in process,
              fresh jobs on a small real asset (the Duck into 16 pieces, from ../shared when it is
              there): target ≤ 15 ms added at the median; also the worker's own run time;
2. cache hits requests/s for a ~200 KB result vs a bare Starlette app serving the same file
              with FileResponse under the same uvicorn settings: target ≥ 0.7;
3. workers    throughput of 1 vs 2 workers on 40 mid-size jobs: target ≥ 1.7×.

    .venv/bin/python bench/bench_service.py [--quick]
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


def bench_overhead(tmp: Path, runs: int) -> tuple[str, float, float, float]:
    """(mesh, in process ms, over HTTP ms, the worker's own ms), medians of interleaved fresh jobs:
    the Duck into 16 pieces (a small real asset) where ../shared has it, else a small sphere."""
    import json

    import fracture

    mesh, name = (DUCK.read_bytes(), "Duck × 16") if DUCK.exists() else (sphere(2), "icosphere(2) × 16")
    options = {"pieces": 16}
    fracture.fracture(mesh, {**options, "seed": 1}).zip_bytes()  # warm, like the worker
    srv = service(tmp / "overhead", 1)
    direct, http, worker = [], [], []
    try:
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            c.post(
                "/v1/fractures",
                content=mesh,
                headers={"Content-Type": GLB, "Prefer": "wait=30"},
                params={"options": json.dumps({**options, "seed": 1})},
            )  # warm the worker
            for seed in range(runs):
                t = time.perf_counter()
                fracture.fracture(mesh, {**options, "seed": 10_000 + seed}).zip_bytes()
                direct.append(time.perf_counter() - t)
                t = time.perf_counter()
                r = c.post(
                    "/v1/fractures",
                    content=mesh,
                    headers={"Content-Type": GLB, "Prefer": "wait=30"},
                    params={"options": json.dumps({**options, "seed": 20_000 + seed})},
                )
                job = r.json()
                assert job["status"] == "succeeded", r.text
                c.get(job["links"]["result"]).raise_for_status()
                http.append(time.perf_counter() - t)
                worker.append(_stamp(job["finished_at"]) - _stamp(job["started_at"]))
    finally:
        srv.stop()
    ms = lambda xs: statistics.median(xs) * 1000  # noqa: E731
    return name, ms(direct), ms(http), ms(worker)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer runs (a smoke test of the benchmark)")
    args = parser.parse_args()
    runs, hits, jobs = (5, 300, 8) if args.quick else (30, 3000, 40)
    tmp = Path(tempfile.mkdtemp(prefix="bench-service-"))
    try:
        name, direct_ms, http_ms, worker_ms = bench_overhead(tmp, runs)
        print(
            f"1. overhead, {name}: engine in process {direct_ms:.1f} ms, over HTTP {http_ms:.1f} ms (submit with"
            f" Prefer: wait, then the zip; median of {runs}, interleaved) -> added {http_ms - direct_ms:.1f} ms"
            f" (target <= 15 ms); the worker's own run {worker_ms:.1f} ms, so HTTP, queue and storage"
            f" {http_ms - worker_ms:.1f} ms"
        )
        service_rps, bare_rps, size = bench_cache_hits(tmp, hits)
        print(
            f"2. cache hits: {size / 1024:.0f} KB result, service {service_rps:.0f} req/s, bare Starlette "
            f"FileResponse {bare_rps:.0f} req/s -> ratio {service_rps / bare_rps:.2f} (target >= 0.7)"
        )
        rates = bench_workers(tmp, jobs)
        print(
            f"3. workers: {jobs} jobs, 1 worker {rates[1]:.2f} jobs/s, 2 workers {rates[2]:.2f} jobs/s "
            f"-> {rates[2] / rates[1]:.2f}x (target >= 1.7x; {os.cpu_count()} cores)"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
