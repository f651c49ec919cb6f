"""Fault injection: a killed worker, a job over its time limit, a server killed and restarted."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable

import httpx
from service_util import GLB, REPO, Server, box_glb, metric, sphere_glb, submit, wait_job

from service.config import MIN_WORKER_MEMORY_MB

HEAVY = {"pieces": 150}  # a second or more on sphere_glb(5)


def stopped_worker(srv: Server) -> int:
    """Stop a one-worker server's worker with SIGSTOP, once it has run a job; its pid.

    A job handed to it stays ``running`` until SIGCONT (or SIGKILL, which the pool uses for
    timeouts, cancels and the end of the grace period): a stuck worker stands in for a long job,
    so these tests do not race the engine's speed or the machine's load. The warm-up job shows
    the worker has told the pool it is ready (stopped before that, it would never get a job).
    """
    with srv.client() as c:
        warm = submit(c, box_glb(), {"pieces": 2, "seed": time.monotonic_ns() % 2**62}, wait=60).json()
    assert warm["status"] == "succeeded", warm
    (pid,) = srv.worker_pids()
    os.kill(pid, signal.SIGSTOP)
    return pid


def test_a_worker_killed_mid_job_fails_only_that_job(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    c = srv.client()
    pid = stopped_worker(srv)
    job_id = submit(c, sphere_glb(2), {"pieces": 4, "seed": 1}).json()["id"]
    wait_job(c, job_id, until=("running",))
    os.kill(pid, signal.SIGKILL)
    failed = wait_job(c, job_id)
    assert failed["status"] == "failed" and failed["error"]["code"] == "worker-crashed"
    assert failed["error"]["signal"] == signal.SIGKILL
    nxt = submit(c, box_glb(), {"pieces": 3}, wait=60).json()
    assert nxt["status"] == "succeeded"
    assert srv.healthy()
    assert metric(c, "fracture_worker_restarts_total", reason="worker-crashed") == 1
    (new_pid,) = srv.worker_pids()
    assert new_pid != pid
    # a crashed job is not a property of its input: submitting it again runs it again
    again = submit(c, sphere_glb(2), {"pieces": 4, "seed": 1})
    assert again.status_code == 202 and again.json()["id"] == job_id
    assert wait_job(c, job_id)["status"] == "succeeded"


def test_a_job_over_its_time_limit_fails_with_timeout(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_JOB_TIMEOUT_S="2")
    c = srv.client()
    stopped_worker(srv)
    started = time.monotonic()
    r = submit(c, box_glb(), {"pieces": 3, "seed": 2}, wait=30)
    job = r.json()
    assert r.status_code == 200 and job["status"] == "failed"
    assert job["error"]["code"] == "job-timeout" and job["error"]["timeout_s"] == 2
    assert time.monotonic() - started >= 2
    assert submit(c, box_glb(), {"pieces": 2}, wait=30).json()["status"] == "succeeded"
    assert metric(c, "fracture_worker_restarts_total", reason="job-timeout") == 1


def test_queued_jobs_finish_after_the_server_is_killed_and_restarted(
    make_server: Callable[..., Server],
) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    c = srv.client()
    heavy = submit(c, sphere_glb(5), {**HEAVY, "seed": 3}).json()["id"]
    queued = [submit(c, box_glb(), {"pieces": 3, "seed": s}).json()["id"] for s in range(3)]
    wait_job(c, heavy, until=("running",))
    workers = srv.worker_pids()
    srv.stop(signal.SIGKILL)
    time.sleep(0.5)
    assert not any(os.path.exists(f"/proc/{pid}") and _alive(pid) for pid in workers), "orphaned workers"
    again = make_server(srv.data_dir, FRACTURE_WORKERS="1")
    c2 = again.client()
    for job_id in [heavy, *queued]:
        assert wait_job(c2, job_id, timeout=120)["status"] == "succeeded", job_id
    assert c2.get(f"/v1/fractures/{queued[0]}/result").status_code == 200


def test_sigterm_drains_lets_the_running_job_finish_and_exits_0(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_SHUTDOWN_GRACE_S="60")
    c = srv.client()
    worker = stopped_worker(srv)
    running = submit(c, sphere_glb(2), {"pieces": 5, "seed": 4}).json()["id"]
    queued = submit(c, box_glb(), {"pieces": 3, "seed": 99}).json()["id"]
    wait_job(c, running, until=("running",))
    c.close()
    assert srv.process is not None
    srv.process.send_signal(signal.SIGTERM)
    # draining: the process is still finishing the job, and takes no new submission
    refused = False
    accepted: set[str] = set()  # uvicorn serves for up to ~0.1 s after the signal, before it stops listening
    deadline = time.monotonic() + 30
    while srv.process.poll() is None and time.monotonic() < deadline and not refused:
        try:
            r = httpx.post(f"{srv.url}/v1/fractures", content=box_glb(), headers={"Content-Type": GLB}, timeout=2)
            if r.status_code == 202:
                accepted.add(r.json()["id"])
        except httpx.TransportError:
            refused = True
        time.sleep(0.05)
    os.kill(worker, signal.SIGCONT)  # the running job may finish now
    assert refused, "a submission was accepted after SIGTERM"
    assert srv.process.wait(90) == 0
    events = {e["msg"]: e for e in _json_lines(srv.log()) if e.get("msg", "").startswith("backend st")}
    assert events["backend stopping"]["running"] == 1
    # nothing is left running; the small job is still queued, and any accepted in uvicorn's last moments
    assert events["backend stopped"]["running"] == 0
    assert events["backend stopped"]["queued"] == 1 + len(accepted)
    again = make_server(srv.data_dir, FRACTURE_WORKERS="1")
    c2 = again.client()
    finished = c2.get(f"/v1/fractures/{running}").json()
    assert finished["status"] == "succeeded" and finished["result"]["pieces"] == 5
    assert wait_job(c2, queued)["status"] == "succeeded"
    for job_id in accepted:
        assert wait_job(c2, job_id)["status"] == "succeeded"


def test_sigterm_past_the_grace_period_stops_the_job_and_it_reruns_at_start(
    make_server: Callable[..., Server],
) -> None:
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_SHUTDOWN_GRACE_S="0.2")
    c = srv.client()
    stopped_worker(srv)  # stays stopped: the grace period ends with the job still running
    running = submit(c, sphere_glb(2), {"pieces": 5, "seed": 5}).json()["id"]
    wait_job(c, running, until=("running",))
    started = time.monotonic()
    assert srv.stop(signal.SIGTERM, timeout=60) == 0
    assert time.monotonic() - started < 20
    assert '"msg":"backend stopped","running":1,"queued":0' in srv.log()
    again = make_server(srv.data_dir, FRACTURE_WORKERS="1")
    job = wait_job(again.client(), running, timeout=120)
    assert job["status"] == "succeeded" and job["result"]["pieces"] == 5


def test_cancel_a_queued_job_and_a_running_one(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    c = srv.client()
    stopped_worker(srv)  # cancelling the running job kills it (SIGKILL), stopped or not
    running = submit(c, sphere_glb(2), {"pieces": 4, "seed": 6}).json()["id"]
    queued = submit(c, box_glb(), {"pieces": 3, "seed": 6}).json()["id"]
    wait_job(c, running, until=("running",))
    # queued: dropped from the queue, never started
    body = c.delete(f"/v1/fractures/{queued}").json()
    assert body["status"] == "cancelled" and body["error"]["code"] == "cancelled" and body["started_at"] is None
    # running: its worker is killed and replaced
    (pid,) = srv.worker_pids()
    body = c.delete(f"/v1/fractures/{running}").json()
    assert body["status"] == "cancelled" and body["started_at"] is not None
    assert wait_job(c, running)["status"] == "cancelled"
    assert c.get(f"/v1/fractures/{running}/result").status_code == 409
    assert submit(c, box_glb(), {"pieces": 2, "seed": 6}, wait=60).json()["status"] == "succeeded"
    assert metric(c, "fracture_worker_restarts_total", reason="cancelled") == 1
    # the warm-up, the running job and the last one, not the cancelled one
    assert metric(c, "fracture_jobs_started_total") == 3
    assert srv.worker_pids() != [pid]
    assert c.get(f"/v1/fractures/{queued}").json()["status"] == "cancelled"
    # the store is SQLite in WAL mode
    with sqlite3.connect(srv.data_dir / "jobs.sqlite3") as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def _worker_footprint_mib() -> int:
    """Peak address space of a process like a worker (engine imported, one small job run), in MiB."""
    probe = (
        "import sys; sys.path.insert(0, 'tests/service')\n"
        "import fracture, service.jobs.worker\n"
        "from service_util import box_glb\n"
        "fracture.fracture(box_glb(), fracture.parse_options({'pieces': 3})).zip_bytes()\n"
        "print([l.split()[1] for l in open('/proc/self/status') if l.startswith('VmPeak')][0])\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) // 1024


def test_a_job_over_the_worker_memory_limit_fails_and_the_pool_recovers(make_server: Callable[..., Server]) -> None:
    # room for what a worker maps at start and a small job, not for a 330k-triangle mesh in 100 pieces
    # (~340 MB above the start footprint; 4 pieces came within 128 MiB once the engine got leaner)
    limit = max(MIN_WORKER_MEMORY_MB, _worker_footprint_mib() + 64)
    srv = make_server(
        FRACTURE_WORKERS="1",
        FRACTURE_WORKER_MAX_MEMORY_MB=str(limit),
        FRACTURE_MAX_TRIANGLES="400000",
        FRACTURE_MAX_UPLOAD_BYTES=str(16 << 20),
    )
    c = srv.client()
    assert submit(c, box_glb(), {"pieces": 3, "seed": 7}, wait=60).json()["status"] == "succeeded"
    job = submit(c, sphere_glb(7), {"pieces": 100}, wait=120).json()
    assert job["status"] == "failed", job
    error = job["error"]
    assert error["memory_limit_mb"] == limit and "FRACTURE_WORKER_MAX_MEMORY_MB" in error["detail"]
    # a MemoryError is reported as such; native code that cannot allocate may crash the worker instead
    assert error["code"] in ("out-of-memory", "worker-crashed"), error
    assert error["status"] == 500
    assert srv.healthy()
    assert submit(c, box_glb(), {"pieces": 3, "seed": 8}, wait=60).json()["status"] == "succeeded"
    assert metric(c, "fracture_worker_restarts_total", reason=error["code"]) == 1
    # not a property of the input: submitted again (to a server with room), it runs again
    assert submit(c, sphere_glb(7), {"pieces": 100}).status_code == 202


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _json_lines(text: str) -> list[dict[str, object]]:
    out = []
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out
