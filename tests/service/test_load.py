"""A bounded load test on loopback: cache hits, status polls and fresh jobs at concurrency 32."""

from __future__ import annotations

import asyncio
import hashlib
import random

import httpx
from service_util import GLB, Server, box_glb, sphere_glb, submit, unique_seed, wait_job

REQUESTS = 1000
CONCURRENCY = 32
FRESH_JOBS = 20


def test_mixed_load_has_no_5xx_and_no_wrong_result(server: Server, client: httpx.Client) -> None:
    warm = [submit(client, sphere_glb(2), {"pieces": 4 + k, "seed": unique_seed()}, wait=60).json() for k in range(3)]
    expected = {j["id"]: client.get(j["links"]["result"]).content for j in warm}
    assert all(
        hashlib.sha256(b).hexdigest() == j["result"]["etag"].strip('"')
        for j, b in zip(warm, expected.values(), strict=True)
    )
    seeds = [unique_seed() for _ in range(FRESH_JOBS)]
    rng = random.Random(5)
    plan = ["fresh"] * FRESH_JOBS + [
        rng.choice(["result", "status", "resubmit", "manifest"]) for _ in range(REQUESTS - FRESH_JOBS)
    ]
    rng.shuffle(plan)
    mesh = box_glb()
    fresh_ids: list[str] = []
    errors: list[str] = []

    async def run() -> None:
        sem = asyncio.Semaphore(CONCURRENCY)
        limits = httpx.Limits(max_connections=CONCURRENCY)
        async with httpx.AsyncClient(base_url=server.url, timeout=60, limits=limits) as ac:

            async def one(kind: str, k: int) -> None:
                job_id = list(expected)[k % len(expected)]
                async with sem:
                    if kind == "fresh":
                        r = await ac.post(
                            "/v1/fractures",
                            content=mesh,
                            headers={"Content-Type": GLB},
                            params={"pieces": 3, "seed": seeds.pop()},
                        )
                        if r.status_code == 202:
                            fresh_ids.append(r.json()["id"])
                    elif kind == "result":
                        r = await ac.get(f"/v1/fractures/{job_id}/result")
                        if r.status_code == 200 and r.content != expected[job_id]:
                            errors.append(f"wrong bytes for {job_id}")
                    elif kind == "manifest":
                        r = await ac.get(f"/v1/fractures/{job_id}/manifest")
                    elif kind == "status":
                        r = await ac.get(f"/v1/fractures/{job_id}")
                        if r.status_code == 200 and r.json()["status"] != "succeeded":
                            errors.append(f"status of {job_id} went {r.json()['status']}")
                    else:
                        w = warm[k % len(warm)]
                        r = await ac.post(
                            "/v1/fractures",
                            content=sphere_glb(2),
                            headers={"Content-Type": GLB},
                            params={"options": __import__("json").dumps(w["options"])},
                        )
                        if r.status_code != 200 or r.json()["id"] != w["id"]:
                            errors.append(f"resubmission not a cache hit: {r.status_code}")
                if r.status_code >= 500 or r.status_code not in (200, 202):
                    errors.append(f"{kind}: {r.status_code} {r.text[:200]}")

            await asyncio.gather(*(one(kind, k) for k, kind in enumerate(plan)))

    asyncio.run(run())
    assert not errors, errors[:10]
    assert len(fresh_ids) == FRESH_JOBS
    for job_id in fresh_ids:
        assert wait_job(client, job_id, timeout=120)["status"] == "succeeded"
    assert server.healthy()
