"""Scale-out benchmark: throughput on 1 vs 2 Celery workers, and the latency the broker adds.

    .venv/bin/python bench/bench_scaleout.py [--jobs 40] [--out bench/results-scaleout.json]

1. 40 mid-size jobs (a 5k-triangle sphere into 60 pieces, distinct seeds so nothing is cached)
   on one worker, then 40 more after a second worker joins: wall time from the first submit
   to the last success, and the ratio.
2. A small job (320 triangles, 4 pieces) submitted with ``Prefer: wait=30``: round-trip
   latency, median of 15, on the scale-out stack vs the embedded default (``fracture serve``).

Everything runs on 127.0.0.1 (scripts/scaleout_local.py); results are printed as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

from scaleout_local import Topology, free_port  # noqa: E402


def sphere(subdivisions: int) -> bytes:
    import trimesh

    return bytes(trimesh.creation.icosphere(subdivisions=subdivisions).export(file_type="glb"))


def post(client: httpx.Client, mesh: bytes, options: dict[str, Any], wait: float | None = None) -> httpx.Response:
    headers = {"Prefer": f"wait={wait:g}"} if wait else {}
    return client.post("/v1/fractures", files={"mesh": ("m.glb", mesh, "model/gltf-binary")},
                       data={"options": json.dumps(options)}, headers=headers)


def batch(client: httpx.Client, mesh: bytes, seeds: range, pieces: int) -> float:
    t0 = time.perf_counter()
    ids = []
    for seed in seeds:
        r = post(client, mesh, {"pieces": pieces, "seed": seed})
        r.raise_for_status()
        ids.append(r.json()["id"])
    # wait on the last job first (Prefer: wait holds the request, no polling load on the 2 cores),
    # then confirm the others
    done_at = 0.0
    for job_id in reversed(ids):
        while True:
            job = client.get(f"/v1/fractures/{job_id}").json()
            if job["status"] == "succeeded":
                break
            if job["status"] in ("failed", "cancelled"):
                raise RuntimeError(f"job {job_id} {job['status']}")
            time.sleep(0.25)
        done_at = max(done_at, time.perf_counter())
    finished = [client.get(f"/v1/fractures/{i}").json()["finished_at"] for i in ids]
    assert all(finished)
    return done_at - t0


def latency(client: httpx.Client, mesh: bytes, seeds: range) -> list[float]:
    out = []
    for seed in seeds:
        t0 = time.perf_counter()
        r = post(client, mesh, {"pieces": 4, "seed": seed}, wait=30)
        assert r.status_code == 200 and r.json()["status"] == "succeeded", r.text
        out.append(time.perf_counter() - t0)
    return out


def embedded_latency(root: Path, mesh: bytes, seeds: range) -> list[float]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
    env.update(FRACTURE_DATA_DIR=str(root / "embedded"), FRACTURE_PORT=str(port), FRACTURE_WORKERS="2",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}")
    log = open(root / "embedded.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen(["fracture", "serve"], env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as client:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if client.get("/readyz").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("embedded server did not start")
                time.sleep(0.2)
            latency(client, mesh, range(90_000, 90_003))  # warm-up
            return latency(client, mesh, seeds)
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--jobs", type=int, default=40)
    p.add_argument("--pieces", type=int, default=60)
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-scaleout-"))
    mid, small = sphere(4), sphere(2)
    topo = Topology(root, redis_port=free_port())
    port = free_port()
    try:
        topo.start_redis()
        topo.start_store()
        topo.start_worker("worker1")
        topo.start_api("api1", port)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as client:
            batch(client, mid, range(10_000, 10_002), args.pieces)  # warm-up
            one = batch(client, mid, range(args.jobs), args.pieces)
            topo.start_worker("worker2")
            time.sleep(3)
            batch(client, mid, range(20_000, 20_002), args.pieces)  # warm-up of worker2
            two = batch(client, mid, range(1000, 1000 + args.jobs), args.pieces)
            latency(client, small, range(80_000, 80_003))  # warm-up
            scaleout_lat = latency(client, small, range(50_000, 50_015))
    finally:
        topo.down()
    embedded_lat = embedded_latency(root, small, range(60_000, 60_015))
    result = {
        "cpus": os.cpu_count(),
        "jobs": args.jobs,
        "job": f"icosphere(4) 5120 triangles -> {args.pieces} pieces",
        "one_worker_s": round(one, 2),
        "two_workers_s": round(two, 2),
        "speedup": round(one / two, 2),
        "small_job_latency_ms": {
            "scaleout_median": round(statistics.median(scaleout_lat) * 1000, 1),
            "embedded_median": round(statistics.median(embedded_lat) * 1000, 1),
            "broker_adds_ms": round((statistics.median(scaleout_lat) - statistics.median(embedded_lat)) * 1000, 1),
            "scaleout_p90": round(sorted(scaleout_lat)[int(len(scaleout_lat) * 0.9)] * 1000, 1),
            "embedded_p90": round(sorted(embedded_lat)[int(len(embedded_lat) * 0.9)] * 1000, 1),
        },
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
